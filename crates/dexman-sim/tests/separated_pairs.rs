//! The vendored rapier's narrow phase skips the contact determination of a convex pair that
//! had no contact point and is still farther apart than the prediction along its cached
//! separating axis. Whatever it skips, a pair must still have a contact point within the
//! prediction exactly when its shapes are that close: shapes of every convex kind (ball,
//! capsule, cuboid, cylinder, convex hull) swept in and out of contact with fixed convex
//! shapes, each pair's manifold checked against parry's distance at every step.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rapier3d_f64::math::{Pose, Rotation, Vector};
use rapier3d_f64::parry::query;
use rapier3d_f64::prelude::{
    ActiveCollisionTypes, ColliderBuilder, ColliderHandle, PhysicsWorld, RigidBodyBuilder,
    RigidBodyHandle,
};

const PREDICTION: f64 = 0.005;

fn hull(rng: &mut Pcg64Mcg, size: f64) -> ColliderBuilder {
    let points: Vec<Vector> = (0..24)
        .map(|_| {
            Vector::new(
                rng.random_range(-size..size),
                rng.random_range(-size..size),
                rng.random_range(-size..size),
            )
        })
        .collect();
    ColliderBuilder::convex_hull(&points).expect("a hull of random points")
}

fn shapes(rng: &mut Pcg64Mcg) -> Vec<ColliderBuilder> {
    vec![
        ColliderBuilder::ball(rng.random_range(0.01..0.03)),
        ColliderBuilder::capsule_z(rng.random_range(0.01..0.03), rng.random_range(0.005..0.02)),
        ColliderBuilder::cuboid(
            rng.random_range(0.005..0.03),
            rng.random_range(0.005..0.03),
            rng.random_range(0.005..0.03),
        ),
        ColliderBuilder::cylinder(rng.random_range(0.01..0.03), rng.random_range(0.005..0.02)),
        hull(rng, 0.03),
    ]
}

/// The smallest distance among the contact points of `a` and `b`'s manifolds (infinite
/// without points).
fn closest_point(w: &PhysicsWorld, a: ColliderHandle, b: ColliderHandle) -> f64 {
    w.narrow_phase
        .contact_pair(a, b)
        .map_or(f64::INFINITY, |p| {
            p.manifolds()
                .iter()
                .flat_map(|m| m.points.iter().map(|c| c.dist))
                .fold(f64::INFINITY, f64::min)
        })
}

#[test]
fn pairs_have_contact_points_exactly_when_within_the_prediction() {
    let (mut touching, mut apart) = (0usize, 0usize);
    for seed in 0..6u64 {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut w = PhysicsWorld {
            gravity: Vector::ZERO,
            ..PhysicsWorld::default()
        };
        w.integration_parameters.dt = 1.0 / 120.0;
        w.integration_parameters.length_unit = 1.0;
        w.integration_parameters.normalized_prediction_distance = PREDICTION;
        // As dexman's worlds: recycled manifolds would keep their points' distances of an
        // earlier step.
        w.integration_parameters.contact_recycling = false;
        let all = ActiveCollisionTypes::all();
        let mut fixed = Vec::new();
        for (k, c) in [
            hull(&mut rng, 0.06),
            ColliderBuilder::cuboid(0.05, 0.04, 0.03),
        ]
        .into_iter()
        .enumerate()
        {
            let at = Vector::new(0.2 * k as f64, 0.0, 0.0);
            let (_, h) = w.insert(
                RigidBodyBuilder::fixed().translation(at),
                c.active_collision_types(all),
            );
            fixed.push(h);
        }
        // Each moving shape sways through the fixed ones on its own path.
        let mut moving: Vec<(RigidBodyHandle, ColliderHandle, [f64; 6])> = Vec::new();
        for c in shapes(&mut rng) {
            let path = [
                rng.random_range(0.05..0.15),
                rng.random_range(0.02..0.07),
                rng.random_range(0.5..2.0),
                rng.random_range(0.0..6.3),
                rng.random_range(0.5..3.0),
                rng.random_range(-0.03..0.03),
            ];
            let (b, h) = w.insert(
                RigidBodyBuilder::kinematic_position_based(),
                c.active_collision_types(all),
            );
            moving.push((b, h, path));
        }
        let pose = |p: &[f64; 6], t: f64| {
            let s = (p[2] * t + p[3]).sin();
            Pose::from_parts(
                Vector::new(0.1 + p[0] * s, p[1] * (1.3 * p[2] * t).cos(), p[5]),
                Rotation::from_scaled_axis(Vector::new(0.3, 1.0, 0.5).normalize() * p[4] * t),
            )
        };
        for (b, _, p) in &moving {
            w.bodies[*b].set_position(pose(p, 0.0), true);
        }
        for step in 1..=480 {
            let t = step as f64 / 120.0;
            for (b, _, p) in &moving {
                w.bodies[*b].set_next_kinematic_position(pose(p, t));
            }
            // Contacts are found from the poses at the start of the step.
            let before: Vec<Pose> = moving.iter().map(|m| pose(&m.2, t - 1.0 / 120.0)).collect();
            w.step();
            for (m, pm) in moving.iter().zip(&before) {
                for &f in &fixed {
                    let (cm, cf) = (&w.colliders[m.1], &w.colliders[f]);
                    let d = query::distance(pm, cm.shape(), cf.position(), cf.shape())
                        .expect("convex shapes")
                        .distance;
                    // Contact points carry their own distance; the solver takes those
                    // within the prediction.
                    let c = closest_point(&w, m.1, f);
                    if d < 0.9 * PREDICTION {
                        assert!(c < PREDICTION, "seed {seed} step {step}: {d} m apart, {c}");
                        touching += 1;
                    } else if d > 1.1 * PREDICTION {
                        assert!(c > PREDICTION, "seed {seed} step {step}: {d} m apart, {c}");
                        apart += 1;
                    }
                }
            }
        }
    }
    // Both sides of the prediction were visited often.
    assert!(
        touching > 5000 && apart > 10_000,
        "{touching} touching, {apart} apart"
    );
}
