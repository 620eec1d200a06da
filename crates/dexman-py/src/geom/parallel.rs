//! `dexman_geom::parallel`: the worker-thread count of the kernels.

use dexman_geom::parallel;
use pyo3::prelude::*;

/// `None` returns to `DEXMAN_NUM_THREADS` or all cores.
#[pyfunction]
#[pyo3(signature = (n=None))]
fn set_num_threads(n: Option<usize>) {
    parallel::set_num_threads(n);
}

#[pyfunction]
fn get_num_threads() -> usize {
    parallel::num_threads()
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(get_num_threads, m)?)
}
