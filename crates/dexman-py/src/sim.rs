//! Bindings of the simulation core: stable object placement.

use crate::conv::*;
use crate::error::IntoPy;
use dexman_geom::Rigid;
use dexman_sim::placement::{sample_stable_pose as place, PlacementOptions};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray2};
use pyo3::prelude::*;

type Out<'py> = (
    Bound<'py, PyArray2<f64>>,
    bool,
    f64,
    usize,
    Bound<'py, PyArray3<f64>>,
    Bound<'py, PyArray3<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<bool>>,
);

/// `(T, stable, deviation, chosen, starts (K,4,4), ends (K,4,4),
/// figures (K,5) = perturbation, settle angle, speed, angular speed, deviation; stable (K,))`.
#[allow(clippy::too_many_arguments)]
#[pyfunction]
pub fn sample_stable_pose<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray2<'py, f64>,
    t_init: PyReadonlyArray2<'py, f64>,
    table_height: f64,
    n_samples: usize,
    max_angle: f64,
    steps: usize,
    seed: u64,
    stable_angle: f64,
    density: f64,
) -> PyResult<Out<'py>> {
    let v = points(&vertices, "vertices")?;
    let t = Rigid::from_row_major("T_init", &matrix4(&t_init, "T_init")?).py_err()?;
    let o = PlacementOptions {
        n_samples,
        max_angle,
        steps,
        seed,
        stable_angle,
        density,
        ..PlacementOptions::default()
    };
    let p = py.detach(|| place(v, &t, table_height, &o)).py_err()?;
    let c = &p.candidates;
    let figures: Vec<f64> = c
        .iter()
        .flat_map(|c| {
            [
                c.perturbation,
                c.settle_angle,
                c.final_speed,
                c.final_angular_speed,
                c.deviation,
            ]
        })
        .collect();
    Ok((
        matrix_out(py, p.pose.to_row_major()),
        p.stable,
        p.deviation,
        p.chosen,
        matrices_out(py, c.iter().map(|c| c.start.to_row_major()).collect()),
        matrices_out(py, c.iter().map(|c| c.end.to_row_major()).collect()),
        numpy::ndarray::Array2::from_shape_vec((c.len(), 5), figures)
            .unwrap()
            .into_pyarray(py),
        vec_out(py, c.iter().map(|c| c.stable).collect()),
    ))
}
