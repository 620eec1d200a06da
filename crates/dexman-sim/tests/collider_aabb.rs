//! The vendored rapier computes a cylinder's collision AABB in closed form; it must be the box
//! parry's support-map AABB gives, at any pose.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rapier3d_f64::math::{Pose, Rotation, Vector};
use rapier3d_f64::prelude::ColliderBuilder;

#[test]
fn a_cylinders_collision_aabb_is_its_support_map_aabb() {
    let mut rng = Pcg64Mcg::seed_from_u64(11);
    let mut axis_aligned = 0;
    for k in 0..2000 {
        let (h, r) = (rng.random_range(0.001..0.3), rng.random_range(0.001..0.1));
        let rotation = if k % 10 == 0 {
            // Axis-aligned poses, where √(1 − a²) meets 0.
            axis_aligned += 1;
            Rotation::from_scaled_axis(Vector::X * std::f64::consts::FRAC_PI_2 * (k % 4) as f64)
        } else {
            let v = Vector::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            );
            Rotation::from_scaled_axis(v)
        };
        let pos = Pose::from_parts(
            Vector::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
            ),
            rotation,
        );
        let mut c = ColliderBuilder::cylinder(h, r).build();
        c.set_position(pos);
        let ours = c.compute_collision_aabb(0.0);
        let parry = c.shape().compute_aabb(&pos);
        let err = (ours.mins - parry.mins)
            .abs()
            .max((ours.maxs - parry.maxs).abs())
            .max_element();
        assert!(err < 1e-12, "h {h} r {r} at {pos:?}: {ours:?} vs {parry:?}");
    }
    assert!(axis_aligned > 100);
}
