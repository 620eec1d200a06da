//! Bindings of the simulation core: stable object placement.

use crate::conv::*;
use crate::error::IntoPy;
use crate::robot::RobotModel;
use dexman_geom::Rigid;
use dexman_sim::placement::{sample_stable_pose as place, PlacementOptions};
use dexman_sim::scene::{RobotSpec, SceneWorld};
use dexman_sim::vecenv::{ResetNoise, VecEnv};
use dexman_sim::world::{rollout_objects as rollout, ObjectSpec, Shape, TableSpec, WorldOptions};
use numpy::ndarray::{Array2, Array3, Array4};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArray4, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray4,
};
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

/// `(vertices (V,3), faces (F,3), T (4,4), density, decompose, parts)` per object; `parts`,
/// when given, is a list of `(K, 3)` point sets whose convex hulls are the object's shape.
pub type ObjectArgs<'py> = Vec<(
    PyReadonlyArray2<'py, f64>,
    PyReadonlyArray2<'py, i64>,
    PyReadonlyArray2<'py, f64>,
    f64,
    bool,
    Option<Vec<PyReadonlyArray2<'py, f64>>>,
)>;

fn table_spec(t: [f64; 6]) -> TableSpec {
    TableSpec {
        height: t[0],
        center: [t[1], t[2]],
        size: [t[3], t[4]],
        thickness: t[5],
    }
}

fn object_specs(objects: &ObjectArgs) -> PyResult<Vec<ObjectSpec>> {
    let mut specs = Vec::with_capacity(objects.len());
    for (k, (v, f, t, density, decompose, parts)) in objects.iter().enumerate() {
        let arg = format!("objects[{k}]");
        let vertices = points(v, &arg)?.to_vec();
        let faces = faces(f, &arg)?
            .iter()
            .map(|x| x.map(|i| i.clamp(0, u32::MAX as i64) as u32))
            .collect();
        let pose = Rigid::from_row_major(&format!("{arg}.pose"), &matrix4(t, &arg)?).py_err()?;
        let shape = match parts {
            Some(parts) => Shape::Convexes(
                parts
                    .iter()
                    .enumerate()
                    .map(|(i, p)| points(p, &format!("{arg}.parts[{i}]")).map(|p| p.to_vec()))
                    .collect::<PyResult<_>>()?,
            ),
            None if *decompose => Shape::ConvexDecomposition,
            None => Shape::ConvexHull,
        };
        specs.push(ObjectSpec {
            vertices,
            faces,
            pose,
            density: *density,
            shape,
        });
    }
    Ok(specs)
}

/// Object poses `(steps + 1, O, 4, 4)` of a world of a table (`[height, cx, cy, sx, sy,
/// thickness]` or None) and objects `(vertices, faces, T (4,4), density, decompose, parts)`.
#[allow(clippy::type_complexity)]
#[pyfunction]
pub fn rollout_objects<'py>(
    py: Python<'py>,
    table: Option<[f64; 6]>,
    objects: ObjectArgs<'py>,
    steps: usize,
) -> PyResult<Bound<'py, numpy::PyArray4<f64>>> {
    let table = table.map(table_spec);
    let specs = object_specs(&objects)?;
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

/// N worlds of the robot, table and objects (see `dexman.sim.VecEnv`).
#[pyclass(module = "dexman._core")]
pub struct VecEnvCore {
    env: VecEnv,
}

fn poses_from(a: &[f64], arg: &str) -> PyResult<Vec<Rigid>> {
    a.chunks(16)
        .map(|m| Rigid::from_row_major(arg, m.try_into().expect("16 values")).py_err())
        .collect()
}

#[pymethods]
impl VecEnvCore {
    #[new]
    #[pyo3(signature = (robot, base, q0, sites, contact_sites, gravity_compensation, table,
        objects, num_envs, seed, object_pos_noise, object_yaw_noise, dt, substeps,
        solver_iterations, pgs_iterations, contact_prediction))]
    #[allow(clippy::too_many_arguments)]
    fn new<'py>(
        py: Python<'py>,
        robot: Option<PyRef<'py, RobotModel>>,
        base: PyReadonlyArray2<'py, f64>,
        q0: PyReadonlyArray1<'py, f64>,
        sites: Vec<usize>,
        contact_sites: Vec<usize>,
        gravity_compensation: bool,
        table: Option<[f64; 6]>,
        objects: ObjectArgs<'py>,
        num_envs: usize,
        seed: u64,
        object_pos_noise: f64,
        object_yaw_noise: f64,
        dt: f64,
        substeps: usize,
        solver_iterations: usize,
        pgs_iterations: usize,
        contact_prediction: f64,
    ) -> PyResult<Self> {
        let base = Rigid::from_row_major("base", &matrix4(&base, "base")?).py_err()?;
        let q0 = slice(&q0, "q0")?.to_vec();
        let table = table.map(table_spec);
        let specs = object_specs(&objects)?;
        let o = WorldOptions {
            dt,
            substeps,
            solver_iterations,
            pgs_iterations,
            contact_prediction,
            ..WorldOptions::default()
        };
        let noise = ResetNoise {
            object_pos: object_pos_noise,
            object_yaw: object_yaw_noise,
        };
        let model = robot.map(|r| r.model().clone());
        let env = py
            .detach(|| {
                let spec = model.as_ref().map(|m| RobotSpec {
                    model: m,
                    base,
                    q0,
                    sites,
                    gravity_compensation,
                    contact_sites,
                });
                let w = SceneWorld::new(spec.as_ref(), table.as_ref(), &specs, &o)?;
                VecEnv::new(w, num_envs, seed, noise)
            })
            .py_err()?;
        Ok(VecEnvCore { env })
    }

    /// `(num_envs, dof, sites, contact_sites, objects)`.
    #[getter]
    fn sizes(&self) -> (usize, usize, usize, usize, usize) {
        let t = self.env.template();
        (
            self.env.num_envs(),
            t.dof(),
            t.num_sites(),
            t.num_contact_sites(),
            t.num_objects(),
        )
    }

    #[pyo3(signature = (env_ids, q=None, object_poses=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        env_ids: Vec<usize>,
        q: Option<PyReadonlyArray2<'py, f64>>,
        object_poses: Option<PyReadonlyArray4<'py, f64>>,
    ) -> PyResult<()> {
        let q = match &q {
            Some(a) => Some(slice(a, "q")?),
            None => None,
        };
        let objects = match &object_poses {
            Some(a) => Some(poses_from(slice(a, "object_poses")?, "object_poses")?),
            None => None,
        };
        let env = &mut self.env;
        py.detach(|| env.reset(&env_ids, q, objects.as_deref()))
            .py_err()
    }

    fn step<'py>(
        &mut self,
        py: Python<'py>,
        joint_targets: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<()> {
        let t = slice(&joint_targets, "joint_targets")?;
        let env = &mut self.env;
        py.detach(|| env.step(t)).py_err()
    }

    /// Steps the worlds `env_ids` only, with `joint_targets (len(env_ids), dof)`.
    fn step_some<'py>(
        &mut self,
        py: Python<'py>,
        env_ids: Vec<usize>,
        joint_targets: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<()> {
        let t = slice(&joint_targets, "joint_targets")?;
        let env = &mut self.env;
        py.detach(|| env.step_some(&env_ids, t)).py_err()
    }

    /// `(N,)` how many times each world has been reset.
    fn reset_counts(&self) -> Vec<u64> {
        self.env.reset_counts().to_vec()
    }

    fn set_reset_counts(&mut self, env_ids: Vec<usize>, counts: Vec<u64>) -> PyResult<()> {
        self.env.set_reset_counts(&env_ids, &counts).py_err()
    }

    /// `(q (N,dof), qd (N,dof), sites (N,S,4,4), objects (N,O,4,4), object velocities
    /// (N,O,6), contact forces (N,C,O))`.
    #[allow(clippy::type_complexity)]
    fn observe<'py>(
        &self,
        py: Python<'py>,
    ) -> (
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray4<f64>>,
        Bound<'py, PyArray4<f64>>,
        Bound<'py, PyArray3<f64>>,
        Bound<'py, PyArray3<f64>>,
    ) {
        let (n, d, s, c, o) = self.sizes();
        let env = &self.env;
        let ob = py.detach(|| env.observe());
        let flat = |p: &[Rigid]| -> Vec<f64> { p.iter().flat_map(|r| r.to_row_major()).collect() };
        (
            Array2::from_shape_vec((n, d), ob.q)
                .unwrap()
                .into_pyarray(py),
            Array2::from_shape_vec((n, d), ob.qd)
                .unwrap()
                .into_pyarray(py),
            Array4::from_shape_vec((n, s, 4, 4), flat(&ob.sites))
                .unwrap()
                .into_pyarray(py),
            Array4::from_shape_vec((n, o, 4, 4), flat(&ob.objects))
                .unwrap()
                .into_pyarray(py),
            Array3::from_shape_vec((n, o, 6), ob.object_velocities)
                .unwrap()
                .into_pyarray(py),
            Array3::from_shape_vec((n, c, o), ob.contact_forces)
                .unwrap()
                .into_pyarray(py),
        )
    }
}
