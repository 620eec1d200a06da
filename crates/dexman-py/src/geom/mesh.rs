//! `dexman_geom::mesh`: closest points on a triangle mesh.

use crate::conv::{self, points_out, vec_out, A1, A2, F2, I2};
use crate::error::IntoPy;
use dexman_geom::mesh::Mesh;
use pyo3::prelude::*;

/// `(points (N, 3), distance (N,), triangle (N,) int64, normal (N, 3))`.
#[pyfunction]
fn closest_points_on_mesh<'py>(
    py: Python<'py>,
    points: F2<'py>,
    vertices: F2<'py>,
    faces: I2<'py>,
) -> PyResult<(A2<'py, f64>, A1<'py, f64>, A1<'py, i64>, A2<'py, f64>)> {
    let p = conv::points(&points, "points")?;
    let v = conv::points(&vertices, "vertices")?;
    let f = conv::faces(&faces, "faces")?;
    let r = py
        .detach(|| Mesh::new(v, f).and_then(|m| m.closest_points(p)))
        .py_err()?;
    Ok((
        points_out(py, r.points),
        vec_out(py, r.distance),
        vec_out(py, conv::to_i64(r.triangle)),
        points_out(py, r.normal),
    ))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(closest_points_on_mesh, m)?)
}
