//! Building a [`SceneWorld`]'s robot from its MJCF [`Model`]: links, multibody joints and their
//! PD servos, colliders with their filtering, reported and contact sites (see the parent module
//! for the conventions).

use super::*;
use crate::kinematics::{GeomShape, JointKind};
use rapier3d_f64::math::Rotation;
use rapier3d_f64::prelude::{
    CoefficientCombineRule, ColliderBuilder, GenericJointBuilder, JointAxesMask, MassProperties,
    MotorModel, RigidBodyBuilder,
};

impl SceneWorld {
    pub(super) fn build_robot(&mut self, r: &RobotSpec) -> Result<()> {
        let m = r.model;
        m.check_q("q0", &r.q0)?;
        if r.q0.len() != m.dof() {
            return Err(invalid(
                "q0",
                format!("expected {} joint values, got {}", m.dof(), r.q0.len()),
            ));
        }
        for &s in r.sites.iter().chain(&r.contact_sites) {
            if s >= m.sites.len() {
                return Err(invalid("sites", format!("site index {s} out of range")));
            }
        }
        let frames = m.frames(&r.q0);
        let world = &mut self.world;
        // Which link carries each MJCF body, and where the body sits on it.
        let mut attach: Vec<Attach> = Vec::with_capacity(m.bodies.len());
        // Per link: the MJCF body it starts at, the bodies welded to it.
        let mut link_bodies: Vec<Vec<usize>> = Vec::new();
        for (b, body) in m.bodies.iter().enumerate() {
            if body.joints.len() > 1 {
                return Err(model_error(format!(
                    "body {} has {} joints; the simulator needs one joint per body (nest a body per joint)",
                    body.name,
                    body.joints.len()
                )));
            }
            match (body.parent, body.joints.is_empty()) {
                (Some(p), true) => {
                    let a = attach[p];
                    let offset = a.offset.compose(&rigid(&body.pos, &body.rot));
                    link_bodies[a.link].push(b);
                    attach.push(Attach {
                        link: a.link,
                        offset,
                    });
                }
                _ => {
                    attach.push(Attach {
                        link: link_bodies.len(),
                        offset: Rigid::identity(),
                    });
                    link_bodies.push(vec![b]);
                }
            }
        }
        // Rapier bodies: the root links fixed, the others dynamic, with the MJCF inertials
        // (or, for a body without one, its geoms at their density).
        let mut links = Vec::with_capacity(link_bodies.len());
        for (l, bodies) in link_bodies.iter().enumerate() {
            let first = &m.bodies[bodies[0]];
            let pose = r.base.compose(&frames.bodies[bodies[0]]);
            let mut mass = MassProperties::default();
            for &b in bodies {
                if let Some(i) = &m.bodies[b].inertial {
                    let q = i.rot;
                    let local = MassProperties::with_principal_inertia_frame(
                        vector(&i.pos),
                        i.mass,
                        vector(&i.diag),
                        Rotation::from_xyzw(q.i, q.j, q.k, q.w).normalize(),
                    );
                    mass += local.transform_by(&to_pose(&attach[b].offset));
                }
            }
            let builder = if first.joints.is_empty() {
                RigidBodyBuilder::fixed()
            } else {
                RigidBodyBuilder::dynamic()
                    .can_sleep(false)
                    .gravity_scale(if r.gravity_compensation { 0.0 } else { 1.0 })
                    .additional_mass_properties(mass)
            };
            let h = world.insert_body(builder.pose(to_pose(&pose)));
            for &b in bodies {
                let body = &m.bodies[b];
                for (gi, g) in body.geoms.iter().enumerate() {
                    let collides = g.contype != 0 || g.conaffinity != 0;
                    let builder = match &g.shape {
                        GeomShape::Sphere { radius } => ColliderBuilder::ball(*radius),
                        GeomShape::Capsule {
                            radius,
                            half_length,
                        } => ColliderBuilder::capsule_z(*half_length, *radius),
                        GeomShape::Cylinder {
                            radius,
                            half_length,
                        } => ColliderBuilder::cylinder(*half_length, *radius),
                        GeomShape::Box { half } => ColliderBuilder::cuboid(half[0], half[1], half[2]),
                        GeomShape::Unsupported(_) if !collides && body.inertial.is_some() => continue,
                        GeomShape::Unsupported(kind) => {
                            return Err(model_error(format!(
                                "body {} geom {gi}: type \"{kind}\" is not simulated; describe collision geometry with spheres, capsules, cylinders and boxes",
                                body.name
                            )))
                        }
                    };
                    let mut local = attach[b].offset.compose(&rigid(&g.pos, &g.rot));
                    if matches!(g.shape, GeomShape::Cylinder { .. }) {
                        // Rapier's cylinders lie along y, MJCF's along z.
                        local = local.compose(&rigid(
                            &Vector3::zeros(),
                            &UnitQuaternion::from_axis_angle(
                                &Vector3::x_axis(),
                                std::f64::consts::FRAC_PI_2,
                            ),
                        ));
                    }
                    let density = if body.inertial.is_some() {
                        0.0
                    } else {
                        g.density
                    };
                    let groups = if collides {
                        groups(ROBOT, OBJECT | TABLE)
                    } else {
                        InteractionGroups::none()
                    };
                    world.insert_collider(
                        builder
                            .position(to_pose(&local))
                            .density(density)
                            .friction(g.friction)
                            // MuJoCo's rule: a contact takes the larger friction of its pair,
                            // so the hand's 4.0 applies against any object.
                            .friction_combine_rule(CoefficientCombineRule::Max)
                            .collision_groups(groups)
                            .user_data(TAG_ROBOT | l as u128),
                        Some(h),
                    );
                }
            }
            let from_geoms = bodies
                .iter()
                .any(|&b| m.bodies[b].inertial.is_none() && !m.bodies[b].geoms.is_empty());
            if !first.joints.is_empty() && !(mass.mass() > 0.0) && !from_geoms {
                return Err(model_error(format!(
                    "body {} has no mass (no inertial and no geoms)",
                    first.name
                )));
            }
            links.push(h);
        }
        // Joints: each tree leaving a fixed link (an arm and its hand) is one multibody with a
        // fixed anchor of its own.
        let is_fixed = |l: usize| m.bodies[link_bodies[l][0]].joints.is_empty();
        let mut slots: Vec<Option<(usize, JointSlot)>> = vec![None; m.dof()];
        for (l, bodies) in link_bodies.iter().enumerate() {
            let b = bodies[0];
            let body = &m.bodies[b];
            let Some(&ji) = body.joints.first() else {
                continue;
            };
            let j = &m.joints[ji];
            let p = body.parent.expect("a jointed body has a parent link");
            let pa = attach[p];
            // The joint frame: x along the joint axis, at its anchor.
            let along =
                UnitQuaternion::rotation_between(&Vector3::x(), &j.axis).unwrap_or_else(|| {
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
                });
            let in_child = rigid(&j.anchor, &along);
            let in_parent = pa
                .offset
                .compose(&rigid(&body.pos, &body.rot))
                .compose(&in_child);
            let (mask, axis, coord) = match j.kind {
                JointKind::Hinge => (JointAxesMask::LOCKED_REVOLUTE_AXES, JointAxis::AngX, 3),
                JointKind::Slide => (JointAxesMask::LOCKED_PRISMATIC_AXES, JointAxis::LinX, 0),
            };
            let mut jb = GenericJointBuilder::new(mask)
                .local_frame1(to_pose(&in_parent))
                .local_frame2(to_pose(&in_child))
                .contacts_enabled(false);
            let range = j.range.unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
            if let Some((lo, hi)) = j.range {
                jb = jb.limits(axis, [lo, hi]);
            }
            let mut parent = links[pa.link];
            if is_fixed(pa.link) {
                let pose = *world.bodies[parent].position();
                parent = world.insert_body(RigidBodyBuilder::fixed().pose(pose));
            }
            world
                .multibody_joints
                .insert(parent, links[l], jb.build(), true)
                .ok_or_else(|| model_error(format!("joint {}: rapier refused it", j.name)))?;
            slots[ji] = Some((
                l,
                JointSlot {
                    mb: 0,
                    link: 0,
                    axis,
                    coord,
                    gains: None,
                    max_force: None,
                    range,
                },
            ));
        }
        // Multibody indices are final once every joint is in: resolve each joint's link.
        let mut multibodies: Vec<MultibodyIndex> = Vec::new();
        let mut joints = Vec::with_capacity(m.dof());
        for slot in slots {
            let (l, mut s) = slot.expect("every joint sits on its own link");
            let id = world
                .multibody_joints
                .rigid_body_link(links[l])
                .expect("a multibody link");
            s.mb = multibodies
                .iter()
                .position(|&x| x == id.multibody)
                .unwrap_or_else(|| {
                    multibodies.push(id.multibody);
                    multibodies.len() - 1
                });
            s.link = id.id;
            joints.push(s);
        }
        // The per-DoF dynamics of the description, and each joint's apparent inertia.
        let mut invweight = vec![0.0; m.dof()];
        for (i, &id) in multibodies.iter().enumerate() {
            let mb = world
                .multibody_joints
                .get_multibody_mut(id)
                .expect("exists");
            // Tree-sparse dynamics: gyroscopic and Coriolis forces explicit, as MuJoCo's
            // `implicitfast` integrator (the description's) treats them.
            mb.set_tree_sparse(true);
            for (ji, s) in joints.iter().enumerate().filter(|(_, s)| s.mb == i) {
                let aid = mb.link(s.link).expect("link").assembly_id();
                let jd = &m.joints[ji];
                mb.damping_mut()[aid] = jd.damping;
                mb.armature_mut()[aid] = jd.armature;
                mb.frictions_mut()[aid] = jd.frictionloss;
            }
            let w = mb.dof_inverse_inertia(&world.bodies);
            for (ji, s) in joints.iter().enumerate().filter(|(_, s)| s.mb == i) {
                invweight[ji] = w[mb.link(s.link).expect("link").assembly_id()];
            }
        }
        for a in &m.actuators {
            let sum: f64 = a.transmission.iter().map(|t| t.1).sum();
            for &(ji, c) in &a.transmission {
                let scale = (c * sum).abs();
                let kp = a.kp * scale;
                let kv = match a.dampratio {
                    Some(d) if invweight[ji] > 0.0 => 2.0 * d * (kp / invweight[ji]).sqrt(),
                    Some(_) => 0.0,
                    None => a.kv * scale,
                };
                joints[ji].gains = Some((kp, kv));
                if let Some((lo, hi)) = a.forcerange {
                    joints[ji].max_force = Some(lo.abs().max(hi.abs()) * c.abs());
                }
            }
        }
        // A servo without a force limit is a joint spring and an implicit damper (its `kv` joins
        // the joint's damping), the spring explicit when undamped (see the module doc). One
        // with a limit is a force-based motor row that clamps its force.
        for s in &joints {
            let mb = world
                .multibody_joints
                .get_multibody_mut(multibodies[s.mb])
                .expect("exists");
            let aid = mb.link(s.link).expect("link").assembly_id();
            match (s.gains, s.max_force) {
                (Some((_, kv)), None) => {
                    mb.damping_mut()[aid] += kv;
                    mb.set_joint_spring_explicit(s.link, s.coord, kv == 0.0);
                }
                (Some(_), Some(_)) => {
                    mb.link_mut(s.link)
                        .expect("link")
                        .joint
                        .data
                        .set_motor_model(s.axis, MotorModel::ForceBased);
                }
                (None, _) => {}
            }
        }
        self.links = links;
        self.joints = joints;
        self.multibodies = multibodies;
        let site = |s: usize| {
            let site = &m.sites[s];
            let a = attach[site.body];
            Attach {
                link: a.link,
                offset: a.offset.compose(&rigid(&site.pos, &site.rot)),
            }
        };
        self.sites = r.sites.iter().map(|&s| site(s)).collect();
        self.contact_sites = r.contact_sites.iter().map(|&s| site(s)).collect();
        self.set_robot_state(&r.q0)?;
        self.set_targets(&r.q0)?;
        Ok(())
    }
}
