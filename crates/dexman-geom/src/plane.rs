//! Plane fitting: least squares by SVD of the centred points, and a RANSAC variant.
//!
//! A plane is `n · x + d = 0` with `|n| = 1`. The sign is chosen so that the origin lies on
//! the positive side (`d ≥ 0`): in a camera frame, the normal of a table points towards the
//! camera, which is the "up" the scene alignment needs.

use crate::error::{degenerate, invalid, Result};
use crate::types::{check_points, ransac_iterations, v3, P3};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

/// Ratio of the middle to the largest eigenvalue of the scatter below which the points are
/// taken to lie on a line.
const LINE_RATIO: f64 = 1e-12;

/// A fitted plane `n · x + d = 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: [f64; 3],
    pub offset: f64,
}

impl Plane {
    /// Signed distance of `p` to the plane, metres (positive on the origin's side).
    #[inline]
    pub fn signed_distance(&self, p: &P3) -> f64 {
        self.normal[0] * p[0] + self.normal[1] * p[1] + self.normal[2] * p[2] + self.offset
    }
}

fn orient(n: Vector3<f64>, c: Vector3<f64>) -> Plane {
    let mut n = n.normalize();
    let mut d = -n.dot(&c);
    if d < 0.0 {
        n = -n;
        d = -d;
    }
    Plane {
        normal: [n[0], n[1], n[2]],
        offset: d,
    }
}

/// Least-squares plane of `points (N,3)`, `N ≥ 3` and not all on one line.
pub fn fit_plane(points: &[P3]) -> Result<Plane> {
    check_points("points", points)?;
    fit_plane_unchecked(points)
}

fn fit_plane_unchecked(points: &[P3]) -> Result<Plane> {
    if points.len() < 3 {
        return Err(degenerate(
            "points",
            format!("{} points; at least 3 are needed", points.len()),
        ));
    }
    let n = points.len() as f64;
    let c = points.iter().fold(Vector3::zeros(), |acc, p| acc + v3(p)) / n;
    let mut s = Matrix3::zeros();
    for p in points {
        let a = v3(p) - c;
        s += a * a.transpose();
    }
    if !s.iter().all(|v| v.is_finite()) {
        return Err(invalid(
            "points",
            "coordinates too large: their scatter overflows",
        ));
    }
    let eig = SymmetricEigen::new(s);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let (small, mid, large) = (order[0], order[1], order[2]);
    if !(eig.eigenvalues[large] > 0.0)
        || eig.eigenvalues[mid] <= LINE_RATIO * eig.eigenvalues[large]
    {
        return Err(degenerate(
            "points",
            "points are collinear or coincident; the plane is not determined",
        ));
    }
    Ok(orient(eig.eigenvectors.column(small).into_owned(), c))
}

/// Options of `fit_plane_ransac`.
#[derive(Debug, Clone, Copy)]
pub struct PlaneRansacOptions {
    /// A point is an inlier when its distance to the plane is at most this (metres).
    pub threshold: f64,
    pub max_iterations: usize,
    pub confidence: f64,
    pub seed: u64,
}

impl Default for PlaneRansacOptions {
    fn default() -> Self {
        PlaneRansacOptions {
            threshold: 0.01,
            max_iterations: 1000,
            confidence: 0.999,
            seed: 0,
        }
    }
}

/// RANSAC plane: 3-point hypotheses scored by inlier count, then a least-squares refit on the
/// inliers. Returns the plane and the inlier mask `(N,)`. Deterministic for a seed.
pub fn fit_plane_ransac(points: &[P3], options: &PlaneRansacOptions) -> Result<(Plane, Vec<bool>)> {
    check_points("points", points)?;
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
    let n = points.len();
    if n < 3 {
        return Err(degenerate(
            "points",
            format!("{n} points; at least 3 are needed"),
        ));
    }
    let mut rng = Pcg64Mcg::seed_from_u64(options.seed);
    let mut best: Option<(Plane, usize)> = None;
    let mut needed = options.max_iterations;
    let mut it = 0;
    while it < needed.min(options.max_iterations) {
        it += 1;
        let idx = sample(&mut rng, n, 3);
        let (a, b, c) = (
            v3(&points[idx.index(0)]),
            v3(&points[idx.index(1)]),
            v3(&points[idx.index(2)]),
        );
        let nrm = (b - a).cross(&(c - a));
        let scale = (b - a).norm_squared().max((c - a).norm_squared());
        if nrm.norm() <= 1e-12 * scale || scale == 0.0 {
            continue;
        }
        let plane = orient(nrm, a);
        if !(plane.offset.is_finite() && plane.normal.iter().all(|v| v.is_finite())) {
            continue;
        }
        let count = points
            .iter()
            .filter(|p| plane.signed_distance(p).abs() <= options.threshold)
            .count();
        if best.as_ref().is_none_or(|(_, c)| count > *c) {
            best = Some((plane, count));
            needed = ransac_iterations(
                count as f64 / n as f64,
                3,
                options.confidence,
                options.max_iterations,
            );
        }
    }
    if best.as_ref().is_some_and(|(_, c)| *c < 3) {
        best = None;
    }
    let Some((plane, _)) = best else {
        return Err(degenerate(
            "points",
            "points are collinear or coincident; the plane is not determined",
        ));
    };
    let mask: Vec<bool> = points
        .iter()
        .map(|p| plane.signed_distance(p).abs() <= options.threshold)
        .collect();
    let inliers: Vec<P3> = points
        .iter()
        .zip(&mask)
        .filter(|(_, &m)| m)
        .map(|(p, _)| *p)
        .collect();
    let refit = fit_plane_unchecked(&inliers).unwrap_or(plane);
    let mask = points
        .iter()
        .map(|p| refit.signed_distance(p).abs() <= options.threshold)
        .collect();
    Ok((refit, mask))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_a_tilted_plane_with_outliers() {
        let n = Vector3::new(0.2, -0.3, 1.0).normalize();
        let u = n.cross(&Vector3::x()).normalize();
        let v = n.cross(&u);
        let c = Vector3::new(0.1, 0.2, 1.5);
        let mut pts: Vec<P3> = (0..400)
            .map(|i| {
                let (a, b) = (
                    ((i * 37) % 101) as f64 / 100.0 - 0.5,
                    ((i * 53) % 97) as f64 / 96.0 - 0.5,
                );
                let p = c + a * u + b * v;
                [p[0], p[1], p[2]]
            })
            .collect();
        let plane = fit_plane(&pts).unwrap();
        let est = Vector3::from(plane.normal);
        assert!(est.dot(&n).abs() > 1.0 - 1e-12);
        assert!(plane.offset >= 0.0);
        for i in 0..100 {
            pts.push([i as f64 * 0.01, 0.5, 0.3]);
        }
        let (plane, mask) = fit_plane_ransac(
            &pts,
            &PlaneRansacOptions {
                threshold: 1e-6,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(Vector3::from(plane.normal).dot(&n).abs() > 1.0 - 1e-12);
        assert_eq!(mask.iter().filter(|&&m| m).count(), 400);
    }

    #[test]
    fn collinear_is_degenerate() {
        let pts: Vec<P3> = (0..10).map(|i| [i as f64, 2.0 * i as f64, 0.0]).collect();
        assert!(matches!(
            fit_plane(&pts),
            Err(crate::GeomError::Degenerate { .. })
        ));
    }
}
