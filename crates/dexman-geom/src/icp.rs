//! Point-to-plane ICP (Chen & Medioni), with target normals given or estimated by local PCA.

use crate::error::{invalid, no_convergence, Result};
use crate::nearest::PointIndex;
use crate::parallel;
use crate::types::{check_finite, check_points, v3, Rigid, P3};
use nalgebra::{Matrix3, Matrix6, Rotation3, SymmetricEigen, Vector3, Vector6};

/// Options of `icp`.
#[derive(Debug, Clone, Copy)]
pub struct IcpOptions {
    /// Pairs farther apart than this (metres) are not correspondences.
    pub max_correspondence_distance: f64,
    pub max_iterations: usize,
    /// Stop when an update moves less than this (radians and metres).
    pub tolerance: f64,
    /// Neighbours used to estimate a target normal when none are given.
    pub normal_neighbours: usize,
}

impl Default for IcpOptions {
    fn default() -> Self {
        IcpOptions {
            max_correspondence_distance: 0.02,
            max_iterations: 50,
            tolerance: 1e-7,
            normal_neighbours: 16,
        }
    }
}

/// Result of `icp`.
#[derive(Debug, Clone, Copy)]
pub struct IcpResult {
    /// Source-to-target transform.
    pub transform: Rigid,
    /// Fraction of source points with a target point within the correspondence distance.
    pub fitness: f64,
    /// RMS point-to-point distance (metres) over those correspondences.
    pub rmse: f64,
    pub iterations: usize,
    /// Whether the last update fell below the tolerance (rather than running out of iterations).
    pub converged: bool,
}

/// Unit normals of `points` by PCA over each point's `k` nearest neighbours; a point whose
/// neighbourhood is a line or a point gets a zero normal (and is then left out of the fit).
pub fn estimate_normals(points: &[P3], index: &PointIndex, k: usize) -> Vec<P3> {
    let k = k.min(points.len());
    parallel::map_range(points.len(), 512, |i| {
        let nn = index.nearest_k(&points[i], k);
        if nn.len() < 3 {
            return [0.0; 3];
        }
        let c = nn
            .iter()
            .fold(Vector3::zeros(), |a, (j, _)| a + v3(&points[*j]))
            / nn.len() as f64;
        let mut s = Matrix3::zeros();
        for (j, _) in &nn {
            let a = v3(&points[*j]) - c;
            s += a * a.transpose();
        }
        let eig = SymmetricEigen::new(s);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        if !eig.eigenvalues.iter().all(|v| v.is_finite())
            || !(eig.eigenvalues[order[2]] > 0.0)
            || eig.eigenvalues[order[1]] <= 1e-12 * eig.eigenvalues[order[2]]
        {
            return [0.0; 3];
        }
        let n = eig.eigenvectors.column(order[0]);
        [n[0], n[1], n[2]]
    })
}

struct Normal {
    jtj: Matrix6<f64>,
    jtr: Vector6<f64>,
    /// Correspondences within the distance, and those of them with a usable target normal.
    count: usize,
    usable: usize,
    sq: f64,
}

impl Normal {
    fn zero() -> Self {
        Normal {
            jtj: Matrix6::zeros(),
            jtr: Vector6::zeros(),
            count: 0,
            usable: 0,
            sq: 0.0,
        }
    }

    fn add(self, b: Normal) -> Normal {
        Normal {
            jtj: self.jtj + b.jtj,
            jtr: self.jtr + b.jtr,
            count: self.count + b.count,
            usable: self.usable + b.usable,
            sq: self.sq + b.sq,
        }
    }
}

/// Aligns `source (N,3)` to `target (M,3)` from `init` (source-to-target) by point-to-plane ICP.
///
/// `target_normals (M,3)` are used when given (normalised here); otherwise estimated. Fails when
/// no source point has a target point within the correspondence distance.
pub fn icp(
    source: &[P3],
    target: &[P3],
    init: &Rigid,
    target_normals: Option<&[P3]>,
    options: &IcpOptions,
) -> Result<IcpResult> {
    check_points("source", source)?;
    check_points("target", target)?;
    let max_d = options.max_correspondence_distance;
    if !(max_d > 0.0) || !max_d.is_finite() {
        return Err(invalid(
            "max_correspondence_distance",
            format!("must be positive and finite, got {max_d}"),
        ));
    }
    if !(options.tolerance >= 0.0) {
        return Err(invalid(
            "tolerance",
            format!("must be non-negative, got {}", options.tolerance),
        ));
    }
    if options.normal_neighbours < 3 {
        return Err(invalid(
            "normal_neighbours",
            format!("must be at least 3, got {}", options.normal_neighbours),
        ));
    }
    let index = PointIndex::new("target", target)?;
    let normals: Vec<P3> = match target_normals {
        Some(n) => {
            if n.len() != target.len() {
                return Err(invalid(
                    "target_normals",
                    format!("has {} rows for {} target points", n.len(), target.len()),
                ));
            }
            check_finite("target_normals", n.as_flattened())?;
            n.iter()
                .map(|v| {
                    let l = v3(v).norm();
                    if l > 0.0 {
                        [v[0] / l, v[1] / l, v[2] / l]
                    } else {
                        [0.0; 3]
                    }
                })
                .collect()
        }
        None => estimate_normals(target, &index, options.normal_neighbours),
    };
    let chunk = 1024;
    let chunks = source.len().div_ceil(chunk);
    // The rotation is linearised about `c`, the centroid of the moved source: linearising
    // about the origin instead couples rotation and translation and stalls far from it.
    let accumulate = |t: &Rigid, c: &Vector3<f64>| -> Normal {
        let parts = parallel::map_range(chunks, 1, |k| {
            let mut acc = Normal::zero();
            for p in &source[k * chunk..((k + 1) * chunk).min(source.len())] {
                let tp = t.apply(p);
                let (j, d) = index.nearest(&tp);
                if d > max_d {
                    continue;
                }
                acc.count += 1;
                acc.sq += d * d;
                let n = v3(&normals[j]);
                if n == Vector3::zeros() {
                    continue;
                }
                acc.usable += 1;
                let tpv = v3(&tp);
                let r = n.dot(&(tpv - v3(&target[j])));
                let a = (tpv - c).cross(&n);
                let jrow = Vector6::new(a[0], a[1], a[2], n[0], n[1], n[2]);
                acc.jtj += jrow * jrow.transpose();
                acc.jtr += jrow * r;
            }
            acc
        });
        parts.into_iter().fold(Normal::zero(), Normal::add)
    };
    let centroid = |t: &Rigid| {
        source
            .iter()
            .fold(Vector3::zeros(), |a, p| a + v3(&t.apply(p)))
            / source.len() as f64
    };
    let mut t = *init;
    let mut converged = false;
    let mut iterations = 0;
    for _ in 0..options.max_iterations {
        let c = centroid(&t);
        let acc = accumulate(&t, &c);
        if acc.count == 0 {
            return Err(no_convergence(
                "icp",
                format!("no source point has a target point within max_correspondence_distance = {max_d} m; check init"),
            ));
        }
        if acc.usable == 0 {
            return Err(no_convergence(
                "icp",
                "no correspondence has a usable target normal (given as zero, or the target is a line or a point)",
            ));
        }
        iterations += 1;
        // Directions the correspondences do not constrain (sliding along a plane) are damped
        // to stay put rather than left singular.
        let damping = 1e-9 * acc.jtj.trace().max(1e-300);
        let lhs = acc.jtj + Matrix6::identity() * damping;
        let Some(x) = lhs.cholesky().map(|c| c.solve(&(-acc.jtr))) else {
            break;
        };
        let w = Vector3::new(x[0], x[1], x[2]);
        let dt = Vector3::new(x[3], x[4], x[5]);
        let dr = *Rotation3::new(w).matrix();
        t = Rigid {
            r: dr * t.r,
            t: dr * (t.t - c) + c + dt,
        };
        // Re-orthonormalise against drift over many small updates.
        t.r = Rotation3::from_matrix(&t.r).into_inner();
        if w.norm() < options.tolerance && dt.norm() < options.tolerance {
            converged = true;
            break;
        }
    }
    let acc = accumulate(&t, &centroid(&t));
    if acc.count == 0 {
        return Err(no_convergence(
            "icp",
            "the final transform has no correspondences",
        ));
    }
    Ok(IcpResult {
        transform: t,
        fitness: acc.count as f64 / source.len() as f64,
        rmse: (acc.sq / acc.count as f64).sqrt(),
        iterations,
        converged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Unit;

    fn sphere(n: usize) -> Vec<P3> {
        // Fibonacci sphere of radius 0.1 m, stretched so the shape has no rotational symmetry.
        let g = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - y * y).sqrt();
                let th = g * i as f64;
                [0.1 * r * th.cos(), 0.06 * y, 0.03 * r * th.sin()]
            })
            .collect()
    }

    #[test]
    fn converges_from_a_nearby_pose() {
        let target = sphere(3000);
        let truth = Rigid {
            r: *Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 2.0, 0.5)), 0.15)
                .matrix(),
            t: Vector3::new(0.01, -0.005, 0.008),
        };
        // source = truth⁻¹(target): ICP must find `truth`.
        let inv = truth.inverse();
        let source: Vec<P3> = target.iter().map(|p| inv.apply(p)).collect();
        let res = icp(
            &source,
            &target,
            &Rigid::identity(),
            None,
            &IcpOptions {
                max_correspondence_distance: 0.05,
                ..Default::default()
            },
        )
        .unwrap();
        assert!((res.transform.r - truth.r).abs().max() < 1e-6, "{:?}", res);
        assert!((res.transform.t - truth.t).abs().max() < 1e-6);
        assert!(res.fitness > 0.999 && res.rmse < 1e-6);
    }

    #[test]
    fn no_correspondences_is_an_error() {
        let target = sphere(100);
        let far: Vec<P3> = target.iter().map(|p| [p[0] + 10.0, p[1], p[2]]).collect();
        assert!(matches!(
            icp(
                &far,
                &target,
                &Rigid::identity(),
                None,
                &IcpOptions::default()
            ),
            Err(crate::GeomError::NoConvergence { .. })
        ));
    }
}
