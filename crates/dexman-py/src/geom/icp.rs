//! `dexman_geom::icp`: point-to-plane ICP and PCA normals.

use crate::conv::{self, matrix_out, points_out, A2, F2};
use crate::error::IntoPy;
use dexman_geom::icp::{self as kernel, IcpOptions};
use dexman_geom::nearest::PointIndex;
use dexman_geom::Rigid;
use pyo3::prelude::*;

/// `(T (4, 4), fitness, rmse, iterations, converged)`.
#[allow(clippy::too_many_arguments)]
#[pyfunction]
#[pyo3(signature = (source, target, init, max_correspondence_distance, max_iterations, tolerance, target_normals=None, normal_neighbours=16))]
fn icp<'py>(
    py: Python<'py>,
    source: F2<'py>,
    target: F2<'py>,
    init: F2<'py>,
    max_correspondence_distance: f64,
    max_iterations: usize,
    tolerance: f64,
    target_normals: Option<F2<'py>>,
    normal_neighbours: usize,
) -> PyResult<(A2<'py, f64>, f64, f64, usize, bool)> {
    let s = conv::points(&source, "source")?;
    let t = conv::points(&target, "target")?;
    let init = Rigid::from_row_major("init", &conv::matrix4(&init, "init")?).py_err()?;
    let n = target_normals
        .as_ref()
        .map(|n| conv::points(n, "target_normals"))
        .transpose()?;
    let opts = IcpOptions {
        max_correspondence_distance,
        max_iterations,
        tolerance,
        normal_neighbours,
    };
    let r = py.detach(|| kernel::icp(s, t, &init, n, &opts)).py_err()?;
    Ok((
        matrix_out(py, r.transform.to_row_major()),
        r.fitness,
        r.rmse,
        r.iterations,
        r.converged,
    ))
}

/// `(N, 3)` unit normals (zero where the neighbourhood is degenerate).
#[pyfunction]
fn estimate_normals<'py>(py: Python<'py>, points: F2<'py>, k: usize) -> PyResult<A2<'py, f64>> {
    let p = conv::points(&points, "points")?;
    let n = py
        .detach(|| PointIndex::new("points", p).map(|idx| kernel::estimate_normals(p, &idx, k)))
        .py_err()?;
    Ok(points_out(py, n))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(icp, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_normals, m)?)
}
