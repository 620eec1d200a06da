//! A rapier world of the robot, a table and rigid objects, stepped at the control period with
//! joint PD targets, and what a learner reads from it: joint state, site frames, object state
//! and per-keypoint contact forces.
//!
//! The robot is built from its MJCF [`Model`] as rapier multibodies (reduced coordinates):
//! one body per jointed MJCF body, with bodies without a joint welded to their parent. Each
//! tree leaving a fixed link (an arm with its hand) is one multibody hanging from a fixed
//! anchor of its own, with rapier's tree-sparse dynamics (mass matrix over ancestors, no-fill
//! `LᵀDL` factorisation, explicit gyroscopic and Coriolis forces as MuJoCo's `implicitfast`).
//!
//! Every joint driven by a position actuator is a PD servo without a constraint row: a joint
//! spring `kp` towards the target and a damper `kv` that joins the joint damping, which is
//! implicit (in the mass matrix), as in MuJoCo's `implicitfast`. A damped servo's spring is
//! implicit too (`dt²·kp` in the mass matrix: its step response then follows MuJoCo's); an
//! undamped one's (the hand's, `kv = 0`) is an explicit force, which leaves the effective
//! mass the finger contacts see as the fingers' own. Gains are in N·m/rad as in MJCF;
//! `dampratio` becomes `kv = 2·dampratio·sqrt(kp·m)` with `m` the joint's apparent inertia,
//! MuJoCo's `dof_invweight0`. A fixed-tendon actuator `Σ cᵢ qᵢ` drives each of its joints
//! with the gains scaled by `cⱼ Σ cᵢ`, which equals the tendon's stiffness when the joints
//! move together. Joint damping, armature and friction loss are the MJCF values. A servo with
//! a force range is a force-based motor row instead, which clamps its force.
//!
//! Collision filtering: robot geoms touch objects and the table; objects touch everything; the
//! robot never touches itself. A robot contact takes the larger friction of the pair (MuJoCo's
//! rule), so the hand's 4.0 holds against any object. Frames: world z up (gravity −z), metres,
//! radians, seconds.

use crate::error::{invalid, Result, SimError};
use crate::kinematics::Model;
use crate::world::{
    from_pose, insert_object, insert_table, new_world, to_pose, ObjectSpec, TableSpec, WorldOptions,
};
use dexman_geom::Rigid;
use nalgebra::{UnitQuaternion, Vector3};
use rapier3d_f64::math::Vector;
use rapier3d_f64::prelude::{
    CCDSolver, Group, InteractionGroups, InteractionTestMode, JointAxis, MultibodyIndex,
    PhysicsPipeline, PhysicsWorld, RigidBodyHandle,
};

const ROBOT: Group = Group::GROUP_1;
const OBJECT: Group = Group::GROUP_2;
const TABLE: Group = Group::GROUP_3;
/// Collider `user_data` tags: the high bits say what the collider belongs to, the low bits
/// which one.
const TAG_ROBOT: u128 = 1 << 64;
const TAG_OBJECT: u128 = 2 << 64;

mod build;

fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}

/// What the world builds of the robot.
#[derive(Debug, Clone)]
pub struct RobotSpec<'a> {
    pub model: &'a Model,
    /// Pose of the description's world frame in the scene.
    pub base: Rigid,
    /// Initial joint values `(dof,)`; also the initial PD targets.
    pub q0: Vec<f64>,
    /// Sites whose world frames the world reports, in this order.
    pub sites: Vec<usize>,
    /// Cancel gravity on the robot's links (the PD servos then hold a pose without sag, as
    /// the gravity-compensated arms of a real humanoid do).
    pub gravity_compensation: bool,
    /// Sites that receive contact forces: each contact point on a robot body is given to the
    /// nearest of these sites on the same body (after welding); points on bodies without one
    /// are not counted.
    pub contact_sites: Vec<usize>,
}

/// Where a joint lives in rapier, and how it is driven.
#[derive(Debug, Clone, Copy)]
struct JointSlot {
    /// The multibody (index into `SceneWorld::multibodies`) and the link in it.
    mb: usize,
    link: usize,
    axis: JointAxis,
    /// Index of the joint's value in the rapier joint coordinates (the spatial axis).
    coord: usize,
    /// `(kp, kv)`; `None` for a joint no position actuator drives.
    gains: Option<(f64, f64)>,
    /// The actuator's force limit, N·m or N; `None` when it has none.
    max_force: Option<f64>,
    range: (f64, f64),
}

/// A robot body as rapier sees it: a link and the offset of an MJCF body from it.
#[derive(Debug, Clone, Copy)]
struct Attach {
    link: usize,
    offset: Rigid,
}

/// A world of the robot, the table and the objects (see the module documentation).
pub struct SceneWorld {
    world: PhysicsWorld,
    substeps: usize,
    dt: f64,
    links: Vec<RigidBodyHandle>,
    /// Each multibody; all hang from fixed anchors.
    multibodies: Vec<MultibodyIndex>,
    joints: Vec<JointSlot>,
    sites: Vec<Attach>,
    contact_sites: Vec<Attach>,
    objects: Vec<RigidBodyHandle>,
    /// Normal impulse summed over the current control step, `(contact sites × objects)`.
    impulse: Vec<f64>,
}

fn rigid(pos: &Vector3<f64>, rot: &UnitQuaternion<f64>) -> Rigid {
    Rigid {
        r: rot.to_rotation_matrix().into_inner(),
        t: *pos,
    }
}

fn vector(v: &Vector3<f64>) -> Vector {
    Vector::new(v[0], v[1], v[2])
}

fn model_error(reason: String) -> SimError {
    SimError::Model {
        path: "robot".into(),
        reason,
    }
}

impl SceneWorld {
    /// Builds the world. Errors name the body, geom or argument at fault.
    pub fn new(
        robot: Option<&RobotSpec>,
        table: Option<&TableSpec>,
        objects: &[ObjectSpec],
        o: &WorldOptions,
    ) -> Result<Self> {
        let mut world = new_world(o)?;
        if let Some(t) = table {
            insert_table(&mut world, t, o, groups(TABLE, ROBOT | OBJECT))?;
        }
        let objects = objects
            .iter()
            .enumerate()
            .map(|(k, obj)| {
                let h = insert_object(&mut world, k, obj, o, groups(OBJECT, Group::ALL))?;
                for c in world.bodies[h].colliders().to_vec() {
                    world.colliders[c].user_data = TAG_OBJECT | k as u128;
                }
                Ok(h)
            })
            .collect::<Result<Vec<_>>>()?;
        let mut s = SceneWorld {
            world,
            substeps: o.substeps,
            dt: o.dt,
            links: Vec::new(),
            multibodies: Vec::new(),
            joints: Vec::new(),
            sites: Vec::new(),
            contact_sites: Vec::new(),
            objects,
            impulse: Vec::new(),
        };
        if let Some(r) = robot {
            s.build_robot(r)?;
        }
        s.impulse = vec![0.0; s.contact_sites.len() * s.objects.len()];
        Ok(s)
    }

    /// Number of joint values of the robot (0 without one).
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    pub fn num_objects(&self) -> usize {
        self.objects.len()
    }

    pub fn num_sites(&self) -> usize {
        self.sites.len()
    }

    pub fn num_contact_sites(&self) -> usize {
        self.contact_sites.len()
    }

    /// A copy of this world with fresh solver workspaces: stepping the copy gives the same
    /// results as stepping a world built the same way.
    pub fn duplicate(&self) -> Self {
        let w = &self.world;
        SceneWorld {
            world: PhysicsWorld {
                gravity: w.gravity,
                integration_parameters: w.integration_parameters,
                physics_pipeline: PhysicsPipeline::new(),
                collision_pipeline: Default::default(),
                islands: w.islands.clone(),
                broad_phase: w.broad_phase.clone(),
                narrow_phase: w.narrow_phase.clone(),
                bodies: w.bodies.clone(),
                colliders: w.colliders.clone(),
                impulse_joints: w.impulse_joints.clone(),
                multibody_joints: w.multibody_joints.clone(),
                soft_bodies: w.soft_bodies.clone(),
                ccd_solver: CCDSolver::new(),
            },
            substeps: self.substeps,
            dt: self.dt,
            links: self.links.clone(),
            multibodies: self.multibodies.clone(),
            joints: self.joints.clone(),
            sites: self.sites.clone(),
            contact_sites: self.contact_sites.clone(),
            objects: self.objects.clone(),
            impulse: self.impulse.clone(),
        }
    }

    /// Sets the PD targets `(dof,)`, clamped to the joint ranges; joints no actuator drives
    /// ignore theirs.
    pub fn set_targets(&mut self, targets: &[f64]) -> Result<()> {
        if targets.len() != self.joints.len() {
            return Err(invalid(
                "targets",
                format!(
                    "expected {} values, got {}",
                    self.joints.len(),
                    targets.len()
                ),
            ));
        }
        dexman_geom::types::check_finite("targets", targets)?;
        for (s, &t) in self.joints.iter().zip(targets) {
            let Some((kp, kv)) = s.gains else {
                continue;
            };
            let t = t.clamp(s.range.0, s.range.1);
            let mb = self
                .world
                .multibody_joints
                .get_multibody_mut(self.multibodies[s.mb])
                .expect("exists");
            match s.max_force {
                None => mb.set_joint_spring(s.link, s.coord, kp, t),
                Some(f) => {
                    mb.link_mut(s.link)
                        .expect("link")
                        .joint
                        .data
                        .set_motor(s.axis, t, 0.0, kp, kv)
                        .set_motor_max_force(s.axis, f);
                }
            }
        }
        Ok(())
    }

    /// Puts the robot at rest at `q (dof,)`, without simulating the motion in between.
    pub fn set_robot_state(&mut self, q: &[f64]) -> Result<()> {
        let n = self.joints.len();
        if q.len() != n {
            return Err(invalid("q", format!("expected {n} joint values")));
        }
        dexman_geom::types::check_finite("q", q)?;
        for (i, &id) in self.multibodies.iter().enumerate() {
            let mb = self
                .world
                .multibody_joints
                .get_multibody_mut(id)
                .expect("exists");
            let mut disp = vec![0.0; mb.ndofs()];
            for (ji, s) in self.joints.iter().enumerate().filter(|(_, s)| s.mb == i) {
                let l = mb.link(s.link).expect("link");
                disp[l.assembly_id()] = q[ji] - l.joint().coords()[s.coord];
            }
            mb.apply_displacements(&disp);
            mb.generalized_velocity_mut().fill(0.0);
            mb.forward_kinematics(&self.world.bodies, true);
            mb.update_rigid_bodies(&mut self.world.bodies, true);
        }
        Ok(())
    }

    /// Puts object `k` at `pose` at rest.
    pub fn set_object_pose(&mut self, k: usize, pose: &Rigid) -> Result<()> {
        let h = *self
            .objects
            .get(k)
            .ok_or_else(|| invalid("object", format!("no object {k}")))?;
        let b = &mut self.world.bodies[h];
        b.set_position(to_pose(pose), true);
        b.set_linvel(Vector::ZERO, true);
        b.set_angvel(Vector::ZERO, true);
        Ok(())
    }

    /// Advances one control period (`substeps` physics steps), summing the contact impulses
    /// on the contact sites.
    pub fn step(&mut self) {
        self.impulse.iter_mut().for_each(|x| *x = 0.0);
        for _ in 0..self.substeps {
            self.world.step();
            if !self.contact_sites.is_empty() && !self.objects.is_empty() {
                self.gather_contacts();
            }
        }
    }

    fn gather_contacts(&mut self) {
        let w = &self.world;
        let n_obj = self.objects.len();
        for pair in w.narrow_phase.contact_pairs() {
            if !pair.has_any_active_contact() {
                continue;
            }
            let (c1, c2) = (&w.colliders[pair.collider1], &w.colliders[pair.collider2]);
            let (robot, object, robot_first) = match (c1.user_data >> 64, c2.user_data >> 64) {
                (1, 2) => (c1, c2, true),
                (2, 1) => (c2, c1, false),
                _ => continue,
            };
            let link = (robot.user_data & u64::MAX as u128) as usize;
            let k = (object.user_data & u64::MAX as u128) as usize;
            let link_pose = from_pose(w.bodies[self.links[link]].position());
            for manifold in pair.solver_manifolds() {
                for pt in &manifold.points {
                    if !(pt.data.impulse > 0.0) {
                        continue;
                    }
                    let local = if robot_first {
                        pt.local_p1
                    } else {
                        pt.local_p2
                    };
                    let p = robot.position().transform_point(local);
                    let p = Vector3::new(p.x, p.y, p.z);
                    let mut best = None;
                    for (s, a) in self.contact_sites.iter().enumerate() {
                        if a.link != link {
                            continue;
                        }
                        let d = (link_pose.r * a.offset.t + link_pose.t - p).norm();
                        if best.is_none_or(|(_, bd)| d < bd) {
                            best = Some((s, d));
                        }
                    }
                    if let Some((s, _)) = best {
                        self.impulse[s * n_obj + k] += pt.data.impulse;
                    }
                }
            }
        }
    }

    /// Joint values `(dof,)`.
    pub fn q(&self) -> Vec<f64> {
        self.joint_states().0
    }

    /// Joint velocities `(dof,)`.
    pub fn qd(&self) -> Vec<f64> {
        self.joint_states().1
    }

    /// Joint values and velocities `(dof,)` each, in one pass: the joints of one multibody
    /// come together, so each multibody is looked up once per run of its joints.
    pub fn joint_states(&self) -> (Vec<f64>, Vec<f64>) {
        let (mut q, mut qd) = (
            Vec::with_capacity(self.joints.len()),
            Vec::with_capacity(self.joints.len()),
        );
        let mut current = None;
        for s in &self.joints {
            let mb = match current {
                Some((i, mb)) if i == s.mb => mb,
                _ => {
                    let mb = self
                        .world
                        .multibody_joints
                        .get_multibody(self.multibodies[s.mb])
                        .expect("exists");
                    current = Some((s.mb, mb));
                    mb
                }
            };
            let l = mb.link(s.link).expect("link");
            q.push(l.joint().coords()[s.coord]);
            qd.push(mb.joint_velocity(l)[0]);
        }
        (q, qd)
    }

    /// World frames of the reported sites.
    pub fn site_poses(&self) -> Vec<Rigid> {
        self.sites
            .iter()
            .map(|a| from_pose(self.world.bodies[self.links[a.link]].position()).compose(&a.offset))
            .collect()
    }

    pub fn object_poses(&self) -> Vec<Rigid> {
        self.objects
            .iter()
            .map(|h| from_pose(self.world.bodies[*h].position()))
            .collect()
    }

    /// Linear (m/s) and angular (rad/s) velocity of each object, world frame.
    pub fn object_velocities(&self) -> Vec<[f64; 6]> {
        self.objects
            .iter()
            .map(|h| {
                let b = &self.world.bodies[*h];
                let (v, w) = (b.linvel(), b.angvel());
                [v.x, v.y, v.z, w.x, w.y, w.z]
            })
            .collect()
    }

    /// Mean normal contact force (N) over the last control period on each contact site from
    /// each object, `(contact sites × objects)` row-major.
    pub fn contact_forces(&self) -> Vec<f64> {
        self.impulse.iter().map(|i| i / self.dt).collect()
    }

    /// Pose of rapier body `link` (for tests and diagnostics).
    pub fn link_pose(&self, link: usize) -> Rigid {
        from_pose(self.world.bodies[self.links[link]].position())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mjcf;

    fn g1() -> Model {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../python/dexman/robots/g1_shadow.xml"
        );
        mjcf::load(std::path::Path::new(path)).unwrap()
    }

    fn robot(m: &Model, q0: Vec<f64>) -> RobotSpec<'_> {
        let kp: Vec<usize> = m
            .sites
            .iter()
            .enumerate()
            .filter(|(_, s)| s.name.ends_with("_tip") || s.name.ends_with("_mcp"))
            .map(|(i, _)| i)
            .collect();
        RobotSpec {
            model: m,
            base: Rigid::identity(),
            q0,
            sites: (0..m.sites.len()).collect(),
            gravity_compensation: true,
            contact_sites: kp,
        }
    }

    #[test]
    fn the_robot_holds_its_pose_and_matches_the_kinematics() {
        let m = g1();
        let mut q0 = vec![0.0; m.dof()];
        q0[m.joint_index("left_elbow_joint").unwrap()] = 0.8;
        q0[m.joint_index("right_shoulder_pitch_joint").unwrap()] = -0.5;
        let mut w = SceneWorld::new(
            Some(&robot(&m, q0.clone())),
            None,
            &[],
            &WorldOptions::default(),
        )
        .unwrap();
        let f = m.frames(&q0);
        for (s, p) in w.site_poses().iter().enumerate() {
            let want = m.site_frame(&f, s);
            assert!((p.t - want.t).norm() < 1e-9, "site {}", m.sites[s].name);
            assert!((p.r - want.r).norm() < 1e-9, "site {}", m.sites[s].name);
        }
        for _ in 0..30 {
            w.step();
        }
        let q = w.q();
        let err = q
            .iter()
            .zip(&q0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 0.02, "max joint drift {err}");
    }

    #[test]
    fn each_arm_and_hand_is_one_tree_sparse_multibody_without_servo_rows() {
        let m = g1();
        let w = SceneWorld::new(
            Some(&robot(&m, vec![0.0; m.dof()])),
            None,
            &[],
            &WorldOptions::default(),
        )
        .unwrap();
        assert_eq!(w.multibodies.len(), 2);
        assert_eq!(w.world.impulse_joints.iter().count(), 0);
        for &id in &w.multibodies {
            let mb = w.world.multibody_joints.get_multibody(id).unwrap();
            assert!(mb.tree_sparse() && !mb.implicit_gyroscopic());
            assert_eq!(mb.ndofs(), m.dof() / 2);
            // No motor rows: every servo is a joint spring and damper.
            assert!(mb.links().all(|l| l.joint().data.motor_axes.is_empty()));
        }
        let arm = m.joint_index("left_elbow_joint").unwrap();
        let finger = m.joint_index("lh_FFJ3").unwrap();
        let spring_is_explicit = |j: usize| {
            let s = w.joints[j];
            let mb = w.world.multibody_joints.get_multibody(w.multibodies[s.mb]);
            mb.unwrap()
                .link(s.link)
                .unwrap()
                .joint()
                .spring_is_explicit(s.coord)
        };
        assert!(!spring_is_explicit(arm) && spring_is_explicit(finger));
    }

    #[test]
    fn a_pd_joint_tracks_a_step_target() {
        let m = g1();
        let q0 = vec![0.0; m.dof()];
        let mut w = SceneWorld::new(
            Some(&robot(&m, q0.clone())),
            None,
            &[],
            &WorldOptions::default(),
        )
        .unwrap();
        let j = m.joint_index("left_elbow_joint").unwrap();
        let f = m.joint_index("lh_FFJ3").unwrap();
        let mut target = q0.clone();
        target[j] = 0.6;
        target[f] = 1.0;
        w.set_targets(&target).unwrap();
        let mut trace = Vec::new();
        for _ in 0..60 {
            w.step();
            trace.push((w.q()[j], w.q()[f]));
        }
        let (e, fi) = trace[59];
        assert!((e - 0.6).abs() < 0.01, "elbow {e}");
        assert!((fi - 1.0).abs() < 0.05, "finger {fi}");
    }

    #[test]
    fn unbuildable_descriptions_are_named() {
        let text = |geom: &str, joints: &str| {
            format!(
                r#"<mujoco><worldbody><body name="base"><body name="arm">{joints}
                <inertial mass="1" diaginertia="0.01 0.01 0.01"/>{geom}</body></body>
                </worldbody></mujoco>"#
            )
        };
        let j = r#"<joint name="a" axis="0 0 1"/>"#;
        for (geom, joints, says) in [
            (
                r#"<geom type="mesh" mesh="m"/>"#,
                j,
                "type \"mesh\" is not simulated",
            ),
            (
                r#"<geom size="0.1"/>"#,
                r#"<joint name="a"/><joint name="b" axis="1 0 0"/>"#,
                "2 joints",
            ),
        ] {
            let m = mjcf::parse(&text(geom, joints), "t.xml").unwrap();
            let spec = RobotSpec {
                model: &m,
                base: Rigid::identity(),
                q0: vec![0.0; m.dof()],
                sites: vec![],
                gravity_compensation: true,
                contact_sites: vec![],
            };
            let e = SceneWorld::new(Some(&spec), None, &[], &WorldOptions::default())
                .err()
                .expect("refused")
                .to_string();
            assert!(e.contains("arm") && e.contains(says), "{e}");
        }
        // A visual-only mesh is fine.
        let m = mjcf::parse(
            &text(
                r#"<geom type="mesh" mesh="m" contype="0" conaffinity="0"/>"#,
                j,
            ),
            "t.xml",
        )
        .unwrap();
        let spec = RobotSpec {
            model: &m,
            base: Rigid::identity(),
            q0: vec![0.0],
            sites: vec![],
            gravity_compensation: true,
            contact_sites: vec![],
        };
        assert!(SceneWorld::new(Some(&spec), None, &[], &WorldOptions::default()).is_ok());
    }
}
