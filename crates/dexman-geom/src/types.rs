//! Shared representations: points as `[f64; 3]`, rigid transforms, and input validation.

use crate::error::{degenerate, invalid, Result};
use nalgebra::{Matrix3, Matrix4, Vector3};

/// A point or vector in 3-D, metres.
pub type P3 = [f64; 3];

/// Tolerance on `RᵀR = I` and `det R = 1` when a 4×4 matrix is read as a rigid transform.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// Fails with the index of the first non-finite value of `data`.
pub fn check_finite(arg: &str, data: &[f64]) -> Result<()> {
    match data.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(invalid(
            arg,
            format!(
                "contains a non-finite value ({}) at flat index {i}",
                data[i]
            ),
        )),
    }
}

/// Fails when `points` is empty or holds a non-finite coordinate.
pub fn check_points(arg: &str, points: &[P3]) -> Result<()> {
    if points.is_empty() {
        return Err(invalid(arg, "is empty; at least one point is needed"));
    }
    check_finite(arg, points.as_flattened())
}

/// A rigid transform `x ↦ R x + t` (a 4×4 homogeneous matrix `[R t; 0 1]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
}

impl Rigid {
    pub fn identity() -> Self {
        Rigid {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    /// Reads a row-major 4×4 matrix, checking that it is a rigid transform: finite, bottom row
    /// `[0 0 0 1]`, rotation block orthonormal with determinant +1 (to `ROTATION_TOLERANCE`).
    pub fn from_row_major(arg: &str, m: &[f64; 16]) -> Result<Self> {
        check_finite(arg, m)?;
        let bottom = [m[12], m[13], m[14], m[15]];
        if bottom[0].abs() > 1e-9
            || bottom[1].abs() > 1e-9
            || bottom[2].abs() > 1e-9
            || (bottom[3] - 1.0).abs() > 1e-9
        {
            return Err(invalid(
                arg,
                format!("is not a homogeneous transform: bottom row is {bottom:?}, expected [0, 0, 0, 1]"),
            ));
        }
        let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
        let err = (r.transpose() * r - Matrix3::identity()).abs().max();
        let det = r.determinant();
        if err > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
            return Err(invalid(
                arg,
                format!(
                    "rotation block is not a rotation (|RᵀR − I|max = {err:.3e}, det = {det:.6})"
                ),
            ));
        }
        Ok(Rigid {
            r,
            t: Vector3::new(m[3], m[7], m[11]),
        })
    }

    /// Reads a batch of row-major 4×4 matrices; errors name the batch index.
    pub fn batch_from_row_major(arg: &str, m: &[[f64; 16]]) -> Result<Vec<Self>> {
        m.iter()
            .enumerate()
            .map(|(i, mi)| Rigid::from_row_major(&format!("{arg}[{i}]"), mi))
            .collect()
    }

    pub fn to_row_major(&self) -> [f64; 16] {
        let (r, t) = (&self.r, &self.t);
        [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            t[0],
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            t[1],
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
            t[2],
            0.0,
            0.0,
            0.0,
            1.0,
        ]
    }

    pub fn to_matrix(&self) -> Matrix4<f64> {
        Matrix4::from_row_slice(&self.to_row_major())
    }

    #[inline]
    pub fn apply(&self, p: &P3) -> P3 {
        let q = self.r * Vector3::new(p[0], p[1], p[2]) + self.t;
        [q[0], q[1], q[2]]
    }

    /// `R⁻¹ (p − t)`: the point in the transform's source frame.
    #[inline]
    pub fn apply_inverse(&self, p: &P3) -> P3 {
        let q = self.r.tr_mul(&(Vector3::new(p[0], p[1], p[2]) - self.t));
        [q[0], q[1], q[2]]
    }

    pub fn inverse(&self) -> Self {
        let rt = self.r.transpose();
        Rigid {
            r: rt,
            t: -(rt * self.t),
        }
    }

    /// `self ∘ other`: apply `other` first.
    pub fn compose(&self, other: &Rigid) -> Self {
        Rigid {
            r: self.r * other.r,
            t: self.r * other.t + self.t,
        }
    }
}

#[inline]
pub(crate) fn v3(p: &P3) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

#[inline]
pub(crate) fn dist(a: &P3, b: &P3) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// Rotation angle of `R` in radians, `arccos((tr R − 1) / 2)` clamped to `[0, π]`.
pub fn rotation_angle(r: &Matrix3<f64>) -> f64 {
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// Checks a pinhole intrinsic matrix `K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`.
pub fn check_intrinsics(arg: &str, k: &[f64; 9]) -> Result<Matrix3<f64>> {
    check_finite(arg, k)?;
    if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || (k[8] - 1.0).abs() > 1e-12 {
        return Err(invalid(
            arg,
            "is not an intrinsic matrix: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]",
        ));
    }
    if k[0] <= 0.0 || k[4] <= 0.0 {
        return Err(invalid(
            arg,
            format!(
                "focal lengths must be positive, got fx = {}, fy = {}",
                k[0], k[4]
            ),
        ));
    }
    Ok(Matrix3::from_row_slice(k))
}

/// Largest image the kernels render, in pixels (a 16k × 16k image).
pub const MAX_PIXELS: usize = 1 << 28;

/// Checks that an image size is non-zero and at most `MAX_PIXELS`.
pub fn check_image_size(height: usize, width: usize) -> Result<()> {
    if height == 0 || width == 0 {
        return Err(invalid(
            "height/width",
            format!("image size must be positive, got {height}×{width}"),
        ));
    }
    if height.checked_mul(width).is_none_or(|p| p > MAX_PIXELS) {
        return Err(invalid(
            "height/width",
            format!("image size {height}×{width} exceeds {MAX_PIXELS} pixels"),
        ));
    }
    Ok(())
}

/// Checks triangle indices against the vertex count and returns them as `u32`.
pub fn check_faces(arg: &str, faces: &[[i64; 3]], n_vertices: usize) -> Result<Vec<[u32; 3]>> {
    if faces.is_empty() {
        return Err(degenerate(arg, "the mesh has no faces"));
    }
    if n_vertices > u32::MAX as usize {
        return Err(invalid("vertices", "more than 2³² vertices"));
    }
    faces
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let mut out = [0u32; 3];
            for (k, &idx) in f.iter().enumerate() {
                if idx < 0 || idx as usize >= n_vertices {
                    return Err(invalid(
                        arg,
                        format!("face {i} refers to vertex {idx}, outside [0, {n_vertices})"),
                    ));
                }
                out[k] = idx as u32;
            }
            Ok(out)
        })
        .collect()
}

/// Samples RANSAC needs so that one of them is outlier-free with probability `confidence`,
/// when a fraction `inlier_ratio` of the data are inliers and a sample has `sample_size`
/// points; capped at `max_iterations`. Stays exact for tiny ratios (`ln_1p`), where
/// `ln(1 − p)` would round to zero.
pub fn ransac_iterations(
    inlier_ratio: f64,
    sample_size: i32,
    confidence: f64,
    max_iterations: usize,
) -> usize {
    let p_good = inlier_ratio.powi(sample_size);
    if p_good >= 1.0 {
        return 0;
    }
    let n = (1.0 - confidence).ln() / (-p_good).ln_1p();
    if n.is_finite() && n >= 0.0 {
        (n.ceil() as usize).min(max_iterations)
    } else {
        max_iterations
    }
}
