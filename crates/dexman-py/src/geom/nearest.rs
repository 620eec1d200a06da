//! `dexman_geom::nearest`: nearest-vertex queries.

use crate::conv::{self, vec_out, A1, F2};
use crate::error::IntoPy;
use dexman_geom::nearest;
use pyo3::prelude::*;

/// `(index (N,) int64, distance (N,))`.
#[pyfunction]
fn nearest_vertices<'py>(
    py: Python<'py>,
    points: F2<'py>,
    vertices: F2<'py>,
) -> PyResult<(A1<'py, i64>, A1<'py, f64>)> {
    let p = conv::points(&points, "points")?;
    let v = conv::points(&vertices, "vertices")?;
    let (i, d) = py.detach(|| nearest::nearest_vertices(p, v)).py_err()?;
    Ok((vec_out(py, conv::to_i64(i)), vec_out(py, d)))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(nearest_vertices, m)?)
}
