//! Bindings of `dexman-geom`, one module per crate module. Each function only converts: numpy
//! views in, one call into the crate with the GIL released, numpy arrays (or plain tuples in the
//! order of the façade's result fields) out, errors through `error.rs`. Shapes, dtypes and
//! argument ranges are checked once, in the Python façade `dexman.geom`; what stays here are the
//! conversions that must not reinterpret memory (a C-contiguous buffer viewed as `[f64; 3]`
//! rows needs a trailing axis of 3) and the crate's own checks.

use pyo3::prelude::*;

mod contact;
mod depth;
mod fusion;
mod icp;
mod mesh;
mod metrics;
mod nearest;
mod parallel;
mod plane;
mod raster;
mod register;

/// Adds every geometry function to the `_core` module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    contact::register(m)?;
    depth::register(m)?;
    fusion::register(m)?;
    icp::register(m)?;
    mesh::register(m)?;
    metrics::register(m)?;
    nearest::register(m)?;
    parallel::register(m)?;
    plane::register(m)?;
    raster::register(m)?;
    register::register(m)
}
