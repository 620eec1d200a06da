//! The kinematic tree of a robot and its batched forward kinematics and Jacobians.
//!
//! Semantics follow MuJoCo's `mj_kinematics`: a body's frame is its parent's composed with the
//! body's fixed offset (`pos`, `rot`), then with each of its joints in order; a hinge rotates
//! the body about `axis` through `anchor` (both in the body frame), a slide translates it
//! along `axis`. `q` holds one value per joint, in description order.

use crate::error::{invalid, Result};
use dexman_geom::parallel;
use dexman_geom::Rigid;
use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    Hinge,
    Slide,
}

#[derive(Debug, Clone)]
pub struct Body {
    pub name: String,
    pub parent: Option<usize>,
    /// Offset from the parent frame at zero joint values.
    pub pos: Vector3<f64>,
    pub rot: UnitQuaternion<f64>,
    /// Joints of this body, applied in order.
    pub joints: Vec<usize>,
    /// Mass properties, when the description gives them; otherwise the simulator derives
    /// them from the geoms at their density.
    pub inertial: Option<Inertial>,
    /// Collision and visual geometry (body frame).
    pub geoms: Vec<Geom>,
}

/// Mass (kg), centre of mass and principal inertia (kg·m²) about it, in the body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertial {
    pub mass: f64,
    pub pos: Vector3<f64>,
    /// Rotation from the principal axes to the body frame.
    pub rot: UnitQuaternion<f64>,
    pub diag: Vector3<f64>,
}

/// A geom's shape, MuJoCo sizes: capsules and cylinders lie along their local z.
#[derive(Debug, Clone, PartialEq)]
pub enum GeomShape {
    Sphere {
        radius: f64,
    },
    Capsule {
        radius: f64,
        half_length: f64,
    },
    Cylinder {
        radius: f64,
        half_length: f64,
    },
    Box {
        half: Vector3<f64>,
    },
    /// A type the simulator does not build (mesh, plane, ellipsoid, ...): its MJCF name.
    Unsupported(String),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Geom {
    pub shape: GeomShape,
    pub pos: Vector3<f64>,
    pub rot: UnitQuaternion<f64>,
    /// Sliding friction coefficient.
    pub friction: f64,
    /// MuJoCo's `contype`/`conaffinity`: a geom with both zero never collides.
    pub contype: u32,
    pub conaffinity: u32,
    /// kg/m³, used when the body has no inertial.
    pub density: f64,
}

/// How an actuator drives the joints: one joint, or a fixed tendon `Σ coef·q`.
#[derive(Debug, Clone, PartialEq)]
pub struct Actuator {
    pub name: String,
    /// `(joint, coefficient)`; a joint actuator has one entry with coefficient 1.
    pub transmission: Vec<(usize, f64)>,
    /// Position gain (N·m/rad or N/m) and velocity gain of the PD servo.
    pub kp: f64,
    pub kv: f64,
    /// MuJoCo's `dampratio`: when given, the simulator sets `kv` from the joint inertia.
    pub dampratio: Option<f64>,
    /// Force limit, when the description gives one.
    pub forcerange: Option<(f64, f64)>,
}

#[derive(Debug, Clone)]
pub struct Joint {
    pub name: String,
    pub body: usize,
    pub kind: JointKind,
    /// Unit axis in the body frame.
    pub axis: Vector3<f64>,
    /// Point the hinge turns about, in the body frame.
    pub anchor: Vector3<f64>,
    /// `(lower, upper)` in radians (hinge) or metres (slide); `None` when unlimited.
    pub range: Option<(f64, f64)>,
    /// Viscous damping (N·m·s/rad), reflected rotor inertia (kg·m²) and dry friction (N·m).
    pub damping: f64,
    pub armature: f64,
    pub frictionloss: f64,
}

#[derive(Debug, Clone)]
pub struct Site {
    pub name: String,
    pub body: usize,
    pub pos: Vector3<f64>,
    pub rot: UnitQuaternion<f64>,
}

/// A robot's kinematic tree. Bodies are in depth-first order (a parent before its children).
#[derive(Debug, Clone, Default)]
pub struct Model {
    pub bodies: Vec<Body>,
    pub joints: Vec<Joint>,
    pub sites: Vec<Site>,
    /// Position servos (`<actuator><position>`), in description order.
    pub actuators: Vec<Actuator>,
    /// Body pairs whose contacts the description excludes.
    pub excludes: Vec<(usize, usize)>,
    /// For each body, the joints that move it (its own and its ancestors'), ascending.
    pub(crate) moved_by: Vec<Vec<usize>>,
}

/// World frames of one configuration.
#[derive(Debug, Clone)]
pub struct Frames {
    pub bodies: Vec<Rigid>,
    /// World axis and anchor of each joint.
    pub joint_axis: Vec<Vector3<f64>>,
    pub joint_anchor: Vec<Vector3<f64>>,
}

fn rigid(r: Matrix3<f64>, t: Vector3<f64>) -> Rigid {
    Rigid { r, t }
}

impl Model {
    pub(crate) fn finish(&mut self) {
        self.moved_by = Vec::with_capacity(self.bodies.len());
        for b in 0..self.bodies.len() {
            let mut js = match self.bodies[b].parent {
                Some(p) => self.moved_by[p].clone(),
                None => Vec::new(),
            };
            js.extend(&self.bodies[b].joints);
            js.sort_unstable();
            self.moved_by.push(js);
        }
    }

    /// Number of joint values (one per hinge or slide joint).
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// `(lower, upper)` per joint; unlimited joints get `(-inf, inf)`.
    pub fn limits(&self) -> Vec<(f64, f64)> {
        self.joints
            .iter()
            .map(|j| j.range.unwrap_or((f64::NEG_INFINITY, f64::INFINITY)))
            .collect()
    }

    pub fn site_index(&self, name: &str) -> Result<usize> {
        self.sites
            .iter()
            .position(|s| s.name == name)
            .ok_or_else(|| invalid("site", format!("no site named \"{name}\"")))
    }

    pub fn joint_index(&self, name: &str) -> Result<usize> {
        self.joints
            .iter()
            .position(|j| j.name == name)
            .ok_or_else(|| invalid("joint", format!("no joint named \"{name}\"")))
    }

    /// Joints that move `site`, ascending.
    pub fn site_joints(&self, site: usize) -> &[usize] {
        &self.moved_by[self.sites[site].body]
    }

    /// Checks a flat batch of configurations `(N·dof)`; returns `N`.
    pub fn check_q(&self, arg: &str, q: &[f64]) -> Result<usize> {
        let n = self.dof();
        if n == 0 {
            return if q.is_empty() {
                Ok(0)
            } else {
                Err(invalid(arg, "the robot has no joints"))
            };
        }
        if !q.len().is_multiple_of(n) {
            return Err(invalid(
                arg,
                format!("expected shape (N, {n}), got {} values", q.len()),
            ));
        }
        dexman_geom::types::check_finite(arg, q)?;
        Ok(q.len() / n)
    }

    /// World frames of the bodies and joints at configuration `q (dof,)`.
    pub fn frames(&self, q: &[f64]) -> Frames {
        let mut f = Frames {
            bodies: Vec::with_capacity(self.bodies.len()),
            joint_axis: vec![Vector3::zeros(); self.joints.len()],
            joint_anchor: vec![Vector3::zeros(); self.joints.len()],
        };
        for b in 0..self.bodies.len() {
            let pose = self.body_frame(&mut f, b, q);
            f.bodies.push(pose);
        }
        f
    }

    /// The frames of `chain` only: `chain` lists body indices in ascending order, each body's
    /// parent before it (e.g. [`Model::chain`]). The other bodies' poses are the identity and
    /// their joints' axes and anchors zero; the listed ones are exactly those of
    /// [`Model::frames`].
    pub fn frames_of(&self, q: &[f64], chain: &[usize]) -> Frames {
        let mut f = Frames {
            bodies: vec![rigid(Matrix3::identity(), Vector3::zeros()); self.bodies.len()],
            joint_axis: vec![Vector3::zeros(); self.joints.len()],
            joint_anchor: vec![Vector3::zeros(); self.joints.len()],
        };
        for &b in chain {
            f.bodies[b] = self.body_frame(&mut f, b, q);
        }
        f
    }

    /// The bodies `bodies` and all their ancestors, ascending: what [`Model::frames_of`] needs
    /// to place them.
    pub fn chain(&self, bodies: &[usize]) -> Vec<usize> {
        let mut keep = vec![false; self.bodies.len()];
        for &b in bodies {
            let mut at = Some(b);
            while let Some(i) = at.filter(|&i| !keep[i]) {
                keep[i] = true;
                at = self.bodies[i].parent;
            }
        }
        (0..self.bodies.len()).filter(|&i| keep[i]).collect()
    }

    /// Body `b`'s world frame from its parent's (already in `f.bodies`), recording the world
    /// axis and anchor of each of its joints in `f`.
    fn body_frame(&self, f: &mut Frames, b: usize, q: &[f64]) -> Rigid {
        let body = &self.bodies[b];
        let (pr, pt) = match body.parent {
            Some(p) => (f.bodies[p].r, f.bodies[p].t),
            None => (Matrix3::identity(), Vector3::zeros()),
        };
        let mut r = pr * body.rot.to_rotation_matrix().into_inner();
        let mut t = pr * body.pos + pt;
        for &ji in &body.joints {
            let j = &self.joints[ji];
            let axis_w = r * j.axis;
            let anchor_w = t + r * j.anchor;
            match j.kind {
                JointKind::Hinge => {
                    r *= Rotation3::from_axis_angle(&Unit::new_unchecked(j.axis), q[ji])
                        .into_inner();
                    t = anchor_w - r * j.anchor;
                }
                JointKind::Slide => t += axis_w * q[ji],
            }
            f.joint_axis[ji] = axis_w;
            f.joint_anchor[ji] = anchor_w;
        }
        rigid(r, t)
    }

    /// World frame of site `s` given the body frames.
    pub fn site_frame(&self, frames: &Frames, s: usize) -> Rigid {
        let site = &self.sites[s];
        let b = &frames.bodies[site.body];
        rigid(
            b.r * site.rot.to_rotation_matrix().into_inner(),
            b.t + b.r * site.pos,
        )
    }

    /// Geometric Jacobian `(6, dof)` row-major of the point `p` (world) fixed to `body`:
    /// rows 0–2 the linear velocity, rows 3–5 the angular velocity (world frame), as MuJoCo's
    /// `mj_jac` (`jacp` over `jacr`).
    pub fn point_jacobian(&self, frames: &Frames, body: usize, p: &Vector3<f64>) -> Vec<f64> {
        let n = self.dof();
        let mut jac = vec![0.0; 6 * n];
        for &ji in &self.moved_by[body] {
            let a = frames.joint_axis[ji];
            let (lin, ang) = match self.joints[ji].kind {
                JointKind::Hinge => (a.cross(&(p - frames.joint_anchor[ji])), a),
                JointKind::Slide => (a, Vector3::zeros()),
            };
            for k in 0..3 {
                jac[k * n + ji] = lin[k];
                jac[(3 + k) * n + ji] = ang[k];
            }
        }
        jac
    }

    /// Body poses for each configuration of `q (N·dof)`: `(N·B)` row-major 4×4, frame-major.
    pub fn fk_batch(&self, q: &[f64]) -> Result<Vec<[f64; 16]>> {
        let n = self.check_q("q", q)?;
        let (d, b) = (self.dof(), self.bodies.len());
        let mut out = vec![[0.0; 16]; n * b];
        // Each configuration writes its own run of the output: no per-item vectors to gather.
        parallel::for_each_chunk_mut(&mut out, b * 64, |c, chunk| {
            for (k, poses) in chunk.chunks_mut(b).enumerate() {
                let i = c * 64 + k;
                let f = self.frames(&q[i * d..(i + 1) * d]);
                for (dst, src) in poses.iter_mut().zip(&f.bodies) {
                    *dst = src.to_row_major();
                }
            }
        });
        Ok(out)
    }

    /// Poses of `sites` for each configuration: `(N·S)` row-major 4×4, frame-major.
    pub fn site_poses_batch(&self, q: &[f64], sites: &[usize]) -> Result<Vec<[f64; 16]>> {
        let n = self.check_q("q", q)?;
        self.check_sites(sites)?;
        let (d, s) = (self.dof(), sites.len());
        let mut out = vec![[0.0; 16]; n * s];
        if s == 0 {
            return Ok(out);
        }
        parallel::for_each_chunk_mut(&mut out, s * 64, |c, chunk| {
            for (k, poses) in chunk.chunks_mut(s).enumerate() {
                let i = c * 64 + k;
                let f = self.frames(&q[i * d..(i + 1) * d]);
                for (dst, &site) in poses.iter_mut().zip(sites) {
                    *dst = self.site_frame(&f, site).to_row_major();
                }
            }
        });
        Ok(out)
    }

    /// Jacobians of `sites` for each configuration: `(N·S·6·dof)`, frame-major.
    pub fn site_jacobians_batch(&self, q: &[f64], sites: &[usize]) -> Result<Vec<f64>> {
        let n = self.check_q("q", q)?;
        self.check_sites(sites)?;
        let d = self.dof();
        let per = parallel::map_range(n, 32, |i| {
            let f = self.frames(&q[i * d..(i + 1) * d]);
            let mut out = Vec::with_capacity(sites.len() * 6 * d);
            for &s in sites {
                let p = self.site_frame(&f, s).t;
                out.extend(self.point_jacobian(&f, self.sites[s].body, &p));
            }
            out
        });
        Ok(per.into_iter().flatten().collect())
    }

    fn check_sites(&self, sites: &[usize]) -> Result<()> {
        match sites.iter().find(|&&s| s >= self.sites.len()) {
            Some(s) => Err(invalid(
                "sites",
                format!(
                    "site index {s} out of range (the robot has {})",
                    self.sites.len()
                ),
            )),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARM: &str = r#"<mujoco><compiler angle="degree"/>
      <default><joint axis="0 1 0"/><default class="z"><joint axis="0 0 1" range="-90 90"/></default></default>
      <worldbody><body name="base" pos="0 0 1">
        <body name="a" pos="0 0 0.5" childclass="z"><joint name="j0"/>
          <body name="b" pos="1 0 0" euler="0 0 90"><joint name="j1" class="main" pos="0.1 0 0"/>
            <site name="tip" pos="1 0 0" zaxis="1 0 0"/>
            <body name="c" pos="1 0 0"><joint name="s" type="slide" axis="1 0 0"/></body>
          </body>
        </body>
      </body></worldbody></mujoco>"#;

    #[test]
    fn reads_defaults_classes_and_angles() {
        let m = crate::mjcf::parse(ARM, "arm.xml").unwrap();
        assert_eq!(m.dof(), 3);
        assert_eq!(m.joints[0].axis, Vector3::z());
        let (lo, hi) = m.joints[0].range.unwrap();
        assert!(
            (lo + std::f64::consts::FRAC_PI_2).abs() < 1e-12
                && (hi - std::f64::consts::FRAC_PI_2).abs() < 1e-12
        );
        assert_eq!(m.joints[1].axis, Vector3::y());
        assert!(m.joints[1].range.is_none());
        assert_eq!(m.site_joints(0), &[0, 1]);
    }

    #[test]
    fn forward_kinematics_by_hand() {
        let m = crate::mjcf::parse(ARM, "arm.xml").unwrap();
        // j0 = 90° about z turns body b's offset (1, 0, 0) onto +y.
        let f = m.frames(&[std::f64::consts::FRAC_PI_2, 0.0, 0.25]);
        let b = &f.bodies[2];
        assert!((b.t - Vector3::new(0.0, 1.0, 1.5)).norm() < 1e-12);
        // b is turned a further 90° (euler): its x axis points along world -x.
        assert!((b.r * Vector3::x() - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        let tip = m.site_frame(&f, 0);
        assert!((tip.t - Vector3::new(-1.0, 1.0, 1.5)).norm() < 1e-12);
        // The slide moves body c along b's x axis.
        assert!((f.bodies[3].t - Vector3::new(-1.25, 1.0, 1.5)).norm() < 1e-12);
    }

    #[test]
    fn frames_of_a_chain_are_those_of_the_whole_tree() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../python/dexman/robots/g1_shadow.xml"
        );
        let m = crate::mjcf::load(std::path::Path::new(path)).unwrap();
        let wrist = m.site_index("right_wrist").unwrap();
        let body = m.sites[wrist].body;
        let chain = m.chain(&[body]);
        // Ascending, closed under parents, and far shorter than the tree.
        assert!(chain.windows(2).all(|w| w[0] < w[1]));
        assert!(chain
            .iter()
            .all(|&b| m.bodies[b].parent.is_none_or(|p| chain.contains(&p))));
        assert!(chain.contains(&body) && chain.len() < m.bodies.len() / 2);
        let q: Vec<f64> = (0..m.dof()).map(|i| 0.37 * (i as f64).sin()).collect();
        let (all, part) = (m.frames(&q), m.frames_of(&q, &chain));
        for &b in &chain {
            assert_eq!(all.bodies[b].r, part.bodies[b].r);
            assert_eq!(all.bodies[b].t, part.bodies[b].t);
        }
        for &j in m.site_joints(wrist) {
            assert_eq!(all.joint_axis[j], part.joint_axis[j]);
            assert_eq!(all.joint_anchor[j], part.joint_anchor[j]);
        }
        let p = m.site_frame(&all, wrist).t;
        assert_eq!(
            m.point_jacobian(&all, body, &p),
            m.point_jacobian(&part, body, &p)
        );
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = crate::mjcf::parse(ARM, "arm.xml").unwrap();
        let q = [0.3, -0.7, 0.1];
        let f = m.frames(&q);
        let jac = m.point_jacobian(&f, 3, &f.bodies[3].t);
        let h = 1e-7;
        for j in 0..3 {
            let mut qp = q;
            qp[j] += h;
            let fp = m.frames(&qp);
            let dp = (fp.bodies[3].t - f.bodies[3].t) / h;
            // The skew part of ΔR is sin(θ)·axis: accurate for tiny θ, unlike acos of the trace.
            let d = fp.bodies[3].r * f.bodies[3].r.transpose();
            let dr = Vector3::new(
                d[(2, 1)] - d[(1, 2)],
                d[(0, 2)] - d[(2, 0)],
                d[(1, 0)] - d[(0, 1)],
            ) / (2.0 * h);
            for k in 0..3 {
                assert!((jac[k * 3 + j] - dp[k]).abs() < 1e-6);
                assert!(
                    (jac[(3 + k) * 3 + j] - dr[k]).abs() < 1e-6,
                    "j{j} k{k} {} vs {}",
                    jac[(3 + k) * 3 + j],
                    dr[k]
                );
            }
        }
    }

    #[test]
    fn refuses_what_it_cannot_read() {
        for bad in [
            "<robot/>",
            "<mujoco><worldbody><body><joint type=\"ball\"/></body></worldbody></mujoco>",
            "<mujoco><worldbody><body><joint axis=\"0 0 0\"/></body></worldbody></mujoco>",
            "<mujoco><worldbody><body><joint class=\"nope\"/></body></worldbody></mujoco>",
            "<mujoco><worldbody><body pos=\"1 2\"/></worldbody></mujoco>",
            "<mujoco><worldbody/></mujoco>",
            "<mujoco><worldbody><body><frame/></body></worldbody></mujoco>",
            "<mujoco><worldbody><body quat=\"1 0 0 0\" euler=\"0 0 1\"/></worldbody></mujoco>",
            "<mujoco><worldbody><body><site fromto=\"0 0 0 1 0 0\"/></body></worldbody></mujoco>",
            "<mujoco><compiler autolimits=\"false\"/><worldbody><body><joint range=\"0 1\"/></body></worldbody></mujoco>",
        ] {
            assert!(
                matches!(
                    crate::mjcf::parse(bad, "x.xml"),
                    Err(crate::SimError::Model { .. })
                ),
                "{bad}"
            );
        }
        // A free joint on a root body is the scene's to place.
        let m = crate::mjcf::parse("<mujoco><worldbody><body><freejoint/><body><joint/></body></body></worldbody></mujoco>", "x.xml").unwrap();
        assert_eq!(m.dof(), 1);
    }
}
