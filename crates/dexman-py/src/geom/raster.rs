//! `dexman_geom::raster`: z-buffer rendering and vertex-projection silhouettes.

use crate::conv::{self, image_out, F2, FD, I2};
use crate::error::IntoPy;
use dexman_geom::raster;
use numpy::PyUntypedArrayMethods;
use pyo3::prelude::*;

/// `(depth, mask)`, each `(H, W)` for a `(4, 4)` pose or `(L, H, W)` for `(L, 4, 4)` poses.
#[pyfunction]
fn rasterize<'py>(
    py: Python<'py>,
    vertices: F2<'py>,
    faces: I2<'py>,
    t: FD<'py>,
    k: F2<'py>,
    height: usize,
    width: usize,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let v = conv::points(&vertices, "vertices")?;
    let f = conv::faces(&faces, "faces")?;
    let kk = conv::matrix3(&k, "K")?;
    let poses = conv::transforms(&t, "T")?;
    // One pose is split across the threads by image rows, a stack by poses; T's rank also
    // gives the images' shape.
    let (r, frames) = match t.ndim() {
        2 => (
            py.detach(|| raster::rasterize(v, f, &poses[0], &kk, height, width))
                .py_err()?,
            None,
        ),
        _ => (
            py.detach(|| raster::rasterize_batch(v, f, poses, &kk, height, width))
                .py_err()?,
            Some(poses.len()),
        ),
    };
    Ok((
        image_out(py, r.depth, frames, height, width),
        image_out(py, r.mask, frames, height, width),
    ))
}

/// `(H, W)` bool.
#[pyfunction]
fn silhouette<'py>(
    py: Python<'py>,
    vertices: F2<'py>,
    t: F2<'py>,
    k: F2<'py>,
    height: usize,
    width: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let v = conv::points(&vertices, "vertices")?;
    let tt = conv::matrix4(&t, "T")?;
    let kk = conv::matrix3(&k, "K")?;
    let m = py
        .detach(|| raster::silhouette(v, &tt, &kk, height, width))
        .py_err()?;
    Ok(image_out(py, m, None, height, width))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(rasterize, m)?)?;
    m.add_function(wrap_pyfunction!(silhouette, m)?)
}
