//! Bindings of the simulation core: stable object placement.

use crate::conv::*;
use crate::error::IntoPy;
use dexman_geom::Rigid;
use dexman_sim::placement::{sample_stable_pose as place, PlacementOptions};
use dexman_sim::world::{rollout_objects as rollout, ObjectSpec, Shape, TableSpec, WorldOptions};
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

/// Object poses `(steps + 1, O, 4, 4)` of a world of a table (`[height, cx, cy, sx, sy,
/// thickness]` or None) and objects `(vertices, faces, T (4,4), density, decompose)`.
#[allow(clippy::type_complexity)]
#[pyfunction]
pub fn rollout_objects<'py>(
    py: Python<'py>,
    table: Option<[f64; 6]>,
    objects: Vec<(
        PyReadonlyArray2<'py, f64>,
        PyReadonlyArray2<'py, i64>,
        PyReadonlyArray2<'py, f64>,
        f64,
        bool,
    )>,
    steps: usize,
) -> PyResult<Bound<'py, numpy::PyArray4<f64>>> {
    let table = table.map(|t| TableSpec {
        height: t[0],
        center: [t[1], t[2]],
        size: [t[3], t[4]],
        thickness: t[5],
    });
    let mut specs = Vec::with_capacity(objects.len());
    for (k, (v, f, t, density, decompose)) in objects.iter().enumerate() {
        let arg = format!("objects[{k}]");
        let vertices = points(v, &arg)?.to_vec();
        let faces = faces(f, &arg)?
            .iter()
            .map(|x| x.map(|i| i.clamp(0, u32::MAX as i64) as u32))
            .collect();
        let pose = Rigid::from_row_major(&format!("{arg}.pose"), &matrix4(t, &arg)?).py_err()?;
        let shape = if *decompose {
            Shape::ConvexDecomposition
        } else {
            Shape::ConvexHull
        };
        specs.push(ObjectSpec {
            vertices,
            faces,
            pose,
            density: *density,
            shape,
        });
    }
    let traj = py
        .detach(|| rollout(table.as_ref(), &specs, steps, &WorldOptions::default()))
        .py_err()?;
    let flat: Vec<f64> = traj
        .iter()
        .flatten()
        .flat_map(|r| r.to_row_major())
        .collect();
    Ok(
        numpy::ndarray::Array4::from_shape_vec((steps + 1, specs.len(), 4, 4), flat)
            .unwrap()
            .into_pyarray(py),
    )
}
