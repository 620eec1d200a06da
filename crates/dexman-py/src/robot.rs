//! Bindings of the robot model: MJCF reading, batched FK, Jacobians and IK.

use crate::conv::*;
use crate::error::{invalid, IntoPy};
use dexman_sim::ik::{self, IkOptions, IkTask};
use dexman_sim::{mjcf, Model};
use numpy::ndarray::{Array2, Array4};
use numpy::{
    IntoPyArray, PyArray2, PyArray4, PyReadonlyArray, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

/// The kinematic tree of a robot read from MJCF (see `dexman.robot.Robot`).
#[pyclass(frozen, module = "dexman._core")]
pub struct RobotModel {
    model: Model,
}

fn q_slice<'a>(q: &'a PyReadonlyArray2<'_, f64>, dof: usize) -> PyResult<&'a [f64]> {
    if q.shape()[1] != dof {
        return Err(invalid(
            "q",
            format!("expected shape (N, {dof}), got {:?}", q.shape()),
        ));
    }
    slice(q, "q")
}

impl RobotModel {
    pub(crate) fn model(&self) -> &Model {
        &self.model
    }
}

#[pymethods]
impl RobotModel {
    #[staticmethod]
    fn from_file(path: &str) -> PyResult<Self> {
        Ok(RobotModel {
            model: mjcf::load(std::path::Path::new(path)).py_err()?,
        })
    }

    #[staticmethod]
    fn from_string(text: &str, name: &str) -> PyResult<Self> {
        Ok(RobotModel {
            model: mjcf::parse(text, name).py_err()?,
        })
    }

    #[getter]
    fn dof(&self) -> usize {
        self.model.dof()
    }

    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.model.joints.iter().map(|j| j.name.clone()).collect()
    }

    #[getter]
    fn body_names(&self) -> Vec<String> {
        self.model.bodies.iter().map(|b| b.name.clone()).collect()
    }

    #[getter]
    fn site_names(&self) -> Vec<String> {
        self.model.sites.iter().map(|s| s.name.clone()).collect()
    }

    /// Every geom: `(body, kind, size, pos, quat_wxyz)` in the body frame, with `kind` one of
    /// "sphere" (size: radius), "capsule"/"cylinder" (radius, half-length along z) and "box"
    /// (half extents); metres.
    #[allow(clippy::type_complexity)]
    fn geoms(&self) -> Vec<(usize, &'static str, [f64; 3], [f64; 3], [f64; 4])> {
        use dexman_sim::kinematics::GeomShape;
        let mut out = Vec::new();
        for (b, body) in self.model.bodies.iter().enumerate() {
            for g in &body.geoms {
                let (kind, size) = match g.shape {
                    GeomShape::Sphere { radius } => ("sphere", [radius, 0.0, 0.0]),
                    GeomShape::Capsule {
                        radius,
                        half_length,
                    } => ("capsule", [radius, half_length, 0.0]),
                    GeomShape::Cylinder {
                        radius,
                        half_length,
                    } => ("cylinder", [radius, half_length, 0.0]),
                    GeomShape::Box { half } => ("box", [half[0], half[1], half[2]]),
                    // Not simulated either (the world builder names it); nothing to draw.
                    GeomShape::Unsupported(_) => continue,
                };
                let q = g.rot.quaternion();
                out.push((
                    b,
                    kind,
                    size,
                    [g.pos[0], g.pos[1], g.pos[2]],
                    [q.w, q.i, q.j, q.k],
                ));
            }
        }
        out
    }

    /// Parent body index of each body (-1 for a root).
    #[getter]
    fn body_parents(&self) -> Vec<i64> {
        self.model
            .bodies
            .iter()
            .map(|b| b.parent.map_or(-1, |p| p as i64))
            .collect()
    }

    /// `(dof, 2)` lower and upper limits (±inf when unlimited).
    #[getter]
    fn limits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let l: Vec<f64> = self
            .model
            .limits()
            .into_iter()
            .flat_map(|(a, b)| [a, b])
            .collect();
        Array2::from_shape_vec((self.model.dof(), 2), l)
            .unwrap()
            .into_pyarray(py)
    }

    /// Indices of the joints that move a site, ascending.
    fn site_joints(&self, site: usize) -> PyResult<Vec<usize>> {
        if site >= self.model.sites.len() {
            return Err(invalid("site", format!("index {site} out of range")));
        }
        Ok(self.model.site_joints(site).to_vec())
    }

    fn fk<'py>(
        &self,
        py: Python<'py>,
        q: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray4<f64>>> {
        let qs = q_slice(&q, self.model.dof())?;
        let m = &self.model;
        let poses = py.detach(|| m.fk_batch(qs)).py_err()?;
        let (n, b) = (q.shape()[0], m.bodies.len());
        Ok(Array4::from_shape_vec((n, b, 4, 4), poses.into_flattened())
            .unwrap()
            .into_pyarray(py))
    }

    fn site_poses<'py>(
        &self,
        py: Python<'py>,
        q: PyReadonlyArray2<'py, f64>,
        sites: Vec<usize>,
    ) -> PyResult<Bound<'py, PyArray4<f64>>> {
        let qs = q_slice(&q, self.model.dof())?;
        let m = &self.model;
        let s = sites.clone();
        let poses = py.detach(|| m.site_poses_batch(qs, &s)).py_err()?;
        Ok(
            Array4::from_shape_vec((q.shape()[0], sites.len(), 4, 4), poses.into_flattened())
                .unwrap()
                .into_pyarray(py),
        )
    }

    fn site_jacobians<'py>(
        &self,
        py: Python<'py>,
        q: PyReadonlyArray2<'py, f64>,
        sites: Vec<usize>,
    ) -> PyResult<Bound<'py, PyArray4<f64>>> {
        let qs = q_slice(&q, self.model.dof())?;
        let m = &self.model;
        let s = sites.clone();
        let jac = py.detach(|| m.site_jacobians_batch(qs, &s)).py_err()?;
        Ok(
            Array4::from_shape_vec((q.shape()[0], sites.len(), 6, m.dof()), jac)
                .unwrap()
                .into_pyarray(py),
        )
    }

    /// `(q (N,dof), pos_error (N,K), rot_error (N,K), converged (N,))`.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (targets, sites, joints, q_init, trajectory, pos_tolerance, rot_tolerance, max_iterations, restarts, seed))]
    fn ik<'py>(
        &self,
        py: Python<'py>,
        targets: PyReadonlyArray<'py, f64, numpy::Ix4>,
        sites: Vec<usize>,
        joints: Vec<usize>,
        q_init: PyReadonlyArray2<'py, f64>,
        trajectory: bool,
        pos_tolerance: f64,
        rot_tolerance: f64,
        max_iterations: usize,
        restarts: usize,
        seed: u64,
    ) -> PyResult<(
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray2<f64>>,
        Bound<'py, numpy::PyArray1<bool>>,
    )> {
        let ts = targets.shape().to_vec();
        if ts[1] != sites.len() || ts[2] != 4 || ts[3] != 4 {
            return Err(invalid(
                "targets",
                format!("expected shape (N, {}, 4, 4), got {ts:?}", sites.len()),
            ));
        }
        let m = &self.model;
        let task = IkTask::new(m, sites.clone(), joints).py_err()?;
        let t = slice(&targets, "targets")?.as_chunks::<16>().0;
        let q0 = q_slice(&q_init, m.dof())?;
        let o = IkOptions {
            pos_tolerance,
            rot_tolerance,
            max_iterations,
            restarts,
            seed,
            ..IkOptions::default()
        };
        let sols = py
            .detach(|| {
                if trajectory {
                    ik::solve_trajectory(m, &task, t, q0, &o)
                } else {
                    ik::solve_batch(m, &task, t, q0, &o)
                }
            })
            .py_err()?;
        let (n, k) = (sols.len(), sites.len());
        let mut q = Vec::with_capacity(n * m.dof());
        let mut pe = Vec::with_capacity(n * k);
        let mut re = Vec::with_capacity(n * k);
        let mut ok = Vec::with_capacity(n);
        for s in sols {
            q.extend(s.q);
            pe.extend(s.pos_error);
            re.extend(s.rot_error);
            ok.push(s.converged);
        }
        Ok((
            Array2::from_shape_vec((n, m.dof()), q)
                .unwrap()
                .into_pyarray(py),
            Array2::from_shape_vec((n, k), pe).unwrap().into_pyarray(py),
            Array2::from_shape_vec((n, k), re).unwrap().into_pyarray(py),
            vec_out(py, ok),
        ))
    }
}
