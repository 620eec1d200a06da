//! `dexman_geom::metrics`: the pose metrics of DexMan Appendix B.

use crate::conv::{self, matrices_out, vec_out, A1, A3, B1, B3, F1, F2, F3, I2};
use crate::error::IntoPy;
use dexman_geom::types::{check_image_size, check_intrinsics};
use dexman_geom::{metrics, Rigid, P3};
use numpy::PyUntypedArrayMethods;
use pyo3::prelude::*;

fn trajectories(pred: &F3<'_>, gt: &F3<'_>) -> PyResult<(Vec<Rigid>, Vec<Rigid>)> {
    let p = Rigid::batch_from_row_major("T_pred", conv::transforms(pred, "T_pred")?).py_err()?;
    let g = Rigid::batch_from_row_major("T_gt", conv::transforms(gt, "T_gt")?).py_err()?;
    Ok((p, g))
}

/// `(L, 4, 4)`.
#[pyfunction]
fn align_first_frame<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
) -> PyResult<A3<'py, f64>> {
    let (p, g) = trajectories(&t_pred, &t_gt)?;
    let a = py.detach(|| metrics::align_first_frame(&p, &g)).py_err()?;
    Ok(matrices_out(
        py,
        a.iter().map(|r| r.to_row_major()).collect(),
    ))
}

/// A per-frame metric over model points: `(T_pred, T_gt, model, align) -> (L,)`.
type ModelMetric = fn(&[Rigid], &[Rigid], &[P3], bool) -> dexman_geom::Result<Vec<f64>>;

fn model_metric<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    model_points: F2<'py>,
    align: bool,
    metric: ModelMetric,
) -> PyResult<A1<'py, f64>> {
    let (p, g) = trajectories(&t_pred, &t_gt)?;
    let m = conv::points(&model_points, "model_points")?;
    let e = py.detach(|| metric(&p, &g, m, align)).py_err()?;
    Ok(vec_out(py, e))
}

/// `(L,)` metres.
#[pyfunction]
fn add_s<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    model_points: F2<'py>,
    align: bool,
) -> PyResult<A1<'py, f64>> {
    model_metric(py, t_pred, t_gt, model_points, align, metrics::add_s)
}

/// `(L,)` metres.
#[pyfunction]
fn add<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    model_points: F2<'py>,
    align: bool,
) -> PyResult<A1<'py, f64>> {
    model_metric(py, t_pred, t_gt, model_points, align, metrics::add)
}

#[pyfunction]
fn auc(
    py: Python<'_>,
    values: F1<'_>,
    min_threshold: f64,
    max_threshold: f64,
    higher_is_better: bool,
) -> PyResult<f64> {
    let v = conv::slice(&values, "errors")?;
    py.detach(|| metrics::auc(v, min_threshold, max_threshold, higher_is_better))
        .py_err()
}

/// `(L,)` scores in `[0, 1]`.
#[allow(clippy::too_many_arguments)]
#[pyfunction]
fn vsd<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    vertices: F2<'py>,
    faces: I2<'py>,
    depth: F3<'py>,
    masks: B3<'py>,
    k: F2<'py>,
    delta: f64,
    align: bool,
) -> PyResult<A1<'py, f64>> {
    let (p, g) = trajectories(&t_pred, &t_gt)?;
    let v = conv::points(&vertices, "vertices")?;
    let f = conv::faces(&faces, "faces")?;
    let (h, w) = (depth.shape()[1], depth.shape()[2]);
    let d = conv::slice(&depth, "depth")?;
    let m = conv::slice(&masks, "masks")?;
    check_image_size(h, w).py_err()?;
    let kk = check_intrinsics("K", &conv::matrix3(&k, "K")?).py_err()?;
    Ok(vec_out(
        py,
        py.detach(|| metrics::vsd(&p, &g, v, f, d, m, &kk, h, w, delta, align))
            .py_err()?,
    ))
}

/// `(L,)`.
#[pyfunction]
fn mask_iou<'py>(py: Python<'py>, mask_pred: B3<'py>, mask_gt: B3<'py>) -> PyResult<A1<'py, f64>> {
    let s = mask_pred.shape().to_vec();
    let a = conv::slice(&mask_pred, "mask_pred")?;
    let b = conv::slice(&mask_gt, "mask_gt")?;
    Ok(vec_out(
        py,
        py.detach(|| metrics::mask_iou(a, b, s[0], s[1], s[2]))
            .py_err()?,
    ))
}

/// `(rate, iou (L,), failed (L,) bool)`.
#[allow(clippy::too_many_arguments)]
#[pyfunction]
#[pyo3(signature = (t_pred, t_gt, vertices, masks, k, valid, iou_threshold, align))]
fn failure_rate<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    vertices: F2<'py>,
    masks: B3<'py>,
    k: F2<'py>,
    valid: Option<B1<'py>>,
    iou_threshold: f64,
    align: bool,
) -> PyResult<(f64, A1<'py, f64>, A1<'py, bool>)> {
    let (p, g) = trajectories(&t_pred, &t_gt)?;
    let v = conv::points(&vertices, "vertices")?;
    let (h, w) = (masks.shape()[1], masks.shape()[2]);
    let m = conv::slice(&masks, "masks")?;
    check_image_size(h, w).py_err()?;
    let kk = check_intrinsics("K", &conv::matrix3(&k, "K")?).py_err()?;
    let val = conv::optional_slice(&valid, "valid")?;
    let r = py
        .detach(|| metrics::failure_rate(&p, &g, v, m, val, &kk, h, w, iou_threshold, align))
        .py_err()?;
    Ok((r.rate, vec_out(py, r.iou), vec_out(py, r.failed)))
}

/// `(mean, std, scores (L - 1,))`.
#[pyfunction]
fn temporal_stability<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    align: bool,
) -> PyResult<(f64, f64, A1<'py, f64>)> {
    let (p, g) = trajectories(&t_pred, &t_gt)?;
    let (mean, std, s) = py
        .detach(|| metrics::temporal_stability(&p, &g, align))
        .py_err()?;
    Ok((mean, std, vec_out(py, s)))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(align_first_frame, m)?)?;
    m.add_function(wrap_pyfunction!(add_s, m)?)?;
    m.add_function(wrap_pyfunction!(add, m)?)?;
    m.add_function(wrap_pyfunction!(auc, m)?)?;
    m.add_function(wrap_pyfunction!(vsd, m)?)?;
    m.add_function(wrap_pyfunction!(mask_iou, m)?)?;
    m.add_function(wrap_pyfunction!(failure_rate, m)?)?;
    m.add_function(wrap_pyfunction!(temporal_stability, m)?)
}
