//! `dexman_geom::register`: Kabsch, Umeyama, their RANSAC and batched forms.

use crate::conv::{self, matrices_out, matrix_out, vec_out, A1, A2, A3, F1, F2, F3};
use crate::error::{self, IntoPy};
use dexman_geom::register::{self as reg, RansacOptions, Similarity};
use numpy::PyUntypedArrayMethods;
use pyo3::exceptions::PyBaseException;
use pyo3::prelude::*;

/// `T (4, 4)` with `T @ [p, 1] ≈ [q, 1]`.
#[pyfunction]
#[pyo3(signature = (p, q, weights=None))]
fn kabsch<'py>(
    py: Python<'py>,
    p: F2<'py>,
    q: F2<'py>,
    weights: Option<F1<'py>>,
) -> PyResult<A2<'py, f64>> {
    let (a, b) = (conv::points(&p, "P")?, conv::points(&q, "Q")?);
    let w = conv::optional_slice(&weights, "weights")?;
    let t = py.detach(|| reg::kabsch(a, b, w)).py_err()?;
    Ok(matrix_out(py, t.to_row_major()))
}

/// `(T (4, 4) = [[s R, t], [0, 1]], s)`.
#[pyfunction]
#[pyo3(signature = (p, q, weights=None))]
fn umeyama<'py>(
    py: Python<'py>,
    p: F2<'py>,
    q: F2<'py>,
    weights: Option<F1<'py>>,
) -> PyResult<(A2<'py, f64>, f64)> {
    let (a, b) = (conv::points(&p, "P")?, conv::points(&q, "Q")?);
    let w = conv::optional_slice(&weights, "weights")?;
    let s = py.detach(|| reg::umeyama(a, b, w)).py_err()?;
    Ok((matrix_out(py, s.to_row_major()), s.scale))
}

/// `(T (4, 4), inliers (N,) bool)`.
#[pyfunction]
fn kabsch_ransac<'py>(
    py: Python<'py>,
    p: F2<'py>,
    q: F2<'py>,
    threshold: f64,
    max_iterations: usize,
    confidence: f64,
    seed: u64,
) -> PyResult<(A2<'py, f64>, A1<'py, bool>)> {
    let (a, b) = (conv::points(&p, "P")?, conv::points(&q, "Q")?);
    let opts = RansacOptions {
        threshold,
        max_iterations,
        confidence,
        seed,
    };
    let (t, mask) = py.detach(|| reg::kabsch_ransac(a, b, &opts)).py_err()?;
    Ok((matrix_out(py, t.to_row_major()), vec_out(py, mask)))
}

/// `(T (B, 4, 4), scale (B,), errors: list[DexmanError | None])`; a frame whose fit failed
/// holds NaN and its exception (naming the frame), so that the façade can raise it or go on.
#[pyfunction]
#[pyo3(signature = (p, q, weights=None, with_scale=false))]
fn register_batch<'py>(
    py: Python<'py>,
    p: F3<'py>,
    q: F3<'py>,
    weights: Option<F2<'py>>,
    with_scale: bool,
) -> PyResult<(A3<'py, f64>, A1<'py, f64>, Vec<Option<Py<PyBaseException>>>)> {
    let n = p.shape()[1];
    let a = conv::rows::<f64, 3>(&p, "P")?;
    let b = conv::rows::<f64, 3>(&q, "Q")?;
    let w = conv::optional_slice(&weights, "weights")?;
    let results: Vec<dexman_geom::Result<Similarity>> = py
        .detach(|| -> dexman_geom::Result<Vec<_>> {
            if with_scale {
                reg::umeyama_batch(a, b, n, w)
            } else {
                Ok(reg::kabsch_batch(a, b, n, w)?
                    .into_iter()
                    .map(|r| r.map(|rigid| Similarity { scale: 1.0, rigid }))
                    .collect())
            }
        })
        .py_err()?;
    let mut mats = Vec::with_capacity(results.len());
    let mut scales = Vec::with_capacity(results.len());
    let mut errors = Vec::with_capacity(results.len());
    for r in results {
        match r {
            Ok(s) => {
                mats.push(s.to_row_major());
                scales.push(s.scale);
                errors.push(None);
            }
            Err(e) => {
                mats.push([f64::NAN; 16]);
                scales.push(f64::NAN);
                errors.push(Some(error::geom(e).into_value(py)));
            }
        }
    }
    Ok((matrices_out(py, mats), vec_out(py, scales), errors))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(kabsch, m)?)?;
    m.add_function(wrap_pyfunction!(umeyama, m)?)?;
    m.add_function(wrap_pyfunction!(kabsch_ransac, m)?)?;
    m.add_function(wrap_pyfunction!(register_batch, m)?)
}
