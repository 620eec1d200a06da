//! `dexman_geom::depth`: the depth alignment of DexMan Appendix A.1–A.2.

use crate::conv::{self, points_out, A2, B2, BD, F2, FD};
use crate::error::IntoPy;
use dexman_geom::depth;
use dexman_geom::types::check_intrinsics;
use numpy::PyUntypedArrayMethods;
use pyo3::prelude::*;

/// `(alpha, beta)` with `alpha · d_src + beta ≈ d_dst`.
#[pyfunction]
#[pyo3(signature = (d_src, d_dst, mask=None))]
fn affine_align(
    py: Python<'_>,
    d_src: FD<'_>,
    d_dst: FD<'_>,
    mask: Option<BD<'_>>,
) -> PyResult<(f64, f64)> {
    let a = conv::slice(&d_src, "d_src")?;
    let b = conv::slice(&d_dst, "d_dst")?;
    let m = conv::optional_slice(&mask, "mask")?;
    py.detach(|| depth::affine_align(a, b, m)).py_err()
}

/// `(M, 3)` camera-frame points, row-major pixel order.
#[pyfunction]
#[pyo3(signature = (depth_map, k, mask=None))]
fn unproject_depth<'py>(
    py: Python<'py>,
    depth_map: F2<'py>,
    k: F2<'py>,
    mask: Option<B2<'py>>,
) -> PyResult<A2<'py, f64>> {
    let (h, w) = (depth_map.shape()[0], depth_map.shape()[1]);
    let kk = check_intrinsics("K", &conv::matrix3(&k, "K")?).py_err()?;
    let m = conv::optional_slice(&mask, "mask")?;
    let d = conv::slice(&depth_map, "depth")?;
    let p = py.detach(|| depth::unproject(d, m, &kk, h, w)).py_err()?;
    Ok(points_out(py, p))
}

#[pyfunction]
fn hand_width_scale(py: Python<'_>, hand_points: F2<'_>, depth_points: F2<'_>) -> PyResult<f64> {
    let h = conv::points(&hand_points, "hand_points")?;
    let d = conv::points(&depth_points, "depth_points")?;
    py.detach(|| depth::hand_width_scale(h, d)).py_err()
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(affine_align, m)?)?;
    m.add_function(wrap_pyfunction!(unproject_depth, m)?)?;
    m.add_function(wrap_pyfunction!(hand_width_scale, m)?)
}
