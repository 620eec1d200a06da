//! Pose-estimation metrics of DexMan Appendix B: ADD-S, ADD, AUC, VSD, mask IoU, failure rate
//! and RPE-based temporal stability, each after aligning the prediction to the truth at the
//! first frame.

use crate::error::{invalid, Result};
use crate::nearest::{spatial_order, PointIndex};
use crate::parallel;
use crate::raster::{check_stack, project_silhouette, RasterMesh};
use crate::types::{check_points, dist, rotation_angle, Rigid, P3};
use nalgebra::Matrix3;

/// Characteristic scales of the temporal-stability score (App. B): metres and radians.
pub const STABILITY_TRANS_SCALE: f64 = 0.01;
pub const STABILITY_ROT_SCALE: f64 = 0.1;

fn check_trajectories(pred: &[Rigid], gt: &[Rigid]) -> Result<()> {
    if pred.is_empty() {
        return Err(invalid("T_pred", "is empty; at least one frame is needed"));
    }
    if pred.len() != gt.len() {
        return Err(invalid(
            "T_gt",
            format!("has {} frames but T_pred has {}", gt.len(), pred.len()),
        ));
    }
    Ok(())
}

/// `T̃_i = [ΔR R_i | ΔR t_i + Δt]` with `ΔR = R*_1 R_1ᵀ`, `Δt = t*_1 − ΔR t_1`: the prediction
/// moved so that its first frame coincides with the truth's.
pub fn align_first_frame(pred: &[Rigid], gt: &[Rigid]) -> Result<Vec<Rigid>> {
    check_trajectories(pred, gt)?;
    let dr = gt[0].r * pred[0].r.transpose();
    let dt = gt[0].t - dr * pred[0].t;
    Ok(pred
        .iter()
        .map(|p| Rigid {
            r: dr * p.r,
            t: dr * p.t + dt,
        })
        .collect())
}

fn maybe_align(pred: &[Rigid], gt: &[Rigid], align: bool) -> Result<Vec<Rigid>> {
    if align {
        align_first_frame(pred, gt)
    } else {
        check_trajectories(pred, gt)?;
        Ok(pred.to_vec())
    }
}

/// Per-frame ADD-S (metres): mean over model points of the distance from the point under the
/// predicted pose to the closest model point under the true pose. `model (N,3)` object frame.
pub fn add_s(pred: &[Rigid], gt: &[Rigid], model: &[P3], align: bool) -> Result<Vec<f64>> {
    check_points("model_points", model)?;
    let pred = maybe_align(pred, gt, align)?;
    // |R x_i + t − (R* x_j + t*)| = |R*ᵀ(R x_i + t − t*) − x_j|: one tree on the model serves
    // every frame. The model is walked in space-filling-curve order: consecutive queries then
    // land in the same tree leaves.
    let index = PointIndex::new("model_points", model)?;
    let ordered: Vec<P3> = spatial_order(model)
        .iter()
        .map(|&i| model[i as usize])
        .collect();
    let n = model.len() as f64;
    let per_frame = |f: usize| {
        let rel = gt[f].inverse().compose(&pred[f]);
        ordered
            .iter()
            .map(|x| index.nearest(&rel.apply(x)).1)
            .sum::<f64>()
            / n
    };
    // Parallel over frames when there are several, over points when there are few frames.
    if pred.len() >= 2 * parallel::num_threads() {
        Ok(parallel::map_range(pred.len(), 1, per_frame))
    } else {
        Ok((0..pred.len())
            .map(|f| {
                let rel = gt[f].inverse().compose(&pred[f]);
                let q: Vec<P3> = ordered.iter().map(|x| rel.apply(x)).collect();
                index.nearest_many(&q).1.iter().sum::<f64>() / n
            })
            .collect())
    }
}

/// Per-frame ADD (metres): mean distance between corresponding model points under the two poses.
pub fn add(pred: &[Rigid], gt: &[Rigid], model: &[P3], align: bool) -> Result<Vec<f64>> {
    check_points("model_points", model)?;
    let pred = maybe_align(pred, gt, align)?;
    Ok(parallel::map_range(pred.len(), 4, |f| {
        model
            .iter()
            .map(|x| dist(&pred[f].apply(x), &gt[f].apply(x)))
            .sum::<f64>()
            / model.len() as f64
    }))
}

/// Normalised area under the success-rate curve over thresholds `τ ∈ [lo, hi]`, computed as the
/// exact integral of the step function (the limit of uniform threshold sampling).
///
/// For errors (`higher_is_better = false`) success at τ is `e ≤ τ`; `+inf` counts as a failure at
/// every threshold (an invalid frame). For scores (`true`) success is `s ≥ τ`.
pub fn auc(values: &[f64], lo: f64, hi: f64, higher_is_better: bool) -> Result<f64> {
    if values.is_empty() {
        return Err(invalid("errors", "is empty"));
    }
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return Err(invalid(
            "max_threshold",
            format!("the threshold range [{lo}, {hi}] is empty or not finite"),
        ));
    }
    if let Some(i) = values.iter().position(|v| v.is_nan()) {
        return Err(invalid("errors", format!("value {i} is NaN")));
    }
    // Sum distances above `lo` either way, so a perfect run of errors gives exactly 1.
    let span = hi - lo;
    let above_lo = values.iter().map(|&v| v.clamp(lo, hi) - lo).sum::<f64>();
    let frac = above_lo / (values.len() as f64 * span);
    Ok(if higher_is_better { frac } else { 1.0 - frac })
}

/// Per-frame VSD score (App. B): among pixels where the mesh rendered under the aligned
/// prediction is visible, the observed mask is set and the observed depth is valid (> 0), the
/// fraction whose rendered depth is within `delta` metres of the observed one (0 when there is
/// no such pixel). Poses are object-to-camera; `depth`/`masks` are `(L·H·W)` frame-major.
#[allow(clippy::too_many_arguments)]
pub fn vsd(
    pred: &[Rigid],
    gt: &[Rigid],
    vertices: &[P3],
    faces: &[[i64; 3]],
    depth: &[f64],
    masks: &[bool],
    k: &Matrix3<f64>,
    height: usize,
    width: usize,
    delta: f64,
    align: bool,
) -> Result<Vec<f64>> {
    if !(delta > 0.0) || !delta.is_finite() {
        return Err(invalid(
            "delta",
            format!("must be positive and finite, got {delta}"),
        ));
    }
    let pred = maybe_align(pred, gt, align)?;
    check_stack("depth", depth.len(), pred.len(), height, width)?;
    check_stack("masks", masks.len(), pred.len(), height, width)?;
    if let Some(i) = depth.iter().position(|d| d.is_nan() || *d < 0.0) {
        return Err(invalid(
            "depth",
            format!(
                "value at flat index {i} is {} (depth must be ≥ 0, 0 = invalid)",
                depth[i]
            ),
        ));
    }
    let mesh = RasterMesh::new(vertices, faces)?;
    let hw = height * width;
    Ok(parallel::map_range(pred.len(), 1, |f| {
        let r = mesh.render_sequential(&pred[f], k, height, width);
        let (d, m) = (&depth[f * hw..(f + 1) * hw], &masks[f * hw..(f + 1) * hw]);
        let mut visible = 0usize;
        let mut good = 0usize;
        for i in 0..hw {
            if r.mask[i] && m[i] && d[i] > 0.0 && d[i].is_finite() {
                visible += 1;
                if (r.depth[i] - d[i]).abs() < delta {
                    good += 1;
                }
            }
        }
        if visible == 0 {
            0.0
        } else {
            good as f64 / visible as f64
        }
    }))
}

/// IoU of two masks; 1 when both are empty (they agree that nothing is there).
pub fn iou(a: &[bool], b: &[bool]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (x, y) in a.iter().zip(b) {
        inter += (*x && *y) as usize;
        union += (*x || *y) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Per-frame IoU of two `(L·H·W)` mask stacks.
pub fn mask_iou(
    pred: &[bool],
    gt: &[bool],
    frames: usize,
    height: usize,
    width: usize,
) -> Result<Vec<f64>> {
    check_stack("mask_pred", pred.len(), frames, height, width)?;
    check_stack("mask_gt", gt.len(), frames, height, width)?;
    let hw = height * width;
    Ok(parallel::map_range(frames, 4, |f| {
        iou(&pred[f * hw..(f + 1) * hw], &gt[f * hw..(f + 1) * hw])
    }))
}

/// Per-frame outcome of the failure-rate metric.
#[derive(Debug, Clone)]
pub struct Failures {
    /// Fraction of frames that failed.
    pub rate: f64,
    /// IoU of the vertex-projection silhouette with the observed mask (NaN on invalid frames).
    pub iou: Vec<f64>,
    pub failed: Vec<bool>,
}

/// Failure rate (App. B, VOTS-style): a frame fails when it is invalid (`valid[i]` false, or its
/// observed mask is empty) or when the IoU of the silhouette rendered from the aligned
/// prediction (vertex projection, 1-pixel cross dilation) with the observed mask is below
/// `iou_threshold`.
#[allow(clippy::too_many_arguments)]
pub fn failure_rate(
    pred: &[Rigid],
    gt: &[Rigid],
    vertices: &[P3],
    masks: &[bool],
    valid: Option<&[bool]>,
    k: &Matrix3<f64>,
    height: usize,
    width: usize,
    iou_threshold: f64,
    align: bool,
) -> Result<Failures> {
    check_points("vertices", vertices)?;
    if !(0.0..=1.0).contains(&iou_threshold) {
        return Err(invalid(
            "iou_threshold",
            format!("must lie in [0, 1], got {iou_threshold}"),
        ));
    }
    let pred = maybe_align(pred, gt, align)?;
    check_stack("masks", masks.len(), pred.len(), height, width)?;
    if let Some(v) = valid {
        if v.len() != pred.len() {
            return Err(invalid(
                "valid",
                format!("has {} values for {} frames", v.len(), pred.len()),
            ));
        }
    }
    let hw = height * width;
    let per = parallel::map_range(pred.len(), 1, |f| {
        let m = &masks[f * hw..(f + 1) * hw];
        if valid.is_some_and(|v| !v[f]) || !m.iter().any(|&x| x) {
            return (f64::NAN, true);
        }
        let s = project_silhouette(vertices, &pred[f], k, height, width);
        let i = iou(&s, m);
        (i, i < iou_threshold)
    });
    let failed: Vec<bool> = per.iter().map(|p| p.1).collect();
    Ok(Failures {
        rate: failed.iter().filter(|&&x| x).count() as f64 / failed.len() as f64,
        iou: per.iter().map(|p| p.0).collect(),
        failed,
    })
}

/// Temporal stability (App. B): per step `i` the score
/// `½ exp(−e_trans/0.01) + ½ exp(−e_rot/0.1)` of the discrepancy between the predicted and
/// true relative motions `T_i⁻¹ T_{i+1}`. Returns `(mean, std, scores (L−1,))`.
pub fn temporal_stability(
    pred: &[Rigid],
    gt: &[Rigid],
    align: bool,
) -> Result<(f64, f64, Vec<f64>)> {
    let pred = maybe_align(pred, gt, align)?;
    if pred.len() < 2 {
        return Err(invalid(
            "T_pred",
            "needs at least 2 frames for relative motions",
        ));
    }
    let scores: Vec<f64> = (0..pred.len() - 1)
        .map(|i| {
            let dp = pred[i].inverse().compose(&pred[i + 1]);
            let dg = gt[i].inverse().compose(&gt[i + 1]);
            let e_t = (dp.t - dg.t).norm();
            let e_r = rotation_angle(&(dp.r * dg.r.transpose()));
            0.5 * (-e_t / STABILITY_TRANS_SCALE).exp() + 0.5 * (-e_r / STABILITY_ROT_SCALE).exp()
        })
        .collect();
    let n = scores.len() as f64;
    let mean = scores.iter().sum::<f64>() / n;
    let var = scores.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / n;
    Ok((mean, var.sqrt(), scores))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit, Vector3};

    fn pose(angle: f64, t: [f64; 3]) -> Rigid {
        Rigid {
            r: *Rotation3::from_axis_angle(
                &Unit::new_normalize(Vector3::new(0.2, 1.0, -0.3)),
                angle,
            )
            .matrix(),
            t: Vector3::new(t[0], t[1], t[2]),
        }
    }

    #[test]
    fn auc_matches_hand_computed_values() {
        // Errors 0, 0.05, 0.2 over [0, 0.1]: (0.1 + 0.05 + 0) / (3 · 0.1) = 0.5.
        assert!((auc(&[0.0, 0.05, 0.2], 0.0, 0.1, false).unwrap() - 0.5).abs() < 1e-12);
        assert!((auc(&[f64::INFINITY, 0.0], 0.0, 0.1, false).unwrap() - 0.5).abs() < 1e-12);
        // Scores 0.3 and 1.0 over [0.1, 0.5]: ((0.2) + 0.4) / (2 · 0.4) = 0.75.
        assert!((auc(&[0.3, 1.0], 0.1, 0.5, true).unwrap() - 0.75).abs() < 1e-12);
        assert!(auc(&[f64::NAN], 0.0, 0.1, false).is_err());
    }

    #[test]
    fn aligned_identical_motion_scores_perfectly() {
        let gt: Vec<Rigid> = (0..5)
            .map(|i| pose(0.1 * i as f64, [0.01 * i as f64, 0.0, 0.5]))
            .collect();
        // The prediction is the truth seen from another world frame.
        let offset = pose(1.0, [0.3, -0.2, 0.1]);
        let pred: Vec<Rigid> = gt.iter().map(|g| offset.compose(g)).collect();
        let model: Vec<P3> = (0..30)
            .map(|i| {
                [
                    (i as f64).sin() * 0.05,
                    (i as f64 * 0.3).cos() * 0.05,
                    i as f64 * 0.002,
                ]
            })
            .collect();
        for e in add_s(&pred, &gt, &model, true).unwrap() {
            assert!(e < 1e-12);
        }
        for e in add(&pred, &gt, &model, true).unwrap() {
            assert!(e < 1e-12);
        }
        let (mean, std, _) = temporal_stability(&pred, &gt, true).unwrap();
        assert!((mean - 1.0).abs() < 1e-9 && std < 1e-9);
    }
}
