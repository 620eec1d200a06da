//! `dexman_geom::plane`: least-squares and RANSAC plane fits.

use crate::conv::{self, vec_out, A1, F2};
use crate::error::IntoPy;
use dexman_geom::plane::{self, PlaneRansacOptions};
use pyo3::prelude::*;

/// `(normal (3,), offset)` of the plane `n · x + d = 0`.
#[pyfunction]
fn fit_plane<'py>(py: Python<'py>, points: F2<'py>) -> PyResult<(A1<'py, f64>, f64)> {
    let p = conv::points(&points, "points")?;
    let pl = py.detach(|| plane::fit_plane(p)).py_err()?;
    Ok((vec_out(py, pl.normal.to_vec()), pl.offset))
}

/// `(normal (3,), offset, inliers (N,) bool)`.
#[pyfunction]
fn fit_plane_ransac<'py>(
    py: Python<'py>,
    points: F2<'py>,
    threshold: f64,
    max_iterations: usize,
    confidence: f64,
    seed: u64,
) -> PyResult<(A1<'py, f64>, f64, A1<'py, bool>)> {
    let p = conv::points(&points, "points")?;
    let opts = PlaneRansacOptions {
        threshold,
        max_iterations,
        confidence,
        seed,
    };
    let (pl, mask) = py.detach(|| plane::fit_plane_ransac(p, &opts)).py_err()?;
    Ok((
        vec_out(py, pl.normal.to_vec()),
        pl.offset,
        vec_out(py, mask),
    ))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(fit_plane, m)?)?;
    m.add_function(wrap_pyfunction!(fit_plane_ransac, m)?)
}
