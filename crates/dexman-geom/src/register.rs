//! Rigid and similarity registration of corresponded point sets: Kabsch, Umeyama, a RANSAC
//! variant for correspondences with outliers, and batched forms over frames.

use crate::error::{degenerate, invalid, Result};
use crate::parallel;
use crate::types::{check_finite, dist, ransac_iterations, v3, Rigid, P3};
use nalgebra::{Matrix3, Vector3};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

/// Below this ratio of the second to the first singular value of the cross-covariance the
/// rotation is not determined (all points on a line, or on one point).
const RANK_RATIO: f64 = 1e-10;

/// A similarity transform `x ↦ s R x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rigid: Rigid,
}

impl Similarity {
    /// Row-major 4×4 matrix `[sR t; 0 1]`.
    pub fn to_row_major(&self) -> [f64; 16] {
        let mut m = self.rigid.to_row_major();
        for r in 0..3 {
            for c in 0..3 {
                m[r * 4 + c] *= self.scale;
            }
        }
        m
    }
}

fn check_pair(p: &[P3], q: &[P3], weights: Option<&[f64]>) -> Result<()> {
    if p.len() != q.len() {
        return Err(invalid(
            "Q",
            format!(
                "has {} points but P has {}; correspondences must pair up",
                q.len(),
                p.len()
            ),
        ));
    }
    if p.len() < 3 {
        return Err(degenerate(
            "P",
            format!("{} points; at least 3 are needed", p.len()),
        ));
    }
    check_finite("P", p.as_flattened())?;
    check_finite("Q", q.as_flattened())?;
    if let Some(w) = weights {
        if w.len() != p.len() {
            return Err(invalid(
                "weights",
                format!("has {} values for {} points", w.len(), p.len()),
            ));
        }
        check_finite("weights", w)?;
        if let Some(i) = w.iter().position(|&x| x < 0.0) {
            return Err(invalid(
                "weights",
                format!("value {i} is negative ({})", w[i]),
            ));
        }
        let total = w.iter().sum::<f64>();
        if total <= 0.0 {
            return Err(invalid("weights", "sum to zero"));
        }
        if !total.is_finite() {
            return Err(invalid("weights", "are too large: their sum overflows"));
        }
    }
    Ok(())
}

struct Moments {
    cp: Vector3<f64>,
    cq: Vector3<f64>,
    /// Σ w (p − c_p)(q − c_q)ᵀ / Σ w
    h: Matrix3<f64>,
    /// Σ w |p − c_p|² / Σ w
    var_p: f64,
}

fn moments(p: &[P3], q: &[P3], w: Option<&[f64]>) -> Moments {
    let wt = |i: usize| w.map_or(1.0, |w| w[i]);
    let total: f64 = (0..p.len()).map(wt).sum();
    let mut cp = Vector3::zeros();
    let mut cq = Vector3::zeros();
    for i in 0..p.len() {
        cp += wt(i) * v3(&p[i]);
        cq += wt(i) * v3(&q[i]);
    }
    cp /= total;
    cq /= total;
    let mut h = Matrix3::zeros();
    let mut var_p = 0.0;
    for i in 0..p.len() {
        let a = v3(&p[i]) - cp;
        let b = v3(&q[i]) - cq;
        h += wt(i) * a * b.transpose();
        var_p += wt(i) * a.norm_squared();
    }
    Moments {
        cp,
        cq,
        h: h / total,
        var_p: var_p / total,
    }
}

/// Rotation maximising `tr(Rᵀ Hᵀ)`-style alignment from the cross-covariance `h` (P→Q), with
/// the reflection fix; also returns `Σ d_i σ_i` (needed for the Umeyama scale).
fn rotation_from_cross_covariance(h: &Matrix3<f64>) -> Result<(Matrix3<f64>, f64)> {
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u.unwrap(), svd.v_t.unwrap());
    // nalgebra does not sort singular values; order them to test the rank.
    let mut s = [
        svd.singular_values[0],
        svd.singular_values[1],
        svd.singular_values[2],
    ];
    s.sort_by(|a, b| b.total_cmp(a));
    if !(s[0] > 0.0) || s[1] <= RANK_RATIO * s[0] {
        return Err(degenerate(
            "P",
            "points are collinear or coincident (or Q is); the rotation is not determined",
        ));
    }
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    // Flip the axis of the smallest singular value when the best orthogonal map is a reflection.
    let smallest = (0..3)
        .min_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]))
        .unwrap();
    let mut dm = Matrix3::identity();
    dm[(smallest, smallest)] = d;
    let r = v * dm * u.transpose();
    let trace_ds: f64 = (0..3).map(|i| dm[(i, i)] * svd.singular_values[i]).sum();
    Ok((r, trace_ds))
}

/// The rigid transform `T` minimising `Σ w_i |T p_i − q_i|²` (Kabsch/Arun), `P, Q (N,3)`,
/// `weights (N,)` non-negative or `None` for equal weights.
pub fn kabsch(p: &[P3], q: &[P3], weights: Option<&[f64]>) -> Result<Rigid> {
    check_pair(p, q, weights)?;
    kabsch_unchecked(p, q, weights)
}

fn finite_moments(p: &[P3], q: &[P3], weights: Option<&[f64]>) -> Result<Moments> {
    let m = moments(p, q, weights);
    if !(m.h.iter().all(|v| v.is_finite())
        && m.var_p.is_finite()
        && m.cp.iter().chain(m.cq.iter()).all(|v| v.is_finite()))
    {
        return Err(invalid(
            "P",
            "coordinates or weights too large: their moments overflow",
        ));
    }
    Ok(m)
}

fn kabsch_unchecked(p: &[P3], q: &[P3], weights: Option<&[f64]>) -> Result<Rigid> {
    let m = finite_moments(p, q, weights)?;
    let (r, _) = rotation_from_cross_covariance(&m.h)?;
    Ok(Rigid {
        r,
        t: m.cq - r * m.cp,
    })
}

/// The similarity `x ↦ s R x + t` minimising `Σ w_i |s R p_i + t − q_i|²` (Umeyama 1991).
pub fn umeyama(p: &[P3], q: &[P3], weights: Option<&[f64]>) -> Result<Similarity> {
    check_pair(p, q, weights)?;
    let m = finite_moments(p, q, weights)?;
    if m.var_p <= 0.0 {
        return Err(degenerate(
            "P",
            "all points coincide; the scale is not determined",
        ));
    }
    let (r, trace_ds) = rotation_from_cross_covariance(&m.h)?;
    let scale = trace_ds / m.var_p;
    Ok(Similarity {
        scale,
        rigid: Rigid {
            r,
            t: m.cq - scale * (r * m.cp),
        },
    })
}

/// Options of `kabsch_ransac`.
#[derive(Debug, Clone, Copy)]
pub struct RansacOptions {
    /// A correspondence is an inlier when `|T p − q| ≤ threshold` (metres).
    pub threshold: f64,
    /// Upper bound on the number of minimal samples drawn.
    pub max_iterations: usize,
    /// Stop early once a sample this likely to be outlier-free has been seen.
    pub confidence: f64,
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        RansacOptions {
            threshold: 0.01,
            max_iterations: 1000,
            confidence: 0.999,
            seed: 0,
        }
    }
}

fn inliers_of(t: &Rigid, p: &[P3], q: &[P3], threshold: f64) -> (Vec<bool>, usize, f64) {
    let mut mask = vec![false; p.len()];
    let mut count = 0;
    let mut cost = 0.0;
    for i in 0..p.len() {
        let e = dist(&t.apply(&p[i]), &q[i]);
        if e <= threshold {
            mask[i] = true;
            count += 1;
            cost += e * e;
        } else {
            cost += threshold * threshold;
        }
    }
    (mask, count, cost)
}

/// Kabsch robust to outlying correspondences: RANSAC over minimal 3-point samples (scored by
/// inlier count, ties by truncated squared error), then Kabsch refits on the inliers until the
/// inlier set stops changing. Returns the transform and the inlier mask `(N,)`.
///
/// Deterministic for a given `options.seed`.
pub fn kabsch_ransac(p: &[P3], q: &[P3], options: &RansacOptions) -> Result<(Rigid, Vec<bool>)> {
    check_pair(p, q, None)?;
    if !(options.threshold > 0.0) || !options.threshold.is_finite() {
        return Err(invalid(
            "threshold",
            format!("must be positive and finite, got {}", options.threshold),
        ));
    }
    if !(options.confidence > 0.0 && options.confidence < 1.0) {
        return Err(invalid(
            "confidence",
            format!("must lie in (0, 1), got {}", options.confidence),
        ));
    }
    let n = p.len();
    let mut rng = Pcg64Mcg::seed_from_u64(options.seed);
    let mut best: Option<(Rigid, usize, f64)> = None;
    let mut needed = options.max_iterations;
    let mut it = 0;
    while it < needed.min(options.max_iterations) {
        it += 1;
        let idx = sample(&mut rng, n, 3);
        let sp: Vec<P3> = idx.iter().map(|i| p[i]).collect();
        let sq: Vec<P3> = idx.iter().map(|i| q[i]).collect();
        let Ok(t) = kabsch_unchecked(&sp, &sq, None) else {
            continue; // a collinear sample
        };
        let (_, count, cost) = inliers_of(&t, p, q, options.threshold);
        let better = match &best {
            None => true,
            Some((_, c, e)) => count > *c || (count == *c && cost < *e),
        };
        if better {
            best = Some((t, count, cost));
            needed = ransac_iterations(
                count as f64 / n as f64,
                3,
                options.confidence,
                options.max_iterations,
            );
        }
    }
    let Some((mut t, _, _)) = best else {
        return Err(degenerate(
            "P",
            "every sample was collinear; the rotation is not determined",
        ));
    };
    let (mut mask, mut count, _) = inliers_of(&t, p, q, options.threshold);
    if count < 3 {
        return Err(degenerate(
            "Q",
            format!("no 3 correspondences agree within threshold = {} m; the transform is not determined", options.threshold),
        ));
    }
    for _ in 0..10 {
        if count < 3 {
            break;
        }
        let ip: Vec<P3> = (0..n).filter(|&i| mask[i]).map(|i| p[i]).collect();
        let iq: Vec<P3> = (0..n).filter(|&i| mask[i]).map(|i| q[i]).collect();
        let Ok(refit) = kabsch_unchecked(&ip, &iq, None) else {
            break;
        };
        let (new_mask, new_count, _) = inliers_of(&refit, p, q, options.threshold);
        if new_count < count {
            break;
        }
        let same = new_mask == mask;
        t = refit;
        mask = new_mask;
        count = new_count;
        if same {
            break;
        }
    }
    Ok((t, mask))
}

/// Applies `solve` to each of the `B` frames of `N` points in `p`, `q` (frame-major) and
/// `weights` (`B·N` or `None`), in parallel; errors name the frame.
fn per_frame<T: Send>(
    p: &[P3],
    q: &[P3],
    n: usize,
    weights: Option<&[f64]>,
    solve: impl Fn(&[P3], &[P3], Option<&[f64]>) -> Result<T> + Sync + Send,
) -> Result<Vec<Result<T>>> {
    if n == 0 || !p.len().is_multiple_of(n) || p.len() != q.len() {
        return Err(invalid("P/Q", "must both have shape (B, N, 3) with N ≥ 1"));
    }
    if weights.is_some_and(|w| w.len() != p.len()) {
        return Err(invalid("weights", "must have shape (B, N)"));
    }
    Ok(parallel::map_range(p.len() / n, 64, |f| {
        let range = f * n..(f + 1) * n;
        let w = weights.map(|w| &w[range.clone()]);
        solve(&p[range.clone()], &q[range], w).map_err(|e| frame_error(e, f))
    }))
}

/// Kabsch over a batch: `p`, `q` hold `B` frames of `N` points each, frame-major; `weights`
/// holds `B·N` values or is `None`. One result per frame, so a degenerate frame does not spoil
/// the others; errors name the frame.
pub fn kabsch_batch(
    p: &[P3],
    q: &[P3],
    n: usize,
    weights: Option<&[f64]>,
) -> Result<Vec<Result<Rigid>>> {
    per_frame(p, q, n, weights, kabsch)
}

/// Umeyama over a batch, laid out as in `kabsch_batch`.
pub fn umeyama_batch(
    p: &[P3],
    q: &[P3],
    n: usize,
    weights: Option<&[f64]>,
) -> Result<Vec<Result<Similarity>>> {
    per_frame(p, q, n, weights, umeyama)
}

fn frame_error(e: crate::GeomError, frame: usize) -> crate::GeomError {
    use crate::GeomError::*;
    match e {
        Invalid { arg, reason } => Invalid {
            arg: format!("{arg}[{frame}]"),
            reason,
        },
        Degenerate { arg, reason } => Degenerate {
            arg: format!("{arg}[{frame}]"),
            reason,
        },
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};

    fn cloud() -> Vec<P3> {
        (0..50)
            .map(|i| {
                let f = i as f64;
                [
                    (f * 0.7).sin(),
                    (f * 1.3).cos() * 0.5,
                    (f * 0.37).sin() * 0.2 + f * 0.01,
                ]
            })
            .collect()
    }

    fn truth() -> Rigid {
        let axis = Unit::new_normalize(Vector3::new(0.3, -0.5, 0.8));
        Rigid {
            r: *Rotation3::from_axis_angle(&axis, 2.5).matrix(),
            t: Vector3::new(0.1, -2.0, 0.5),
        }
    }

    #[test]
    fn kabsch_recovers_rigid_transform() {
        let p = cloud();
        let t = truth();
        let q: Vec<P3> = p.iter().map(|x| t.apply(x)).collect();
        let est = kabsch(&p, &q, None).unwrap();
        assert!((est.r - t.r).abs().max() < 1e-12);
        assert!((est.t - t.t).abs().max() < 1e-12);
    }

    #[test]
    fn umeyama_recovers_scale() {
        let p = cloud();
        let t = truth();
        let q: Vec<P3> = p
            .iter()
            .map(|x| {
                let y = t.apply(&[x[0] * 0.5, x[1] * 0.5, x[2] * 0.5]);
                [y[0], y[1], y[2]]
            })
            .collect();
        // q = R (0.5 x) + t  →  s = 0.5
        let est = umeyama(&p, &q, None).unwrap();
        assert!((est.scale - 0.5).abs() < 1e-12);
        assert!((est.rigid.r - t.r).abs().max() < 1e-12);
    }

    #[test]
    fn ransac_ignores_outliers() {
        let p = cloud();
        let t = truth();
        let mut q: Vec<P3> = p.iter().map(|x| t.apply(x)).collect();
        for i in (0..q.len()).step_by(3) {
            q[i] = [q[i][0] + 1.0, q[i][1] - 0.7, q[i][2] + 0.3];
        }
        let (est, mask) = kabsch_ransac(
            &p,
            &q,
            &RansacOptions {
                threshold: 1e-3,
                ..Default::default()
            },
        )
        .unwrap();
        assert!((est.r - t.r).abs().max() < 1e-9);
        assert_eq!(mask.iter().filter(|&&m| !m).count(), 17);
    }

    #[test]
    fn collinear_points_are_degenerate() {
        let p: Vec<P3> = (0..5).map(|i| [i as f64, 0.0, 0.0]).collect();
        assert!(matches!(
            kabsch(&p, &p, None),
            Err(crate::GeomError::Degenerate { .. })
        ));
    }
}
