//! `dexman_geom::contact`: contact priors between hand keypoints and object vertices.

use crate::conv::{self, vec_out, A1, F1, F2, F3, F4};
use crate::error::IntoPy;
use dexman_geom::{contact, P3};
use numpy::PyUntypedArrayMethods;
use pyo3::prelude::*;

/// `(frame, keypoint, object, vertex, distance)`, each `(P,)` (int64 but the last).
#[pyfunction]
fn contact_pairs<'py>(
    py: Python<'py>,
    keypoints: F3<'py>,
    objects: Vec<F2<'py>>,
    poses: F4<'py>,
    thresholds: F1<'py>,
) -> PyResult<(
    A1<'py, i64>,
    A1<'py, i64>,
    A1<'py, i64>,
    A1<'py, i64>,
    A1<'py, f64>,
)> {
    let j = keypoints.shape()[1];
    let kp = conv::rows::<f64, 3>(&keypoints, "keypoints")?;
    let obj: Vec<&[P3]> = objects
        .iter()
        .enumerate()
        .map(|(i, o)| conv::points(o, &format!("objects[{i}]")))
        .collect::<PyResult<_>>()?;
    let pz = conv::transforms(&poses, "poses")?;
    let th = conv::slice(&thresholds, "thresholds")?;
    let cp = py
        .detach(|| contact::contact_pairs(kp, j, &obj, pz, th))
        .py_err()?;
    Ok((
        vec_out(py, conv::to_i64(cp.frame)),
        vec_out(py, conv::to_i64(cp.keypoint)),
        vec_out(py, conv::to_i64(cp.object)),
        vec_out(py, conv::to_i64(cp.vertex)),
        vec_out(py, cp.distance),
    ))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(contact_pairs, m)?)
}
