//! The one place where Rust errors become Python exceptions.
//!
//! The exception classes live in `dexman.errors` (so that they can subclass both
//! `DexmanError` and the matching builtin, e.g. `ValueError`); we look them up there.

use dexman_geom::GeomError;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyType;

fn raise(py: Python<'_>, class: &str, msg: String, fallback: fn(String) -> PyErr) -> PyErr {
    let found = py
        .import("dexman.errors")
        .and_then(|m| m.getattr(class))
        .and_then(|c| c.cast_into::<PyType>().map_err(PyErr::from));
    match found {
        Ok(cls) => PyErr::from_type(cls, msg),
        Err(_) => fallback(msg),
    }
}

/// `InvalidInputError` (a `ValueError`) for a bad argument found in the binding layer.
pub fn invalid(arg: &str, reason: impl std::fmt::Display) -> PyErr {
    Python::attach(|py| {
        raise(
            py,
            "InvalidInputError",
            format!("{arg}: {reason}"),
            PyValueError::new_err,
        )
    })
}

/// Maps a geometry error onto the `DexmanError` hierarchy.
pub fn geom(e: GeomError) -> PyErr {
    let msg = e.to_string();
    Python::attach(|py| match e {
        GeomError::Invalid { .. } => raise(py, "InvalidInputError", msg, PyValueError::new_err),
        GeomError::Degenerate { .. } => {
            raise(py, "DegenerateGeometryError", msg, PyValueError::new_err)
        }
        GeomError::NoConvergence { .. } => {
            raise(py, "ConvergenceError", msg, PyRuntimeError::new_err)
        }
    })
}

/// Maps a simulation-core error onto the `DexmanError` hierarchy.
pub fn sim(e: dexman_sim::SimError) -> PyErr {
    let msg = e.to_string();
    Python::attach(|py| match e {
        dexman_sim::SimError::Invalid { .. } => {
            raise(py, "InvalidInputError", msg, PyValueError::new_err)
        }
        dexman_sim::SimError::Model { .. } => {
            raise(py, "RobotModelError", msg, PyValueError::new_err)
        }
    })
}

/// `Result<T, GeomError>` / `Result<T, SimError>` → `PyResult<T>`.
pub trait IntoPy<T> {
    fn py_err(self) -> PyResult<T>;
}

impl<T> IntoPy<T> for Result<T, GeomError> {
    fn py_err(self) -> PyResult<T> {
        self.map_err(geom)
    }
}

impl<T> IntoPy<T> for Result<T, dexman_sim::SimError> {
    fn py_err(self) -> PyResult<T> {
        self.map_err(sim)
    }
}
