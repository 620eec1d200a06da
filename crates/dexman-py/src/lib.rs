//! `dexman._core`: the compiled module behind `dexman.geom`, `dexman.robot` and `dexman.sim`.
//!
//! Every function only converts: numpy views in, one call into `dexman-geom` or `dexman-sim`
//! with the GIL released, numpy arrays out, errors through `error.rs`. Argument checking
//! (shapes, dtypes, ranges, defaults, docs) is in the Python façades. The geometry bindings
//! live in `geom/`, one module per module of `dexman-geom`.

// Python functions return tuples of arrays; spelling them out is clearer than aliasing each.
#![allow(clippy::type_complexity)]

mod conv;
mod error;
mod geom;
mod robot;
mod sim;

use pyo3::prelude::*;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<robot::RobotModel>()?;
    m.add_class::<sim::VecEnvCore>()?;
    m.add_function(wrap_pyfunction!(sim::sample_stable_pose, m)?)?;
    m.add_function(wrap_pyfunction!(sim::rollout_objects, m)?)?;
    geom::register(m)
}
