//! The tree-sparse multibody dynamics of the vendored rapier (`Multibody::set_tree_sparse`)
//! against its dense path with the same explicit gyroscopic forces, on random trees: the
//! same `M⁻¹` and the same trajectories (joint limits, velocity motors, implicit or explicit
//! springs, implicit damping, armature, contacts with the ground) to 1e-9.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rapier3d_f64::math::{Pose, Rotation, Vector};
use rapier3d_f64::na::DVector;
use rapier3d_f64::prelude::{
    ColliderBuilder, GenericJoint, MassProperties, MultibodyIndex, PhysicsWorld,
    PrismaticJointBuilder, RevoluteJointBuilder, RigidBodyBuilder, SphericalJointBuilder,
};

fn unit(rng: &mut Pcg64Mcg) -> Vector {
    loop {
        let v = Vector::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if v.length() > 0.1 {
            return v.normalize();
        }
    }
}

fn offset(rng: &mut Pcg64Mcg) -> Vector {
    unit(rng) * rng.random_range(0.02..0.2)
}

/// A random tree of `2..=16` links hanging from a fixed or free root; each call with the same
/// seed builds the same world, `sparse` picks the multibody's mass-matrix path.
fn random_world(seed: u64, sparse: bool) -> (PhysicsWorld, MultibodyIndex) {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut w = PhysicsWorld {
        gravity: Vector::new(0.0, 0.0, -9.81),
        ..PhysicsWorld::default()
    };
    w.integration_parameters.dt = 1.0 / 120.0;
    w.insert(
        RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, 0.05)),
        ColliderBuilder::cuboid(5.0, 5.0, 0.1),
    );
    let n = rng.random_range(2..=16);
    let free_root = rng.random_bool(0.3);
    let mut links = Vec::new();
    for i in 0..n {
        let builder = if i == 0 && !free_root {
            RigidBodyBuilder::fixed()
        } else {
            let mass = rng.random_range(0.05..2.0);
            let inertia = Vector::new(
                rng.random_range(1e-4..0.05),
                rng.random_range(1e-4..0.05),
                rng.random_range(1e-4..0.05),
            );
            let frame = Rotation::from_scaled_axis(unit(&mut rng) * rng.random_range(0.0..3.0));
            RigidBodyBuilder::dynamic()
                .can_sleep(false)
                .additional_mass_properties(MassProperties::with_principal_inertia_frame(
                    offset(&mut rng),
                    mass,
                    inertia,
                    frame,
                ))
        };
        let h = w.insert_body(builder.translation(Vector::new(0.0, 0.0, 0.3)));
        if i > 0 {
            w.insert_collider(
                ColliderBuilder::ball(rng.random_range(0.02..0.06)).density(0.0),
                Some(h),
            );
        }
        links.push(h);
    }
    for i in 1..n {
        let parent = links[rng.random_range(0..i)];
        let (a1, a2) = (offset(&mut rng), offset(&mut rng));
        let joint: GenericJoint = match rng.random_range(0..3) {
            0 => {
                let mut j = RevoluteJointBuilder::new(unit(&mut rng))
                    .local_anchor1(a1)
                    .local_anchor2(a2)
                    .contacts_enabled(false);
                if rng.random_bool(0.5) {
                    j = j.limits([-0.3, 0.4]);
                }
                if rng.random_bool(0.3) {
                    j = j.motor_velocity(rng.random_range(-1.0..1.0), 0.5);
                }
                j.build().into()
            }
            1 => {
                let mut j = PrismaticJointBuilder::new(unit(&mut rng))
                    .local_anchor1(a1)
                    .local_anchor2(a2)
                    .contacts_enabled(false);
                if rng.random_bool(0.5) {
                    j = j.limits([-0.05, 0.05]);
                }
                j.build().into()
            }
            _ => SphericalJointBuilder::new()
                .local_anchor1(a1)
                .local_anchor2(a2)
                .contacts_enabled(false)
                .build()
                .into(),
        };
        w.multibody_joints
            .insert(parent, links[i], joint, true)
            .expect("a tree");
    }
    let id = w
        .multibody_joints
        .rigid_body_link(links[1])
        .expect("a multibody link")
        .multibody;
    let mb = w.multibody_joints.get_multibody_mut(id).expect("exists");
    mb.set_self_contacts_enabled(false);
    mb.set_implicit_gyroscopic(false);
    mb.set_tree_sparse(sparse);
    let nd = mb.ndofs();
    for k in 0..nd {
        mb.damping_mut()[k] = rng.random_range(0.0..0.5);
        mb.armature_mut()[k] = rng.random_range(0.0..0.01);
        mb.generalized_velocity_mut()[k] = rng.random_range(-2.0..2.0);
    }
    for l in 1..mb.num_links() {
        if rng.random_bool(0.5) {
            let joint = &mut mb.link_mut(l).expect("link").joint;
            for axis in 0..6 {
                if (joint.data.locked_axes.bits() >> axis) & 1 == 0 {
                    joint.set_spring(
                        axis,
                        rng.random_range(0.0..20.0),
                        rng.random_range(-0.2..0.2),
                    );
                    joint.set_spring_explicit(axis, rng.random_bool(0.5));
                }
            }
        }
    }
    (w, id)
}

fn state(w: &PhysicsWorld, id: MultibodyIndex) -> (Vec<f64>, Vec<f64>) {
    let mb = w.multibody_joints.get_multibody(id).expect("exists");
    let mut q = Vec::new();
    for l in mb.links() {
        q.extend(l.joint().coords().iter());
        let p: Pose = *l.local_to_world();
        q.extend([p.translation.x, p.translation.y, p.translation.z]);
        q.extend([p.rotation.x, p.rotation.y, p.rotation.z, p.rotation.w]);
    }
    (q, mb.generalized_velocity().iter().copied().collect())
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn inverse_mass(w: &PhysicsWorld, id: MultibodyIndex) -> Vec<DVector<f64>> {
    let mb = w.multibody_joints.get_multibody(id).expect("exists");
    (0..mb.ndofs())
        .map(|i| {
            let mut e = DVector::zeros(mb.ndofs());
            e[i] = 1.0;
            mb.solve_augmented_mass(&mut e);
            e
        })
        .collect()
}

#[test]
fn skipping_unchanged_kinematics_at_the_start_of_a_step_changes_nothing() {
    for seed in 100..108 {
        let (mut skip, id) = random_world(seed, true);
        let (mut every, _) = random_world(seed, true);
        for _ in 0..10 {
            skip.step();
            // A mutable access marks the kinematics stale: the next step recomputes them.
            let mb = every
                .multibody_joints
                .get_multibody_mut(id)
                .expect("exists");
            let _ = mb.link_mut(0);
            every.step();
            assert_eq!(state(&skip, id), state(&every, id), "seed {seed}");
        }
    }
}

#[test]
fn tree_sparse_dynamics_equal_the_dense_ones_on_random_trees() {
    let mut contacts = 0;
    for seed in 0..16 {
        let (mut dense, id) = random_world(seed, false);
        let (mut sparse, id2) = random_world(seed, true);
        assert_eq!(id, id2);
        for step in 0..12 {
            dense.step();
            sparse.step();
            let (qd, vd) = state(&dense, id);
            let (qs, vs) = state(&sparse, id);
            let scale = 1.0 + vd.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            assert!(
                max_diff(&qd, &qs) < 1e-9,
                "seed {seed} step {step}: positions"
            );
            assert!(
                max_diff(&vd, &vs) < 1e-9 * scale,
                "seed {seed} step {step}: velocities differ by {}",
                max_diff(&vd, &vs)
            );
            if step == 0 || step == 11 {
                // The augmented mass matrix of the last substep, column by column.
                let (a, b) = (inverse_mass(&dense, id), inverse_mass(&sparse, id));
                let big = a.iter().map(|c| c.amax()).fold(0.0, f64::max);
                for (i, (ca, cb)) in a.iter().zip(&b).enumerate() {
                    let d = (ca - cb).amax();
                    assert!(
                        d <= 1e-9 * big,
                        "seed {seed} step {step}: M⁻¹ column {i} off by {d}"
                    );
                }
            }
        }
        contacts += sparse
            .narrow_phase
            .contact_pairs()
            .filter(|p| p.has_any_active_contact())
            .count();
    }
    // Some of the trees reach the ground, so the contact rows are exercised too.
    assert!(contacts > 0);
}
