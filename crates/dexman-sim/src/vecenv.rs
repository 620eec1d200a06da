//! N independent copies of a scene world stepped together, in parallel over worlds.
//!
//! Every world is a copy of one template built once; a reset replaces a world by a fresh copy
//! of the template (so a reset world is bit-identical to a new one) and then applies the
//! requested joint values and object poses plus a seeded perturbation of the object poses.
//! Each world is stepped by one thread from start to end, so results do not depend on the
//! number of threads; the perturbation of world `i` at its `k`-th reset depends only on
//! `(seed, i, k)`.

use crate::error::{invalid, Result};
use crate::scene::SceneWorld;
use dexman_geom::{parallel, Rigid};
use nalgebra::{Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Perturbation of the object poses at each reset.
#[derive(Debug, Clone, Copy, Default)]
pub struct ResetNoise {
    /// Standard deviation of the horizontal (x, y) offset, metres.
    pub object_pos: f64,
    /// The largest rotation about the vertical axis, radians (uniform in ±this).
    pub object_yaw: f64,
}

/// Everything one step reports, flattened env-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Observation {
    /// `(N, dof)` joint values and velocities.
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    /// `(N, S)` frames of the reported sites.
    pub sites: Vec<Rigid>,
    /// `(N, O)` object poses and `(N, O, 6)` velocities (linear, angular).
    pub objects: Vec<Rigid>,
    pub object_velocities: Vec<f64>,
    /// `(N, C, O)` mean normal contact force on each contact site from each object, N.
    pub contact_forces: Vec<f64>,
}

pub struct VecEnv {
    template: SceneWorld,
    envs: Vec<SceneWorld>,
    /// Each world's observation taken at the end of its last step, while its state was still
    /// in the stepping thread's cache; `None` once the world is reset.
    stepped: Vec<Option<Observation>>,
    seed: u64,
    resets: Vec<u64>,
    noise: ResetNoise,
}

/// SplitMix64 finaliser: decorrelates nearby seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl VecEnv {
    /// `n` copies of `template`, each reset once (so each carries its own perturbation).
    pub fn new(template: SceneWorld, n: usize, seed: u64, noise: ResetNoise) -> Result<Self> {
        if n == 0 {
            return Err(invalid("num_envs", "must be at least 1"));
        }
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        if !(ok(noise.object_pos) && ok(noise.object_yaw)) {
            return Err(invalid("noise", "must be finite and non-negative"));
        }
        let mut v = VecEnv {
            envs: (0..n).map(|_| template.duplicate()).collect(),
            stepped: (0..n).map(|_| None).collect(),
            template,
            seed,
            resets: vec![0; n],
            noise,
        };
        let all: Vec<usize> = (0..n).collect();
        v.reset(&all, None, None)?;
        Ok(v)
    }

    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }

    pub fn template(&self) -> &SceneWorld {
        &self.template
    }

    /// Resets worlds `ids` to the template, then puts the robot at `q (len(ids)·dof)` (also
    /// the PD targets) and the objects at `objects (len(ids)·O)` when given, else at the
    /// template's; the object poses then get this reset's perturbation.
    pub fn reset(
        &mut self,
        ids: &[usize],
        q: Option<&[f64]>,
        objects: Option<&[Rigid]>,
    ) -> Result<()> {
        let (dof, n_obj) = (self.template.dof(), self.template.num_objects());
        self.check_ids(ids)?;
        if q.is_some_and(|q| q.len() != ids.len() * dof) {
            return Err(invalid("q", format!("expected ({}, {dof})", ids.len())));
        }
        if objects.is_some_and(|o| o.len() != ids.len() * n_obj) {
            return Err(invalid(
                "object_poses",
                format!("expected ({}, {n_obj}, 4, 4)", ids.len()),
            ));
        }
        let start = self.template.object_poses();
        for (r, &i) in ids.iter().enumerate() {
            let mut w = self.template.duplicate();
            if let Some(q) = q {
                let qi = &q[r * dof..(r + 1) * dof];
                w.set_robot_state(qi)?;
                w.set_targets(qi)?;
            }
            let mut rng = Pcg64Mcg::seed_from_u64(mix(
                mix(self.seed) ^ mix(i as u64 + 1).wrapping_add(self.resets[i])
            ));
            self.resets[i] += 1;
            for k in 0..n_obj {
                let mut p = objects.map_or(start[k], |o| o[r * n_obj + k]);
                if self.noise.object_pos > 0.0 || self.noise.object_yaw > 0.0 {
                    // Box–Muller: two normal draws for the horizontal offset.
                    let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
                    let rad = (-2.0 * u1.ln()).sqrt() * self.noise.object_pos;
                    let ang = std::f64::consts::TAU * u2;
                    let yaw = (2.0 * rng.random::<f64>() - 1.0) * self.noise.object_yaw;
                    let rz = Rotation3::from_axis_angle(&Unit::new_unchecked(Vector3::z()), yaw);
                    p = Rigid {
                        r: rz.into_inner() * p.r,
                        t: p.t + Vector3::new(rad * ang.cos(), rad * ang.sin(), 0.0),
                    };
                }
                w.set_object_pose(k, &p)?;
            }
            self.envs[i] = w;
            self.stepped[i] = None;
        }
        Ok(())
    }

    /// How many times each world has been reset: world `i`'s next reset draws its
    /// perturbation from `(seed, i, reset_counts()[i])`.
    pub fn reset_counts(&self) -> &[u64] {
        &self.resets
    }

    /// Sets the reset counters of worlds `ids` (see [`VecEnv::reset_counts`]): with them a
    /// saved world's last reset can be made again, perturbation and all.
    pub fn set_reset_counts(&mut self, ids: &[usize], counts: &[u64]) -> Result<()> {
        self.check_ids(ids)?;
        if counts.len() != ids.len() {
            return Err(invalid(
                "counts",
                format!("{} counts for {} worlds", counts.len(), ids.len()),
            ));
        }
        for (&i, &k) in ids.iter().zip(counts) {
            self.resets[i] = k;
        }
        Ok(())
    }

    fn check_ids(&self, ids: &[usize]) -> Result<()> {
        let mut seen = vec![false; self.envs.len()];
        for &i in ids {
            if i >= self.envs.len() || std::mem::replace(&mut seen[i], true) {
                return Err(invalid(
                    "env_ids",
                    format!("{i} is out of range or repeated"),
                ));
            }
        }
        Ok(())
    }

    /// Sets the PD targets `(len(ids)·dof)` of worlds `ids` and advances those worlds one
    /// control period; the others stay as they are. A world stepped alone ends exactly as it
    /// would have in a step of all of them (each world is stepped on its own).
    pub fn step_some(&mut self, ids: &[usize], targets: &[f64]) -> Result<()> {
        let dof = self.template.dof();
        self.check_ids(ids)?;
        if targets.len() != ids.len() * dof {
            return Err(invalid(
                "joint_targets",
                format!(
                    "expected ({}, {dof}), got {} values",
                    ids.len(),
                    targets.len()
                ),
            ));
        }
        dexman_geom::types::check_finite("joint_targets", targets)?;
        let mut row = vec![usize::MAX; self.envs.len()];
        for (r, &i) in ids.iter().enumerate() {
            row[i] = r;
        }
        let mut pairs: Vec<_> = self
            .envs
            .iter_mut()
            .zip(&mut self.stepped)
            .zip(&row)
            .filter(|(_, &r)| r != usize::MAX)
            .map(|((w, o), &r)| (w, o, r))
            .collect();
        parallel::for_each_chunk_mut(&mut pairs, 1, |_, chunk| {
            let (w, obs, r) = &mut chunk[0];
            w.set_targets(&targets[*r * dof..(*r + 1) * dof])
                .expect("checked above");
            w.step();
            **obs = Some(observation(w));
        });
        Ok(())
    }

    /// Sets the PD targets `(N·dof)` and advances every world one control period.
    pub fn step(&mut self, targets: &[f64]) -> Result<()> {
        let dof = self.template.dof();
        if targets.len() != self.envs.len() * dof {
            return Err(invalid(
                "joint_targets",
                format!(
                    "expected ({}, {dof}), got {} values",
                    self.envs.len(),
                    targets.len()
                ),
            ));
        }
        dexman_geom::types::check_finite("joint_targets", targets)?;
        let mut pairs: Vec<_> = self.envs.iter_mut().zip(&mut self.stepped).collect();
        parallel::for_each_chunk_mut(&mut pairs, 1, |i, pair| {
            let (w, obs) = &mut pair[0];
            w.set_targets(&targets[i * dof..(i + 1) * dof])
                .expect("checked above");
            w.step();
            **obs = Some(observation(w));
        });
        Ok(())
    }

    /// The state of every world.
    pub fn observe(&self) -> Observation {
        let n = self.envs.len();
        // Worlds reset since their last step are observed now, in parallel.
        let fresh: Vec<Option<Observation>> = if self.stepped.iter().any(Option::is_none) {
            parallel::map_range(n, 4, |i| {
                self.stepped[i]
                    .is_none()
                    .then(|| observation(&self.envs[i]))
            })
        } else {
            Vec::new()
        };
        let per: Vec<&Observation> = (0..n)
            .map(|i| {
                self.stepped[i]
                    .as_ref()
                    .or_else(|| fresh[i].as_ref())
                    .expect("every world is observed")
            })
            .collect();
        concat(&per)
    }
}

/// The worlds' observations one after the other.
fn concat(per: &[&Observation]) -> Observation {
    let total = |f: fn(&Observation) -> usize| per.iter().map(|o| f(o)).sum::<usize>();
    let mut out = Observation {
        q: Vec::with_capacity(total(|o| o.q.len())),
        qd: Vec::with_capacity(total(|o| o.qd.len())),
        sites: Vec::with_capacity(total(|o| o.sites.len())),
        objects: Vec::with_capacity(total(|o| o.objects.len())),
        object_velocities: Vec::with_capacity(total(|o| o.object_velocities.len())),
        contact_forces: Vec::with_capacity(total(|o| o.contact_forces.len())),
    };
    for o in per {
        out.q.extend_from_slice(&o.q);
        out.qd.extend_from_slice(&o.qd);
        out.sites.extend_from_slice(&o.sites);
        out.objects.extend_from_slice(&o.objects);
        out.object_velocities
            .extend_from_slice(&o.object_velocities);
        out.contact_forces.extend_from_slice(&o.contact_forces);
    }
    out
}

/// One world's observation.
fn observation(w: &SceneWorld) -> Observation {
    let (q, qd) = w.joint_states();
    Observation {
        q,
        qd,
        sites: w.site_poses(),
        objects: w.object_poses(),
        object_velocities: w.object_velocities().concat(),
        contact_forces: w.contact_forces(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mjcf;
    use crate::scene::RobotSpec;
    use crate::world::{ObjectSpec, Shape, TableSpec, WorldOptions};

    #[test]
    fn observe_reports_each_world_as_it_is_after_steps_and_resets() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../python/dexman/robots/g1_shadow.xml"
        );
        let m = mjcf::load(std::path::Path::new(path)).unwrap();
        let h = 0.03;
        let corners = (0..8).map(|k| {
            let s = |b: usize| if k >> b & 1 == 1 { h } else { -h };
            [s(0), s(1), s(2)]
        });
        let mut pose = Rigid::identity();
        pose.t = Vector3::new(0.32, -0.15, 0.75 + h);
        let world = SceneWorld::new(
            Some(&RobotSpec {
                model: &m,
                base: Rigid::identity(),
                q0: vec![0.0; m.dof()],
                sites: (0..m.sites.len()).collect(),
                gravity_compensation: true,
                contact_sites: vec![0],
            }),
            Some(&TableSpec {
                height: 0.75,
                center: [0.4, 0.0],
                size: [0.8, 1.2],
                thickness: 0.05,
            }),
            &[ObjectSpec {
                vertices: corners.collect(),
                faces: Vec::new(),
                pose,
                density: 500.0,
                shape: Shape::ConvexHull,
            }],
            &WorldOptions::default(),
        )
        .unwrap();
        let noise = ResetNoise {
            object_pos: 0.01,
            object_yaw: 0.2,
        };
        let mut env = VecEnv::new(world, 3, 5, noise).unwrap();
        let as_now = |env: &VecEnv| {
            let each: Vec<Observation> = env.envs.iter().map(observation).collect();
            concat(&each.iter().collect::<Vec<_>>())
        };
        assert_eq!(env.observe(), as_now(&env));
        let targets: Vec<f64> = (0..3 * m.dof()).map(|k| 0.1 * (k % 7) as f64).collect();
        for _ in 0..3 {
            env.step(&targets).unwrap();
        }
        let stepped = env.observe();
        assert_eq!(stepped, as_now(&env));
        // World 1 back at the start, the others as stepped.
        env.reset(&[1], None, None).unwrap();
        let after = env.observe();
        assert_eq!(after, as_now(&env));
        assert_ne!(after.q, stepped.q);
        env.step(&targets).unwrap();
        assert_eq!(env.observe(), as_now(&env));
    }
}
