//! Volumetric fusion of masked depth maps: a truncated signed distance field (TSDF, Curless
//! and Levoy 1996) over a regular voxel grid, plus free-space counts that carve away what the
//! camera saw through, so that a caller can close the sides it never saw.
//!
//! Every pixel carries a label: [`BACKGROUND`] (seen, not the object), [`OBJECT`] (the
//! object's mask) or [`OCCLUDER`] (something in front that may hide the object, such as a
//! hand). Per voxel and frame, with `z` the voxel's depth along the camera axis and `d` the
//! depth map at its pixel (0 where missing):
//!
//! * object pixel, `d > 0`, `d − z ≥ −trunc`: the TSDF takes `min(1, (d − z) / trunc)` with
//!   weight 1 (further behind the surface nothing is known);
//! * background pixel: the voxel is free when `d = 0` (the ray leaves the object's silhouette)
//!   or `z < d − trunc` (it lies in front of what the camera saw there);
//! * occluder pixel: free when `z < d − trunc`, else unknown.

use crate::error::{invalid, Result};
use crate::parallel;
use crate::types::{check_finite, check_intrinsics, Rigid, P3};
use nalgebra::Vector3;

/// Pixel label: seen, and not the object.
pub const BACKGROUND: u8 = 0;
/// Pixel label: the object.
pub const OBJECT: u8 = 1;
/// Pixel label: something that may hide the object (a hand, an unknown region).
pub const OCCLUDER: u8 = 2;

/// A regular grid: voxel `(i, j, k)` has its centre at `origin + voxel · (i, j, k)`, in the
/// volume's frame, metres; voxels are stored with `k` fastest (index `(i·ny + j)·nz + k`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    pub origin: P3,
    pub voxel: f64,
    pub dims: [usize; 3],
}

impl Grid {
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn check(&self) -> Result<()> {
        check_finite("origin", &self.origin)?;
        if !(self.voxel > 0.0 && self.voxel.is_finite()) {
            return Err(invalid(
                "voxel",
                format!("must be positive, got {}", self.voxel),
            ));
        }
        if self.dims.contains(&0) || self.len() > 1 << 28 {
            return Err(invalid(
                "dims",
                format!("need 1 to 2^28 voxels in all, got {:?}", self.dims),
            ));
        }
        Ok(())
    }
}

/// The fused volume, one value per voxel of the [`Grid`].
#[derive(Debug, Clone, PartialEq)]
pub struct Fusion {
    /// Weighted mean truncated distance in `[−1, 1]` (units of `trunc`, positive in front of
    /// the surface); 1 where `weight` is 0.
    pub tsdf: Vec<f32>,
    /// Number of frames that observed the voxel near or in front of the object's surface.
    pub weight: Vec<f32>,
    /// Number of frames that saw through the voxel (free space).
    pub free: Vec<u32>,
}

/// Fuses `n` frames of `depth (n·H·W)` metres and `labels (n·H·W)` (see the module docs),
/// seen by a pinhole `k` (row-major 3×3) from `t_cam_vol` (row-major 4×4 volume-to-camera
/// transforms, one per frame), into `grid`, with the truncation `trunc` metres. Voxels are
/// processed in parallel over the grid's `i` slabs.
#[allow(clippy::too_many_arguments)]
pub fn fuse(
    grid: &Grid,
    depth: &[f64],
    labels: &[u8],
    t_cam_vol: &[[f64; 16]],
    k: &[f64; 9],
    height: usize,
    width: usize,
    trunc: f64,
) -> Result<Fusion> {
    grid.check()?;
    let k = check_intrinsics("K", k)?;
    let poses = Rigid::batch_from_row_major("T_cam_vol", t_cam_vol)?;
    let hw = height * width;
    if hw == 0 {
        return Err(invalid("depth", "frames have no pixels"));
    }
    let n = poses.len();
    if depth.len() != n * hw {
        return Err(invalid(
            "depth",
            format!(
                "expected {n} frames of {height}×{width}, got {} values",
                depth.len()
            ),
        ));
    }
    if labels.len() != depth.len() {
        return Err(invalid("labels", "must have the depth maps' shape"));
    }
    if let Some(i) = labels.iter().position(|&l| l > OCCLUDER) {
        return Err(invalid(
            "labels",
            format!(
                "are 0 (background), 1 (object) or 2 (occluder); got {} at flat index {i}",
                labels[i]
            ),
        ));
    }
    if !(trunc > 0.0 && trunc.is_finite()) {
        return Err(invalid("trunc", format!("must be positive, got {trunc}")));
    }
    let (fx, fy, s, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 1)], k[(0, 2)], k[(1, 2)]);
    let [nx, ny, nz] = grid.dims;
    let slab = ny * nz;
    let slabs = parallel::map_range(nx, 1, |i| {
        let mut tsdf = vec![0f32; slab];
        let mut weight = vec![0f32; slab];
        let mut free = vec![0u32; slab];
        for (f, pose) in poses.iter().enumerate() {
            let d_f = &depth[f * hw..(f + 1) * hw];
            let l_f = &labels[f * hw..(f + 1) * hw];
            for j in 0..ny {
                for kk in 0..nz {
                    let p = Vector3::new(
                        grid.origin[0] + grid.voxel * i as f64,
                        grid.origin[1] + grid.voxel * j as f64,
                        grid.origin[2] + grid.voxel * kk as f64,
                    );
                    let c = pose.r * p + pose.t;
                    if c.z <= 1e-6 {
                        continue;
                    }
                    let u = (fx * c.x + s * c.y) / c.z + cx;
                    let v = fy * c.y / c.z + cy;
                    let (ur, vr) = (u.round(), v.round());
                    if ur < 0.0 || vr < 0.0 || ur >= width as f64 || vr >= height as f64 {
                        continue;
                    }
                    let px = vr as usize * width + ur as usize;
                    let d = d_f[px];
                    let d = if d.is_finite() && d > 0.0 { d } else { 0.0 };
                    let idx = j * nz + kk;
                    match l_f[px] {
                        OBJECT if d > 0.0 => {
                            let sdf = d - c.z;
                            if sdf >= -trunc {
                                let val = (sdf / trunc).min(1.0) as f32;
                                tsdf[idx] += val;
                                weight[idx] += 1.0;
                            }
                        }
                        BACKGROUND if d == 0.0 || c.z < d - trunc => free[idx] += 1,
                        OCCLUDER if d > 0.0 && c.z < d - trunc => free[idx] += 1,
                        _ => {}
                    }
                }
            }
        }
        for (t, w) in tsdf.iter_mut().zip(&weight) {
            *t = if *w > 0.0 { *t / *w } else { 1.0 };
        }
        (tsdf, weight, free)
    });
    let mut out = Fusion {
        tsdf: Vec::with_capacity(grid.len()),
        weight: Vec::with_capacity(grid.len()),
        free: Vec::with_capacity(grid.len()),
    };
    for (t, w, fr) in slabs {
        out.tsdf.extend(t);
        out.weight.extend(w);
        out.free.extend(fr);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    /// A sphere of radius `r` at `centre` (camera frame) seen by `k`: its depth map and labels.
    fn sphere_view(
        centre: Vector3<f64>,
        r: f64,
        k: &Matrix3<f64>,
        h: usize,
        w: usize,
    ) -> (Vec<f64>, Vec<u8>) {
        let mut depth = vec![0.0; h * w];
        let mut labels = vec![BACKGROUND; h * w];
        for v in 0..h {
            for u in 0..w {
                let dir = Vector3::new(
                    (u as f64 - k[(0, 2)]) / k[(0, 0)],
                    (v as f64 - k[(1, 2)]) / k[(1, 1)],
                    1.0,
                );
                // |t·dir − c|² = r²
                let a = dir.dot(&dir);
                let b = -2.0 * dir.dot(&centre);
                let cc = centre.dot(&centre) - r * r;
                let disc = b * b - 4.0 * a * cc;
                if disc >= 0.0 {
                    let t = (-b - disc.sqrt()) / (2.0 * a);
                    depth[v * w + u] = t; // z of the hit, since dir.z = 1
                    labels[v * w + u] = OBJECT;
                }
            }
        }
        (depth, labels)
    }

    fn row_major(r: &Rigid) -> [f64; 16] {
        r.to_row_major()
    }

    fn k9(k: &Matrix3<f64>) -> [f64; 9] {
        let mut out = [0.0; 9];
        for r in 0..3 {
            for c in 0..3 {
                out[3 * r + c] = k[(r, c)];
            }
        }
        out
    }

    #[test]
    fn the_zero_crossing_lies_on_the_seen_surface_and_free_space_is_carved() {
        let (h, w) = (60, 80);
        let k = Matrix3::new(80.0, 0.0, 39.5, 0.0, 80.0, 29.5, 0.0, 0.0, 1.0);
        let centre = Vector3::new(0.0, 0.0, 0.5);
        let r = 0.05;
        let (depth, labels) = sphere_view(centre, r, &k, h, w);
        // The volume frame is centred on the sphere.
        let pose = Rigid {
            r: Matrix3::identity(),
            t: centre,
        };
        let grid = Grid {
            origin: [-0.08, -0.08, -0.08],
            voxel: 0.004,
            dims: [41, 41, 41],
        };
        let fz = fuse(
            &grid,
            &depth,
            &labels,
            &[row_major(&pose)],
            &k9(&k),
            h,
            w,
            0.01,
        )
        .unwrap();
        let at = |i: usize, j: usize, kk: usize| (i * 41 + j) * 41 + kk;
        // Along the optical axis towards the camera (−z in the volume frame): the surface
        // point is at −r, i.e. voxel k = (−0.05 + 0.08) / 0.004 = 7.5.
        let (i, j) = (20, 20);
        assert!(fz.tsdf[at(i, j, 5)] > 0.0 && fz.tsdf[at(i, j, 9)] < 0.0);
        assert_eq!(
            fz.weight[at(i, j, 20)],
            0.0,
            "the centre is behind the truncation band"
        );
        // A voxel beside the sphere in its plane projects off the silhouette: carved.
        assert_eq!(fz.free[at(0, 20, 20)], 1);
        assert_eq!(fz.free[at(i, j, 20)], 0);
    }

    #[test]
    fn threads_do_not_change_the_result_and_bad_input_is_named() {
        let (h, w) = (30, 40);
        let k = Matrix3::new(40.0, 0.0, 19.5, 0.0, 40.0, 14.5, 0.0, 0.0, 1.0);
        let (depth, labels) = sphere_view(Vector3::new(0.0, 0.0, 0.4), 0.05, &k, h, w);
        let pose = Rigid {
            r: Matrix3::identity(),
            t: Vector3::new(0.0, 0.0, 0.4),
        };
        let grid = Grid {
            origin: [-0.06; 3],
            voxel: 0.006,
            dims: [21, 21, 21],
        };
        let t = [row_major(&pose)];
        let run = |labels: &[u8], depth: &[f64], trunc: f64| {
            fuse(&grid, depth, labels, &t, &k9(&k), h, w, trunc)
        };
        parallel::set_num_threads(Some(1));
        let a = run(&labels, &depth, 0.01).unwrap();
        parallel::set_num_threads(Some(2));
        let b = run(&labels, &depth, 0.01).unwrap();
        parallel::set_num_threads(None);
        assert_eq!(a, b);
        assert!(run(&vec![7u8; labels.len()], &depth, 0.01).is_err());
        assert!(run(&labels[1..], &depth[1..], 0.01).is_err());
        assert!(run(&labels, &depth, 0.0).is_err());
    }
}
