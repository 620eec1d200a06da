//! Rapier worlds of a table and rigid objects: building them from meshes, stepping them at the
//! control period with substeps, and reading object poses and velocities.
//!
//! Frames: world z up (gravity −z), metres, seconds. Object shapes are the convex hull of the
//! mesh, a convex decomposition of it (parry's VHACD), or convex parts made beforehand (a
//! simplified hull, or a decomposition by another tool) for concave objects.

use crate::error::{invalid, Result};
use dexman_geom::types::check_points;
use dexman_geom::{Rigid, P3};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rapier3d_f64::math::{Pose, Rotation, Vector};
use rapier3d_f64::prelude::{
    ColliderBuilder, ColliderHandle, FrictionModel, InteractionGroups, PhysicsWorld,
    RigidBodyBuilder, RigidBodyHandle, SharedShape,
};

/// Physics settings; the defaults are the paper's (30 Hz control, 4 substeps).
#[derive(Debug, Clone, Copy)]
pub struct WorldOptions {
    pub dt: f64,
    pub substeps: usize,
    pub gravity: f64,
    pub object_friction: f64,
    pub table_friction: f64,
    /// Rapier's solver substeps within each physics step (`num_solver_iterations`).
    pub solver_iterations: usize,
    /// Constraint-solver sweeps within each of those (`num_internal_pgs_iterations`); grasps
    /// need several for friction to hold.
    pub pgs_iterations: usize,
    /// Gap (m) under which a pair's contact points go to the solver (rapier's
    /// `normalized_prediction_distance`, the length unit being 1 m). The solver keeps a
    /// point's gap from closing faster than `gap / step`, so only bodies approaching faster
    /// than `contact_prediction` per physics step can overlap, for one step, before the
    /// contact pushes them apart. Every point under it costs three solver rows, touching or
    /// not; rapier's default is 2 cm.
    pub contact_prediction: f64,
}

impl Default for WorldOptions {
    fn default() -> Self {
        WorldOptions {
            dt: 1.0 / 30.0,
            substeps: 4,
            gravity: 9.81,
            object_friction: 1.0,
            table_friction: 0.25,
            solver_iterations: 4,
            pgs_iterations: 1,
            contact_prediction: 0.005,
        }
    }
}

/// A box table with its top at `height`.
#[derive(Debug, Clone, Copy)]
pub struct TableSpec {
    pub height: f64,
    pub center: [f64; 2],
    pub size: [f64; 2],
    pub thickness: f64,
}

/// How an object's mesh becomes a collision shape.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// The convex hull of the mesh's vertices.
    ConvexHull,
    /// parry's VHACD of the mesh (vertices and faces).
    ConvexDecomposition,
    /// The union of convex parts, each the convex hull of its points (object frame, metres);
    /// the mesh's vertices and faces then give no shape. One part is a plain convex collider,
    /// several a compound.
    Convexes(Vec<Vec<P3>>),
}

/// A rigid object: mesh (object frame), pose, density (kg/m³).
#[derive(Debug, Clone)]
pub struct ObjectSpec {
    pub vertices: Vec<P3>,
    pub faces: Vec<[u32; 3]>,
    pub pose: Rigid,
    pub density: f64,
    pub shape: Shape,
}

pub(crate) fn to_pose(r: &Rigid) -> Pose {
    let q = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(r.r));
    Pose::from_parts(
        Vector::new(r.t[0], r.t[1], r.t[2]),
        Rotation::from_xyzw(q.i, q.j, q.k, q.w).normalize(),
    )
}

pub(crate) fn from_pose(p: &Pose) -> Rigid {
    let q = p.rotation;
    let uq = UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z));
    Rigid {
        r: uq.to_rotation_matrix().into_inner(),
        t: Vector3::new(p.translation.x, p.translation.y, p.translation.z),
    }
}

/// Volume of the convex hull of `points` (0 when they span no volume).
pub(crate) fn hull_volume(points: &[Vector]) -> f64 {
    ColliderBuilder::convex_hull(points).map_or(0.0, |b| b.density(1.0).build().mass())
}

/// `points` as rapier vectors, refused when their convex hull spans no volume (relative to
/// their extent from the origin) or when there are fewer than four.
fn solid_points(arg: &str, points: &[P3]) -> Result<Vec<Vector>> {
    let pts: Vec<Vector> = points
        .iter()
        .map(|p| Vector::new(p[0], p[1], p[2]))
        .collect();
    let extent = points
        .iter()
        .map(|p| Vector3::new(p[0], p[1], p[2]).norm())
        .fold(0.0, f64::max);
    if pts.len() < 4 || !(hull_volume(&pts) > 1e-9 * extent.powi(3)) {
        return Err(invalid(
            arg,
            "the mesh spans no volume (flat, a line or a point)",
        ));
    }
    Ok(pts)
}

/// An empty world with the options' gravity, substep length and contact settings.
pub(crate) fn new_world(o: &WorldOptions) -> Result<PhysicsWorld> {
    if !(o.dt > 0.0) || o.substeps == 0 || o.solver_iterations == 0 || o.pgs_iterations == 0 {
        return Err(invalid("dt/substeps/solver_iterations", "must be positive"));
    }
    if !(o.contact_prediction.is_finite() && o.contact_prediction > 0.0) {
        return Err(invalid(
            "contact_prediction",
            format!("must be positive and finite, got {}", o.contact_prediction),
        ));
    }
    let mut world = PhysicsWorld {
        gravity: Vector::new(0.0, 0.0, -o.gravity),
        ..PhysicsWorld::default()
    };
    world.integration_parameters.dt = o.dt / o.substeps as f64;
    world.integration_parameters.num_solver_iterations = o.solver_iterations;
    world.integration_parameters.num_internal_pgs_iterations = o.pgs_iterations;
    world.integration_parameters.length_unit = 1.0;
    world.integration_parameters.normalized_prediction_distance = o.contact_prediction;
    // Recycled contact points let a many-sided hull resting on the table creep (8 cm in
    // 10 s for a 16-sided cylinder); Coulomb friction per contact point is the accurate
    // model grasps need.
    world.integration_parameters.contact_recycling = false;
    world.integration_parameters.friction_model = FrictionModel::Coulomb;
    Ok(world)
}

/// Inserts the table as a fixed box; returns its collider.
pub(crate) fn insert_table(
    world: &mut PhysicsWorld,
    t: &TableSpec,
    o: &WorldOptions,
    groups: InteractionGroups,
) -> Result<ColliderHandle> {
    if !(t.size[0] > 0.0 && t.size[1] > 0.0 && t.thickness > 0.0 && t.height.is_finite()) {
        return Err(invalid("table", "needs a finite height and positive sizes"));
    }
    let (_, c) = world.insert(
        RigidBodyBuilder::fixed().translation(Vector::new(
            t.center[0],
            t.center[1],
            t.height - t.thickness / 2.0,
        )),
        ColliderBuilder::cuboid(t.size[0] / 2.0, t.size[1] / 2.0, t.thickness / 2.0)
            .friction(o.table_friction)
            .collision_groups(groups),
    );
    Ok(c)
}

/// Inserts object `k` as a dynamic body; returns its body.
pub(crate) fn insert_object(
    world: &mut PhysicsWorld,
    k: usize,
    obj: &ObjectSpec,
    o: &WorldOptions,
    groups: InteractionGroups,
) -> Result<RigidBodyHandle> {
    let arg = format!("objects[{k}]");
    check_points(&arg, &obj.vertices)?;
    if !(obj.density > 0.0) {
        return Err(invalid(
            &arg,
            format!("density must be positive, got {}", obj.density),
        ));
    }
    let builder = match &obj.shape {
        Shape::ConvexHull => {
            let pts = solid_points(&arg, &obj.vertices)?;
            ColliderBuilder::convex_hull(&pts).expect("volume checked")
        }
        Shape::ConvexDecomposition => {
            let pts = solid_points(&arg, &obj.vertices)?;
            if obj.faces.iter().flatten().any(|&i| i as usize >= pts.len()) || obj.faces.is_empty()
            {
                return Err(invalid(&arg, "faces are empty or out of range"));
            }
            ColliderBuilder::convex_decomposition(&pts, &obj.faces)
        }
        Shape::Convexes(parts) => {
            if parts.is_empty() {
                return Err(invalid(&arg, "no convex parts"));
            }
            let mut shapes = Vec::with_capacity(parts.len());
            for (i, part) in parts.iter().enumerate() {
                let part_arg = format!("{arg}.parts[{i}]");
                check_points(&part_arg, part)?;
                let pts = solid_points(&part_arg, part)?;
                let hull = SharedShape::convex_hull(&pts).expect("volume checked");
                shapes.push((Pose::IDENTITY, hull));
            }
            if shapes.len() == 1 {
                ColliderBuilder::new(shapes.pop().expect("one part").1)
            } else {
                ColliderBuilder::compound(shapes)
            }
        }
    };
    let (h, _) = world.insert(
        RigidBodyBuilder::dynamic().pose(to_pose(&obj.pose)),
        builder
            .density(obj.density)
            .friction(o.object_friction)
            .collision_groups(groups),
    );
    Ok(h)
}

/// A world of a table and objects.
pub struct ObjectWorld {
    world: PhysicsWorld,
    objects: Vec<RigidBodyHandle>,
    substeps: usize,
}

impl ObjectWorld {
    pub fn new(
        table: Option<&TableSpec>,
        objects: &[ObjectSpec],
        o: &WorldOptions,
    ) -> Result<Self> {
        let mut world = new_world(o)?;
        if let Some(t) = table {
            insert_table(&mut world, t, o, InteractionGroups::all())?;
        }
        let handles = objects
            .iter()
            .enumerate()
            .map(|(k, obj)| insert_object(&mut world, k, obj, o, InteractionGroups::all()))
            .collect::<Result<Vec<_>>>()?;
        Ok(ObjectWorld {
            world,
            objects: handles,
            substeps: o.substeps,
        })
    }

    /// Advances `control_steps` control periods (each `substeps` physics steps).
    pub fn step(&mut self, control_steps: usize) {
        for _ in 0..control_steps * self.substeps {
            self.world.step();
        }
    }

    pub fn object_poses(&self) -> Vec<Rigid> {
        self.objects
            .iter()
            .map(|h| from_pose(self.world.bodies[*h].position()))
            .collect()
    }

    /// Linear (m/s) and angular (rad/s, world frame) velocity of each object.
    pub fn object_velocities(&self) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        self.objects
            .iter()
            .map(|h| {
                let b = &self.world.bodies[*h];
                let (v, w) = (b.linvel(), b.angvel());
                (Vector3::new(v.x, v.y, v.z), Vector3::new(w.x, w.y, w.z))
            })
            .collect()
    }
}

/// Object poses at every control step of a rollout: `steps + 1` frames (the first is the
/// start), `O` poses each.
pub fn rollout_objects(
    table: Option<&TableSpec>,
    objects: &[ObjectSpec],
    steps: usize,
    o: &WorldOptions,
) -> Result<Vec<Vec<Rigid>>> {
    let mut w = ObjectWorld::new(table, objects, o)?;
    let mut out = Vec::with_capacity(steps + 1);
    out.push(w.object_poses());
    for _ in 0..steps {
        w.step(1);
        out.push(w.object_poses());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(h: f64, pose: Rigid) -> ObjectSpec {
        let mut v = Vec::new();
        for sx in [-h, h] {
            for sy in [-h, h] {
                for sz in [-h, h] {
                    v.push([sx, sy, sz]);
                }
            }
        }
        ObjectSpec {
            vertices: v,
            faces: vec![],
            pose,
            density: 500.0,
            shape: Shape::ConvexHull,
        }
    }

    const TABLE: TableSpec = TableSpec {
        height: 0.75,
        center: [0.0, 0.0],
        size: [1.0, 1.0],
        thickness: 0.04,
    };

    #[test]
    fn an_object_at_rest_stays_at_rest() {
        let mut p = Rigid::identity();
        p.t = Vector3::new(0.1, 0.0, 0.75 + 0.03);
        let traj = rollout_objects(
            Some(&TABLE),
            &[cube(0.03, p)],
            300,
            &WorldOptions::default(),
        )
        .unwrap();
        let drift = (traj[300][0].t - traj[0][0].t).norm();
        assert!(drift < 1e-3, "drift {drift}");
    }

    fn cube_points(h: f64, c: [f64; 3]) -> Vec<P3> {
        cube(h, Rigid::identity())
            .vertices
            .iter()
            .map(|p| [p[0] + c[0], p[1] + c[1], p[2] + c[2]])
            .collect()
    }

    #[test]
    fn convex_parts_make_one_body_that_rests_on_its_parts() {
        // Two cubes 6 cm apart (a gap the hull would fill), resting side by side.
        let parts = vec![
            cube_points(0.02, [-0.05, 0.0, 0.0]),
            cube_points(0.02, [0.05, 0.0, 0.0]),
        ];
        let mut p = Rigid::identity();
        p.t = Vector3::new(0.0, 0.1, 0.75 + 0.02);
        let mut obj = cube(0.02, p);
        obj.shape = Shape::Convexes(parts.clone());
        let traj = rollout_objects(Some(&TABLE), &[obj], 300, &WorldOptions::default()).unwrap();
        let drift = (traj[300][0].t - traj[0][0].t).norm();
        assert!(drift < 1e-3, "drift {drift}");
        // One part alone is a plain convex body and rests too.
        let mut one = cube(0.02, p);
        one.shape = Shape::Convexes(parts[..1].to_vec());
        let traj = rollout_objects(Some(&TABLE), &[one], 100, &WorldOptions::default()).unwrap();
        assert!((traj[100][0].t - traj[0][0].t).norm() < 1e-3);
    }

    #[test]
    fn empty_or_flat_parts_are_named() {
        let mut obj = cube(0.02, Rigid::identity());
        obj.shape = Shape::Convexes(vec![]);
        let err = rollout_objects(None, &[obj.clone()], 1, &WorldOptions::default()).unwrap_err();
        assert!(err.to_string().contains("no convex parts"), "{err}");
        let flat = vec![
            [0.0, 0.0, 0.0],
            [0.1, 0.0, 0.0],
            [0.0, 0.1, 0.0],
            [0.1, 0.1, 0.0],
        ];
        obj.shape = Shape::Convexes(vec![cube_points(0.02, [0.0; 3]), flat]);
        let err = rollout_objects(None, &[obj], 1, &WorldOptions::default()).unwrap_err();
        assert!(err.to_string().contains("parts[1]"), "{err}");
        assert!(err.to_string().contains("no volume"), "{err}");
    }

    #[test]
    fn a_many_sided_hull_at_rest_does_not_creep() {
        let mut v = Vec::new();
        for i in 0..16 {
            let a = i as f64 / 16.0 * std::f64::consts::TAU;
            v.push([0.03 * a.cos(), 0.03 * a.sin(), -0.05]);
            v.push([0.03 * a.cos(), 0.03 * a.sin(), 0.05]);
        }
        let mut p = Rigid::identity();
        p.t = Vector3::new(0.1, -0.2, 0.75 + 0.05);
        let obj = ObjectSpec {
            vertices: v,
            faces: vec![],
            pose: p,
            density: 500.0,
            shape: Shape::ConvexHull,
        };
        let traj = rollout_objects(Some(&TABLE), &[obj], 300, &WorldOptions::default()).unwrap();
        let drift = (traj[300][0].t - traj[0][0].t).norm();
        assert!(drift < 1e-3, "drift {drift}");
    }

    #[test]
    fn free_fall_follows_the_analytic_trajectory() {
        let mut p = Rigid::identity();
        p.t = Vector3::new(0.0, 0.0, 5.0);
        let o = WorldOptions::default();
        let mut w = ObjectWorld::new(None, &[cube(0.03, p)], &o).unwrap();
        let h = o.dt / o.substeps as f64;
        for k in 1..=30 {
            w.step(1);
            let t = k as f64 * o.dt;
            let z = w.object_poses()[0].t[2];
            let v = w.object_velocities()[0].0[2];
            // A first-order integrator is within g·h·t/2 of the exact fall, and h·g in speed.
            assert!(
                (z - (5.0 - 0.5 * o.gravity * t * t)).abs() <= 0.5 * o.gravity * h * t + 1e-12,
                "{k}: z {z}"
            );
            assert!(
                (v + o.gravity * t).abs() <= o.gravity * h + 1e-12,
                "{k}: v {v}"
            );
        }
    }

    /// The deepest a cube dropped `drop` m onto the table sinks into it (m, negative when
    /// it overlaps), stepping at 1/120 s.
    fn deepest(contact_prediction: f64, drop: f64) -> f64 {
        let mut p = Rigid::identity();
        p.t = Vector3::new(0.0, 0.0, 0.75 + 0.03 + drop);
        let o = WorldOptions {
            dt: 1.0 / 120.0,
            substeps: 1,
            contact_prediction,
            ..WorldOptions::default()
        };
        let mut w = ObjectWorld::new(Some(&TABLE), &[cube(0.03, p)], &o).unwrap();
        (0..60)
            .map(|_| {
                w.step(1);
                w.object_poses()[0].t[2] - 0.78
            })
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn only_bodies_faster_than_the_prediction_per_step_overlap() {
        // Dropped 15 mm, the cube lands at 0.54 m/s: 4.5 mm per step.
        let slow = deepest(0.005, 0.015);
        assert!(slow > -2e-4, "within the prediction: sank {slow}");
        let fast = deepest(0.001, 0.015);
        assert!(fast < -1e-3, "beyond the prediction: sank only {fast}");
        for bad in [0.0, -0.001, f64::NAN] {
            let o = WorldOptions {
                contact_prediction: bad,
                ..WorldOptions::default()
            };
            assert!(new_world(&o).is_err(), "{bad} accepted");
        }
    }
}
