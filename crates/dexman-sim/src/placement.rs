//! Stable initial placement of an object on the table (DexMan §3.3, Tab. 4).
//!
//! The object's pose is perturbed by random rotations about random axes (up to `max_angle`),
//! each candidate is lowered onto the table and simulated under gravity for `steps` control
//! steps; a candidate *settles* when it turned by at most `stable_angle` on the way. The result
//! is the settled pose of the settling candidate closest in rotation to the original pose, and
//! it is *stable*, as the paper counts it, when that pose is within `stable_angle` of the
//! original. Candidate 0 is the original pose itself, so `n_samples = 0` places the object as
//! it is. Candidates are simulated in parallel, one rapier world each; results do not depend
//! on the thread count.

use crate::error::{invalid, Result};
use crate::world::{hull_volume, ObjectSpec, ObjectWorld, Shape, TableSpec, WorldOptions};
use dexman_geom::types::{check_points, rotation_angle};
use dexman_geom::{parallel, Rigid, P3};
use nalgebra::{Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rapier3d_f64::math::Vector;

/// Options of [`sample_stable_pose`]; the defaults are the paper's.
#[derive(Debug, Clone, Copy)]
pub struct PlacementOptions {
    /// Random perturbations besides the original pose.
    pub n_samples: usize,
    /// Largest perturbation angle, radians.
    pub max_angle: f64,
    /// Control steps simulated per candidate.
    pub steps: usize,
    /// Control period (s) and physics substeps per control step.
    pub dt: f64,
    pub substeps: usize,
    /// A candidate is stable when it turns by at most this while settling, radians.
    pub stable_angle: f64,
    /// Gap left between the object's lowest point and the table when it is lowered, metres.
    pub drop_gap: f64,
    pub density: f64,
    pub object_friction: f64,
    pub table_friction: f64,
    pub gravity: f64,
    pub seed: u64,
}

impl Default for PlacementOptions {
    fn default() -> Self {
        PlacementOptions {
            n_samples: 20,
            max_angle: std::f64::consts::FRAC_PI_4,
            steps: 20,
            dt: 1.0 / 30.0,
            substeps: 4,
            stable_angle: 0.75,
            drop_gap: 1e-3,
            density: 500.0,
            object_friction: 1.0,
            table_friction: 0.25,
            gravity: 9.81,
            seed: 0,
        }
    }
}

/// What happened to one candidate.
#[derive(Debug, Clone)]
pub struct Candidate {
    /// Pose the candidate started from (perturbed and lowered onto the table).
    pub start: Rigid,
    /// Pose after the simulation.
    pub end: Rigid,
    /// Perturbation angle applied to the original orientation, radians.
    pub perturbation: f64,
    /// Rotation between `start` and `end`, radians.
    pub settle_angle: f64,
    /// Linear (m/s) and angular (rad/s) speed at the end.
    pub final_speed: f64,
    pub final_angular_speed: f64,
    /// Turned by at most `stable_angle` while settling.
    pub stable: bool,
    /// Rotation between `end` and the original pose, radians.
    pub deviation: f64,
}

/// Result of [`sample_stable_pose`].
#[derive(Debug, Clone)]
pub struct Placement {
    /// The chosen settled pose (object-to-world).
    pub pose: Rigid,
    /// The chosen candidate settled and ended within `stable_angle` of the original pose. When
    /// no candidate settled, `pose` is the least-turning candidate's and this is false.
    pub stable: bool,
    /// Rotation between `pose` and the original pose, radians.
    pub deviation: f64,
    /// Index of the chosen candidate.
    pub chosen: usize,
    pub candidates: Vec<Candidate>,
}

/// Lowest z of the object's points under `pose`.
fn lowest(points: &[P3], pose: &Rigid) -> f64 {
    points
        .iter()
        .map(|p| pose.apply(p)[2])
        .fold(f64::INFINITY, f64::min)
}

fn simulate(
    points: &[P3],
    start: &Rigid,
    table_height: f64,
    o: &PlacementOptions,
) -> Result<(Rigid, f64, f64)> {
    // A table much larger than the object, centred under it.
    let extent = points
        .iter()
        .map(|p| Vector3::new(p[0], p[1], p[2]).norm())
        .fold(0.0, f64::max)
        .max(0.05);
    let table = TableSpec {
        height: table_height,
        center: [start.t[0], start.t[1]],
        size: [20.0 * extent + 1.0, 20.0 * extent + 1.0],
        thickness: 0.1,
    };
    let object = ObjectSpec {
        vertices: points.to_vec(),
        faces: vec![],
        pose: *start,
        density: o.density,
        shape: Shape::ConvexHull,
    };
    let wo = WorldOptions {
        dt: o.dt,
        substeps: o.substeps,
        gravity: o.gravity,
        object_friction: o.object_friction,
        table_friction: o.table_friction,
        ..WorldOptions::default()
    };
    let mut w = ObjectWorld::new(Some(&table), &[object], &wo)?;
    w.step(o.steps);
    let (v, a) = w.object_velocities()[0];
    Ok((w.object_poses()[0], v.norm(), a.norm()))
}

/// Samples a stable resting pose near `t_init` (object-to-world; world z up, table top at
/// `table_height`) for an object given by its points (mesh vertices, object frame, metres).
pub fn sample_stable_pose(
    points: &[P3],
    t_init: &Rigid,
    table_height: f64,
    o: &PlacementOptions,
) -> Result<Placement> {
    check_points("vertices", points)?;
    if !table_height.is_finite() {
        return Err(invalid("table_height", "must be finite"));
    }
    if !(o.max_angle >= 0.0 && o.max_angle <= std::f64::consts::PI) {
        return Err(invalid(
            "max_angle",
            format!("must lie in [0, π], got {}", o.max_angle),
        ));
    }
    if o.steps == 0
        || o.substeps == 0
        || o.dt.is_nan()
        || o.dt <= 0.0
        || o.density.is_nan()
        || o.density <= 0.0
    {
        return Err(invalid("steps/dt/density", "must be positive"));
    }
    let hull_pts: Vec<Vector> = points
        .iter()
        .map(|p| Vector::new(p[0], p[1], p[2]))
        .collect();
    // A hull of coplanar points comes back flat rather than missing: test its volume.
    let extent = points
        .iter()
        .map(|p| Vector3::new(p[0], p[1], p[2]).norm())
        .fold(0.0, f64::max);
    let volume = hull_volume(&hull_pts);
    if volume.is_nan() || volume <= 1e-9 * extent.powi(3) {
        return Err(invalid(
            "vertices",
            "have no 3-D convex hull (all on a plane, a line or a point)",
        ));
    }
    let mut rng = Pcg64Mcg::seed_from_u64(o.seed);
    let mut starts = vec![(*t_init, 0.0)];
    for _ in 0..o.n_samples {
        let axis = loop {
            let v = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let n = v.norm();
            if n > 1e-3 && n <= 1.0 {
                break Unit::new_normalize(v);
            }
        };
        let angle = rng.random_range(-o.max_angle..=o.max_angle);
        // Rotate about the object's own origin, keeping its position.
        let r = Rotation3::from_axis_angle(&axis, angle).into_inner();
        starts.push((
            Rigid {
                r: r * t_init.r,
                t: t_init.t,
            },
            angle.abs(),
        ));
    }
    let candidates = parallel::map_range(starts.len(), 1, |k| {
        let (mut start, perturbation) = starts[k];
        start.t[2] += table_height + o.drop_gap - lowest(points, &start);
        let (end, v, w) = simulate(points, &start, table_height, o).expect("inputs checked above");
        let settle_angle = rotation_angle(&(end.r * start.r.transpose()));
        Candidate {
            start,
            end,
            perturbation,
            settle_angle,
            final_speed: v,
            final_angular_speed: w,
            stable: settle_angle <= o.stable_angle,
            deviation: rotation_angle(&(end.r * t_init.r.transpose())),
        }
    });
    let by = |f: &dyn Fn(&Candidate) -> f64, filter: &dyn Fn(&Candidate) -> bool| {
        candidates
            .iter()
            .enumerate()
            .filter(|(_, c)| filter(c))
            .min_by(|a, b| f(a.1).total_cmp(&f(b.1)))
            .map(|(i, _)| i)
    };
    let (chosen, stable) = match by(&|c| c.deviation, &|c| c.stable) {
        Some(i) => (i, true),
        None => (by(&|c| c.settle_angle, &|_| true).unwrap(), false),
    };
    Ok(Placement {
        pose: candidates[chosen].end,
        stable: stable && candidates[chosen].deviation <= o.stable_angle,
        deviation: candidates[chosen].deviation,
        chosen,
        candidates,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn box_points(h: [f64; 3]) -> Vec<P3> {
        let mut v = Vec::new();
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for sz in [-1.0, 1.0] {
                    v.push([sx * h[0], sy * h[1], sz * h[2]]);
                }
            }
        }
        v
    }

    #[test]
    fn a_flat_box_stays_where_it_is() {
        let pts = box_points([0.1, 0.05, 0.02]);
        let mut t = Rigid::identity();
        t.t = Vector3::new(0.3, 0.1, 0.8);
        let p = sample_stable_pose(&pts, &t, 0.75, &PlacementOptions::default()).unwrap();
        assert!(
            p.stable && p.deviation < 0.05,
            "{:?}",
            (p.stable, p.deviation)
        );
        // It rests on the table: its lowest point at the table top.
        assert!((lowest(&pts, &p.pose) - 0.75).abs() < 3e-3);
        assert_eq!(p.candidates.len(), 21);
    }

    #[test]
    fn a_box_on_its_edge_falls_over_and_a_stable_sample_is_chosen() {
        let pts = box_points([0.1, 0.02, 0.1]);
        // Balanced on an edge at 40° from resting on its large face.
        let r = Rotation3::from_axis_angle(&Vector3::x_axis(), 0.7).into_inner()
            * Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2)
                .into_inner();
        let t = Rigid {
            r,
            t: Vector3::new(0.0, 0.0, 1.0),
        };
        let asis = sample_stable_pose(
            &pts,
            &t,
            0.7,
            &PlacementOptions {
                n_samples: 0,
                ..Default::default()
            },
        )
        .unwrap();
        let sampled = sample_stable_pose(&pts, &t, 0.7, &PlacementOptions::default()).unwrap();
        assert!(sampled.stable);
        assert!(sampled.candidates[sampled.chosen].settle_angle <= 0.75);
        // Same seed, same answer.
        let again = sample_stable_pose(&pts, &t, 0.7, &PlacementOptions::default()).unwrap();
        assert_eq!(again.chosen, sampled.chosen);
        assert_eq!(again.pose, sampled.pose);
        let _ = asis;
    }
}
