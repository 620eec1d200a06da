//! Inverse kinematics for site pose targets: damped least squares (Levenberg–Marquardt with
//! error-dependent damping, Sugihara 2011) over a chosen set of joints, joint limits enforced by
//! projection after every step, random restarts within the limits when a solve stalls, and a
//! trajectory form that warm-starts each frame from the previous solution.

use crate::error::{invalid, Result};
use crate::kinematics::Model;
use dexman_geom::parallel;
use dexman_geom::Rigid;
use nalgebra::{DMatrix, DVector, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Options of the IK solvers.
#[derive(Debug, Clone, Copy)]
pub struct IkOptions {
    /// Converged when every site is within this distance (metres) …
    pub pos_tolerance: f64,
    /// … and this angle (radians) of its target.
    pub rot_tolerance: f64,
    pub max_iterations: usize,
    /// Extra starts from random configurations within the limits when a solve fails.
    pub restarts: usize,
    /// Metres per radian when position and orientation errors are weighed together.
    pub rot_weight: f64,
    /// Largest change of one joint in one step (radians or metres).
    pub max_step: f64,
    pub seed: u64,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            pos_tolerance: 1e-4,
            rot_tolerance: 1e-3,
            max_iterations: 200,
            restarts: 32,
            rot_weight: 0.2,
            max_step: 0.3,
            seed: 0,
        }
    }
}

/// One IK solution.
#[derive(Debug, Clone)]
pub struct IkSolution {
    /// Full configuration `(dof,)`; joints outside the active set keep their initial values.
    pub q: Vec<f64>,
    /// Per target site: position error (metres) and rotation error (radians) at `q`.
    pub pos_error: Vec<f64>,
    pub rot_error: Vec<f64>,
    pub converged: bool,
}

/// Which sites to place and which joints may move.
#[derive(Debug, Clone)]
pub struct IkTask {
    sites: Vec<usize>,
    active: Vec<usize>,
    /// The sites' bodies and their ancestors, ascending: the only frames a solve computes.
    chain: Vec<usize>,
}

impl IkTask {
    pub fn new(model: &Model, sites: Vec<usize>, active: Vec<usize>) -> Result<Self> {
        if sites.is_empty() {
            return Err(invalid("sites", "no target site given"));
        }
        if let Some(s) = sites.iter().find(|&&s| s >= model.sites.len()) {
            return Err(invalid("sites", format!("site index {s} out of range")));
        }
        if active.is_empty() {
            return Err(invalid("joints", "no joint may move"));
        }
        if let Some(j) = active.iter().find(|&&j| j >= model.dof()) {
            return Err(invalid("joints", format!("joint index {j} out of range")));
        }
        let bodies: Vec<usize> = sites.iter().map(|&s| model.sites[s].body).collect();
        let chain = model.chain(&bodies);
        Ok(IkTask {
            sites,
            active,
            chain,
        })
    }
}

/// Rotation vector of `r`; through a quaternion so that half-turns come out as π, not 0 (the
/// skew part of a matrix vanishes at π).
fn rot_vec(r: &nalgebra::Matrix3<f64>) -> Vector3<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r)).scaled_axis()
}

struct Eval {
    err: DVector<f64>,
    pos: Vec<f64>,
    rot: Vec<f64>,
}

fn evaluate(
    model: &Model,
    task: &IkTask,
    targets: &[Rigid],
    q: &[f64],
    w: f64,
) -> (Eval, crate::kinematics::Frames) {
    let frames = model.frames_of(q, &task.chain);
    let k = task.sites.len();
    let mut err = DVector::zeros(6 * k);
    let mut pos = Vec::with_capacity(k);
    let mut rot = Vec::with_capacity(k);
    for (i, &s) in task.sites.iter().enumerate() {
        let cur = model.site_frame(&frames, s);
        let dp = targets[i].t - cur.t;
        let dr = rot_vec(&(targets[i].r * cur.r.transpose()));
        for a in 0..3 {
            err[6 * i + a] = dp[a];
            err[6 * i + 3 + a] = w * dr[a];
        }
        pos.push(dp.norm());
        rot.push(dr.norm());
    }
    (Eval { err, pos, rot }, frames)
}

fn done(e: &Eval, o: &IkOptions) -> bool {
    e.pos.iter().all(|&p| p <= o.pos_tolerance) && e.rot.iter().all(|&r| r <= o.rot_tolerance)
}

fn clamp_to_limits(model: &Model, task: &IkTask, q: &mut [f64]) {
    for &j in &task.active {
        if let Some((lo, hi)) = model.joints[j].range {
            q[j] = q[j].clamp(lo, hi);
        }
    }
}

/// The damped step `(JᵀJ + λI)⁻¹ Jᵀe` over the active joints, with joints that sit at a limit
/// and would be pushed past it held fixed (their column removed and the step solved again), so
/// that the free joints still make progress at the boundary.
fn limited_step(
    model: &Model,
    task: &IkTask,
    q: &[f64],
    jtj: &DMatrix<f64>,
    jte: &DVector<f64>,
    damping: f64,
) -> Option<DVector<f64>> {
    let na = task.active.len();
    let mut free = vec![true; na];
    loop {
        let idx: Vec<usize> = (0..na).filter(|&c| free[c]).collect();
        if idx.is_empty() {
            return Some(DVector::zeros(na));
        }
        let m = idx.len();
        let lhs = DMatrix::from_fn(m, m, |a, b| {
            jtj[(idx[a], idx[b])] + if a == b { damping } else { 0.0 }
        });
        let rhs = DVector::from_fn(m, |a, _| jte[idx[a]]);
        let sub = lhs.cholesky()?.solve(&rhs);
        let mut step = DVector::zeros(na);
        let mut changed = false;
        for (a, &c) in idx.iter().enumerate() {
            step[c] = sub[a];
            if let Some((lo, hi)) = model.joints[task.active[c]].range {
                let v = q[task.active[c]];
                if (v <= lo && sub[a] < 0.0) || (v >= hi && sub[a] > 0.0) {
                    free[c] = false;
                    changed = true;
                }
            }
        }
        if !changed {
            return Some(step);
        }
    }
}

/// One damped-least-squares descent from `q`.
fn descend(
    model: &Model,
    task: &IkTask,
    targets: &[Rigid],
    mut q: Vec<f64>,
    o: &IkOptions,
) -> (Vec<f64>, Eval) {
    let na = task.active.len();
    let n = model.dof();
    clamp_to_limits(model, task, &mut q);
    let (mut e, mut frames) = evaluate(model, task, targets, &q, o.rot_weight);
    let mut mu = 1.0;
    for _ in 0..o.max_iterations {
        if done(&e, o) {
            break;
        }
        let mut jac = DMatrix::zeros(6 * task.sites.len(), na);
        for (i, &s) in task.sites.iter().enumerate() {
            let p = model.site_frame(&frames, s).t;
            let full = model.point_jacobian(&frames, model.sites[s].body, &p);
            for (c, &j) in task.active.iter().enumerate() {
                for a in 0..3 {
                    jac[(6 * i + a, c)] = full[a * n + j];
                    jac[(6 * i + 3 + a, c)] = o.rot_weight * full[(3 + a) * n + j];
                }
            }
        }
        // Sugihara's damping (half the squared error plus a floor) keeps steps well posed near
        // singularities and still quadratic close to the solution; a step that does not lower
        // the error is retried with more damping (Levenberg–Marquardt).
        let energy = 0.5 * e.err.norm_squared();
        let jtj = jac.transpose() * &jac;
        let jte = jac.transpose() * &e.err;
        let mut accepted = false;
        while mu <= 1e8 {
            let Some(step) = limited_step(model, task, &q, &jtj, &jte, mu * energy + 1e-9) else {
                mu *= 10.0;
                continue;
            };
            let scale = (o.max_step / step.amax().max(1e-300)).min(1.0);
            let mut trial = q.clone();
            for (c, &j) in task.active.iter().enumerate() {
                trial[j] += scale * step[c];
            }
            clamp_to_limits(model, task, &mut trial);
            let (te, tf) = evaluate(model, task, targets, &trial, o.rot_weight);
            if te.err.norm_squared() < e.err.norm_squared() {
                q = trial;
                e = te;
                frames = tf;
                mu = (mu * 0.5).max(1e-3);
                accepted = true;
                break;
            }
            mu *= 10.0;
        }
        if !accepted {
            break; // stalled: at a limit or in a local minimum
        }
    }
    (q, e)
}

fn solve_one(
    model: &Model,
    task: &IkTask,
    targets: &[Rigid],
    q0: &[f64],
    o: &IkOptions,
    stream: u64,
) -> IkSolution {
    let (mut best_q, mut best) = descend(model, task, targets, q0.to_vec(), o);
    let mut rng = Pcg64Mcg::seed_from_u64(o.seed ^ stream.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    for _ in 0..o.restarts {
        if done(&best, o) {
            break;
        }
        let mut q = q0.to_vec();
        for &j in &task.active {
            let (lo, hi) = model.joints[j]
                .range
                .unwrap_or((-std::f64::consts::PI, std::f64::consts::PI));
            q[j] = rng.random_range(lo..=hi);
        }
        let (q, e) = descend(model, task, targets, q, o);
        if e.err.norm_squared() < best.err.norm_squared() {
            best_q = q;
            best = e;
        }
    }
    let converged = done(&best, o);
    IkSolution {
        q: best_q,
        pos_error: best.pos,
        rot_error: best.rot,
        converged,
    }
}

fn check(
    model: &Model,
    task: &IkTask,
    targets: &[[f64; 16]],
    q0: &[f64],
) -> Result<(Vec<Rigid>, usize)> {
    let k = task.sites.len();
    if targets.is_empty() || !targets.len().is_multiple_of(k) {
        return Err(invalid("targets", format!("expected shape (N, {k}, 4, 4)")));
    }
    let t = Rigid::batch_from_row_major("targets", targets)?;
    let n = targets.len() / k;
    let nq = model.check_q("q_init", q0)?;
    if nq != n && nq != 1 {
        return Err(invalid(
            "q_init",
            format!("expected 1 or {n} configurations, got {nq}"),
        ));
    }
    Ok((t, n))
}

/// Independent solves, in parallel: `targets (N·K)` for the task's `K` sites, `q0` one
/// configuration `(dof,)` or one per solve `(N·dof)`.
pub fn solve_batch(
    model: &Model,
    task: &IkTask,
    targets: &[[f64; 16]],
    q0: &[f64],
    o: &IkOptions,
) -> Result<Vec<IkSolution>> {
    let (t, n) = check(model, task, targets, q0)?;
    let (k, d) = (task.sites.len(), model.dof());
    let per_item = q0.len() == n * d;
    Ok(parallel::map_range(n, 4, |i| {
        let init = if per_item {
            &q0[i * d..(i + 1) * d]
        } else {
            q0
        };
        solve_one(model, task, &t[i * k..(i + 1) * k], init, o, i as u64)
    }))
}

/// Solves along a trajectory `targets (T·K)`, each frame warm-started from the last frame
/// that converged (`q0 (dof,)` starts the first).
pub fn solve_trajectory(
    model: &Model,
    task: &IkTask,
    targets: &[[f64; 16]],
    q0: &[f64],
    o: &IkOptions,
) -> Result<Vec<IkSolution>> {
    let (t, n) = check(model, task, targets, q0)?;
    if q0.len() != model.dof() {
        return Err(invalid(
            "q_init",
            "a trajectory starts from one configuration (dof,)",
        ));
    }
    let k = task.sites.len();
    let mut out: Vec<IkSolution> = Vec::with_capacity(n);
    // A frame that fails (an unreachable target) must not drag the next frames off: they
    // start from the last frame that converged.
    let mut q = q0.to_vec();
    for f in 0..n {
        let s = solve_one(model, task, &t[f * k..(f + 1) * k], &q, o, f as u64);
        if s.converged {
            q = s.q.clone();
        }
        out.push(s);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARM: &str = r#"<mujoco><compiler angle="radian"/><worldbody>
      <body name="s"><joint name="a" axis="0 0 1" range="-3 3"/>
        <body pos="0 0 0.3"><joint name="b" axis="0 1 0" range="-2 2"/>
          <body pos="0.3 0 0"><joint name="c" axis="0 1 0" range="-2.5 2.5"/>
            <body pos="0.25 0 0"><joint name="d" axis="1 0 0" range="-3 3"/>
              <joint name="e" axis="0 1 0" range="-1.5 1.5"/><joint name="f" axis="0 0 1" range="-1.5 1.5"/>
              <site name="hand" pos="0.05 0 0"/></body></body></body></body>
      </worldbody></mujoco>"#;

    #[test]
    fn reaches_targets_made_by_forward_kinematics() {
        let m = crate::mjcf::parse(ARM, "arm.xml").unwrap();
        let task = IkTask::new(&m, vec![0], (0..6).collect()).unwrap();
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let mut targets = Vec::new();
        for _ in 0..50 {
            let q: Vec<f64> = m
                .limits()
                .iter()
                .map(|(lo, hi)| rng.random_range(*lo..*hi))
                .collect();
            targets.push(m.site_frame(&m.frames(&q), 0).to_row_major());
        }
        let sols = solve_batch(&m, &task, &targets, &[0.0; 6], &IkOptions::default()).unwrap();
        let ok = sols.iter().filter(|s| s.converged).count();
        assert!(ok >= 49, "{ok}/50 converged");
        for s in &sols {
            for (j, (lo, hi)) in m.limits().iter().enumerate() {
                assert!(s.q[j] >= *lo && s.q[j] <= *hi);
            }
        }
    }

    #[test]
    fn a_half_turn_is_an_error_of_pi_not_zero() {
        let m = crate::mjcf::parse(ARM, "arm.xml").unwrap();
        let task = IkTask::new(&m, vec![0], (0..6).collect()).unwrap();
        let mut t = m.site_frame(&m.frames(&[0.0; 6]), 0);
        t.r *= nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
        let (e, _) = evaluate(&m, &task, &[t], &[0.0; 6], 1.0);
        assert!(
            (e.rot[0] - std::f64::consts::PI).abs() < 1e-9,
            "{}",
            e.rot[0]
        );
    }

    #[test]
    fn unreachable_targets_are_flagged_not_hidden() {
        let m = crate::mjcf::parse(ARM, "arm.xml").unwrap();
        let task = IkTask::new(&m, vec![0], (0..6).collect()).unwrap();
        let mut far = Rigid::identity();
        far.t = Vector3::new(5.0, 0.0, 0.0);
        let s = &solve_batch(
            &m,
            &task,
            &[far.to_row_major()],
            &[0.0; 6],
            &IkOptions::default(),
        )
        .unwrap()[0];
        assert!(!s.converged && s.pos_error[0] > 4.0);
        let mut nan = far.to_row_major();
        nan[3] = f64::NAN;
        assert!(solve_batch(&m, &task, &[nan], &[0.0; 6], &IkOptions::default()).is_err());
    }
}
