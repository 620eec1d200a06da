//! Depth alignment of DexMan Appendix A.1–A.2: the per-object affine map between overlapping
//! depth chunks, unprojection, and the hand-width global scale.

use crate::error::{degenerate, invalid, Result};
use crate::types::{check_points, P3};
use nalgebra::Matrix3;

#[inline]
fn usable(d: f64) -> bool {
    d.is_finite() && d > 0.0
}

/// `(α, β)` minimising `Σ (α d_src + β − d_dst)²` over pixels where `mask` is set (all pixels
/// when `None`) and both depths are finite and positive (0 marks a missing depth).
pub fn affine_align(src: &[f64], dst: &[f64], mask: Option<&[bool]>) -> Result<(f64, f64)> {
    if src.len() != dst.len() {
        return Err(invalid(
            "d_dst",
            format!("has {} pixels but d_src has {}", dst.len(), src.len()),
        ));
    }
    if let Some(m) = mask {
        if m.len() != src.len() {
            return Err(invalid(
                "mask",
                format!(
                    "has {} pixels but the depth maps have {}",
                    m.len(),
                    src.len()
                ),
            ));
        }
    }
    let usable_at = |i: usize| mask.is_none_or(|m| m[i]) && usable(src[i]) && usable(dst[i]);
    // Two passes (means, then centred moments): one-pass sums lose the spread when the depths
    // sit far from zero relative to it.
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for i in (0..src.len()).filter(|&i| usable_at(i)) {
        n += 1.0;
        sx += src[i];
        sy += dst[i];
    }
    if n < 2.0 {
        return Err(degenerate(
            "mask",
            format!("{n} usable pixels; at least 2 with valid depth in both maps are needed"),
        ));
    }
    let (mx, my) = (sx / n, sy / n);
    let (mut var, mut cov) = (0.0, 0.0);
    for i in (0..src.len()).filter(|&i| usable_at(i)) {
        var += (src[i] - mx) * (src[i] - mx);
        cov += (src[i] - mx) * (dst[i] - my);
    }
    if !(var > 1e-24 * n * mx * mx) || !var.is_finite() {
        return Err(degenerate(
            "d_src",
            "depth is constant over the mask; the scale is not determined",
        ));
    }
    let alpha = cov / var;
    Ok((alpha, my - alpha * mx))
}

/// Camera-frame points `(M,3)` of the pixels of `depth (H·W)` where `mask` is set and the depth
/// is finite and positive, in row-major pixel order.
pub fn unproject(
    depth: &[f64],
    mask: Option<&[bool]>,
    k: &Matrix3<f64>,
    height: usize,
    width: usize,
) -> Result<Vec<P3>> {
    if depth.len() != height * width {
        return Err(invalid(
            "depth",
            format!("expected {height}×{width} values, got {}", depth.len()),
        ));
    }
    if let Some(m) = mask {
        if m.len() != depth.len() {
            return Err(invalid("mask", "must have the depth map's shape"));
        }
    }
    let (fx, fy, s, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 1)], k[(0, 2)], k[(1, 2)]);
    let mut out = Vec::new();
    for v in 0..height {
        for u in 0..width {
            let i = v * width + u;
            let z = depth[i];
            if mask.is_some_and(|m| !m[i]) || !usable(z) {
                continue;
            }
            let y = (v as f64 - cy) / fy;
            let x = (u as f64 - cx - s * y) / fx;
            out.push([x * z, y * z, z]);
        }
    }
    Ok(out)
}

/// The global depth scale of App. A.2: the extent along camera `x` of the metric hand
/// (`hand_points (N,3)`, e.g. mesh vertices) over that of the hand's unprojected depth points
/// (`depth_points (M,3)`).
pub fn hand_width_scale(hand_points: &[P3], depth_points: &[P3]) -> Result<f64> {
    check_points("hand_points", hand_points)?;
    check_points("depth_points", depth_points)?;
    let extent = |p: &[P3]| {
        let (lo, hi) = p
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), q| {
                (lo.min(q[0]), hi.max(q[0]))
            });
        hi - lo
    };
    let (wm, wd) = (extent(hand_points), extent(depth_points));
    if !(wm > 0.0) {
        return Err(degenerate("hand_points", "have zero width along x"));
    }
    if !(wd > 0.0) {
        return Err(degenerate(
            "depth_points",
            "have zero width along x (is the hand mask empty or one pixel wide?)",
        ));
    }
    Ok(wm / wd)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_an_exact_affine_map() {
        let src: Vec<f64> = (0..100).map(|i| 0.5 + i as f64 * 0.01).collect();
        let dst: Vec<f64> = src.iter().map(|d| 1.7 * d + 0.2).collect();
        let (a, b) = affine_align(&src, &dst, None).unwrap();
        assert!((a - 1.7).abs() < 1e-12 && (b - 0.2).abs() < 1e-12);
        assert!(affine_align(&[1.0; 10], &[2.0; 10], None).is_err());
    }
}
