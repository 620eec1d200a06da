//! A z-buffer rasteriser for triangle meshes under a pinhole camera, and vertex-projection
//! silhouettes.
//!
//! Camera convention (OpenCV): x right, y down, z forward; a camera-frame point `X` lands at
//! pixel coordinates `(u, v) = (K X)[0..2] / X_z`, and pixel `(row v, column u)` samples the
//! image at its centre, integer coordinates `(u, v)`. Depth is the camera-frame `z` (metres),
//! interpolated perspective-correctly; 0 where no triangle covers a pixel. Triangles are
//! clipped against the near plane `z = znear`; both windings are drawn (no culling).

use crate::error::{invalid, Result};
use crate::parallel;
use crate::types::{check_faces, check_image_size, check_intrinsics, check_points, Rigid, P3};
use nalgebra::{Matrix3, Vector3};

/// Near clipping distance, metres.
pub const ZNEAR: f64 = 1e-3;

/// Rows rasterised together by one thread when a single image is split up.
const BAND: usize = 16;

/// A rendered depth image and coverage mask, row-major `(H, W)`.
#[derive(Debug, Clone)]
pub struct Rendered {
    pub depth: Vec<f64>,
    pub mask: Vec<bool>,
}

struct ScreenTri {
    /// Pixel coordinates and inverse depth of each vertex.
    u: [f64; 3],
    v: [f64; 3],
    inv_z: [f64; 3],
    vmin: f64,
    vmax: f64,
}

fn project(k: &Matrix3<f64>, p: &Vector3<f64>) -> (f64, f64) {
    let q = k * p;
    (q[0] / q[2], q[1] / q[2])
}

/// Camera-frame triangles clipped to `z ≥ ZNEAR` and projected; at most two per input.
fn screen_triangles(cam: &[Vector3<f64>], faces: &[[u32; 3]], k: &Matrix3<f64>) -> Vec<ScreenTri> {
    let mut out = Vec::with_capacity(faces.len());
    let mut emit = |poly: &[Vector3<f64>]| {
        for i in 1..poly.len().saturating_sub(1) {
            let tri = [poly[0], poly[i], poly[i + 1]];
            let mut u = [0.0; 3];
            let mut v = [0.0; 3];
            let mut inv_z = [0.0; 3];
            for (n, p) in tri.iter().enumerate() {
                let (a, b) = project(k, p);
                u[n] = a;
                v[n] = b;
                inv_z[n] = 1.0 / p[2];
            }
            out.push(ScreenTri {
                u,
                v,
                inv_z,
                vmin: v[0].min(v[1]).min(v[2]),
                vmax: v[0].max(v[1]).max(v[2]),
            });
        }
    };
    for f in faces {
        let tri = [cam[f[0] as usize], cam[f[1] as usize], cam[f[2] as usize]];
        let inside = tri.iter().filter(|p| p[2] >= ZNEAR).count();
        if inside == 3 {
            emit(&tri);
        } else if inside > 0 {
            // Sutherland–Hodgman against the near plane.
            let mut poly: Vec<Vector3<f64>> = Vec::with_capacity(4);
            for i in 0..3 {
                let (a, b) = (tri[i], tri[(i + 1) % 3]);
                let (ina, inb) = (a[2] >= ZNEAR, b[2] >= ZNEAR);
                if ina {
                    poly.push(a);
                }
                if ina != inb {
                    let s = (ZNEAR - a[2]) / (b[2] - a[2]);
                    let mut p = a + (b - a) * s;
                    p[2] = ZNEAR;
                    poly.push(p);
                }
            }
            emit(&poly);
        }
    }
    out
}

/// Draws `tris` into rows `row0..row0 + depth.len() / width` of an image `width` wide.
fn draw(tris: &[ScreenTri], row0: usize, width: usize, depth: &mut [f64], mask: &mut [bool]) {
    let rows = depth.len() / width;
    let (r0, r1) = (row0 as f64, (row0 + rows) as f64 - 1.0);
    for t in tris {
        if t.vmax < r0 || t.vmin > r1 {
            continue;
        }
        let area = (t.u[1] - t.u[0]) * (t.v[2] - t.v[0]) - (t.u[2] - t.u[0]) * (t.v[1] - t.v[0]);
        if area == 0.0 || !area.is_finite() {
            continue;
        }
        let umin = t.u[0].min(t.u[1]).min(t.u[2]).ceil().max(0.0);
        let umax = t.u[0]
            .max(t.u[1])
            .max(t.u[2])
            .floor()
            .min(width as f64 - 1.0);
        let vmin = t.vmin.ceil().max(r0);
        let vmax = t.vmax.floor().min(r1);
        if umin > umax || vmin > vmax {
            continue;
        }
        let inv_area = 1.0 / area;
        for y in (vmin as usize)..=(vmax as usize) {
            let py = y as f64;
            for x in (umin as usize)..=(umax as usize) {
                let px = x as f64;
                // Barycentric weights from edge functions, normalised by the signed area so
                // that either winding gives non-negative weights inside.
                let w0 = ((t.u[2] - t.u[1]) * (py - t.v[1]) - (t.v[2] - t.v[1]) * (px - t.u[1]))
                    * inv_area;
                let w1 = ((t.u[0] - t.u[2]) * (py - t.v[2]) - (t.v[0] - t.v[2]) * (px - t.u[2]))
                    * inv_area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let inv_z = w0 * t.inv_z[0] + w1 * t.inv_z[1] + w2 * t.inv_z[2];
                if inv_z <= 0.0 {
                    continue;
                }
                let z = 1.0 / inv_z;
                let i = (y - row0) * width + x;
                if !mask[i] || z < depth[i] {
                    depth[i] = z;
                    mask[i] = true;
                }
            }
        }
    }
}

/// A mesh validated once and rendered under many poses.
pub struct RasterMesh<'a> {
    vertices: &'a [P3],
    faces: Vec<[u32; 3]>,
}

impl<'a> RasterMesh<'a> {
    pub fn new(vertices: &'a [P3], faces: &[[i64; 3]]) -> Result<Self> {
        check_points("vertices", vertices)?;
        let faces = check_faces("faces", faces, vertices.len())?;
        Ok(RasterMesh { vertices, faces })
    }

    fn screen(&self, t_cam_obj: &Rigid, k: &Matrix3<f64>) -> Vec<ScreenTri> {
        let cam: Vec<Vector3<f64>> = self
            .vertices
            .iter()
            .map(|p| t_cam_obj.r * Vector3::new(p[0], p[1], p[2]) + t_cam_obj.t)
            .collect();
        screen_triangles(&cam, &self.faces, k)
    }

    /// Renders one image; rows are split across threads.
    pub fn render(
        &self,
        t_cam_obj: &Rigid,
        k: &Matrix3<f64>,
        height: usize,
        width: usize,
    ) -> Rendered {
        let tris = self.screen(t_cam_obj, k);
        let mut depth = vec![0.0; height * width];
        let mut mask = vec![false; height * width];
        // Depth and mask are filled band by band; pair them up per band.
        let mut bands: Vec<(&mut [f64], &mut [bool])> = depth
            .chunks_mut(BAND * width)
            .zip(mask.chunks_mut(BAND * width))
            .collect();
        parallel::for_each_chunk_mut(&mut bands, 1, |i, band| {
            let (d, m) = &mut band[0];
            draw(&tris, i * BAND, width, d, m);
        });
        Rendered { depth, mask }
    }

    /// Renders one image on the calling thread (for batches parallel over frames).
    pub fn render_sequential(
        &self,
        t_cam_obj: &Rigid,
        k: &Matrix3<f64>,
        height: usize,
        width: usize,
    ) -> Rendered {
        let tris = self.screen(t_cam_obj, k);
        let mut depth = vec![0.0; height * width];
        let mut mask = vec![false; height * width];
        draw(&tris, 0, width, &mut depth, &mut mask);
        Rendered { depth, mask }
    }
}

/// Renders `vertices`/`faces` (object frame) under `T_cam_obj` with intrinsics `k` (row-major).
pub fn rasterize(
    vertices: &[P3],
    faces: &[[i64; 3]],
    t_cam_obj: &[f64; 16],
    k: &[f64; 9],
    height: usize,
    width: usize,
) -> Result<Rendered> {
    check_image_size(height, width)?;
    let k = check_intrinsics("K", k)?;
    let t = Rigid::from_row_major("T", t_cam_obj)?;
    Ok(RasterMesh::new(vertices, faces)?.render(&t, &k, height, width))
}

/// Renders one image per pose, in parallel over poses: `(L·H·W)` depth and mask, frame-major.
pub fn rasterize_batch(
    vertices: &[P3],
    faces: &[[i64; 3]],
    t_cam_obj: &[[f64; 16]],
    k: &[f64; 9],
    height: usize,
    width: usize,
) -> Result<Rendered> {
    check_image_size(height, width)?;
    let k = check_intrinsics("K", k)?;
    let poses = Rigid::batch_from_row_major("T", t_cam_obj)?;
    let mesh = RasterMesh::new(vertices, faces)?;
    let frames = parallel::map_range(poses.len(), 1, |i| {
        mesh.render_sequential(&poses[i], &k, height, width)
    });
    let mut out = Rendered {
        depth: Vec::with_capacity(frames.len() * height * width),
        mask: Vec::with_capacity(frames.len() * height * width),
    };
    for f in frames {
        out.depth.extend_from_slice(&f.depth);
        out.mask.extend_from_slice(&f.mask);
    }
    Ok(out)
}

/// Silhouette by vertex projection (each vertex in front of the camera marks its nearest
/// pixel) followed by a 1-pixel cross-shaped dilation, as the failure-rate metric defines it.
pub fn project_silhouette(
    vertices: &[P3],
    t_cam_obj: &Rigid,
    k: &Matrix3<f64>,
    height: usize,
    width: usize,
) -> Vec<bool> {
    let mut hit = vec![false; height * width];
    for p in vertices {
        let c = t_cam_obj.r * Vector3::new(p[0], p[1], p[2]) + t_cam_obj.t;
        if c[2] <= 0.0 {
            continue;
        }
        let (u, v) = project(k, &c);
        let (x, y) = (u.round(), v.round());
        if x >= 0.0 && y >= 0.0 && (x as usize) < width && (y as usize) < height {
            hit[y as usize * width + x as usize] = true;
        }
    }
    let mut out = hit.clone();
    for y in 0..height {
        for x in 0..width {
            if hit[y * width + x] {
                if x > 0 {
                    out[y * width + x - 1] = true;
                }
                if x + 1 < width {
                    out[y * width + x + 1] = true;
                }
                if y > 0 {
                    out[(y - 1) * width + x] = true;
                }
                if y + 1 < height {
                    out[(y + 1) * width + x] = true;
                }
            }
        }
    }
    out
}

/// [`project_silhouette`] with its arguments checked: `t_cam_obj` row-major and rigid, `k` the
/// row-major intrinsics, the image size positive and bounded.
pub fn silhouette(
    vertices: &[P3],
    t_cam_obj: &[f64; 16],
    k: &[f64; 9],
    height: usize,
    width: usize,
) -> Result<Vec<bool>> {
    check_points("vertices", vertices)?;
    check_image_size(height, width)?;
    let t = Rigid::from_row_major("T", t_cam_obj)?;
    let k = check_intrinsics("K", k)?;
    Ok(project_silhouette(vertices, &t, &k, height, width))
}

/// Checks an image stack's length against `frames · height · width`.
pub fn check_stack(
    arg: &str,
    len: usize,
    frames: usize,
    height: usize,
    width: usize,
) -> Result<()> {
    if len != frames * height * width {
        return Err(invalid(
            arg,
            format!("expected {frames}×{height}×{width} values, got {len}"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_a_fronto_parallel_square_at_its_depth() {
        let v: Vec<P3> = vec![
            [-0.1, -0.1, 0.0],
            [0.1, -0.1, 0.0],
            [0.1, 0.1, 0.0],
            [-0.1, 0.1, 0.0],
        ];
        let f = vec![[0, 1, 2], [0, 2, 3]];
        let mut t = Rigid::identity();
        t.t = Vector3::new(0.0, 0.0, 1.0);
        let k = [100.0, 0.0, 31.5, 0.0, 100.0, 31.5, 0.0, 0.0, 1.0];
        let r = rasterize(&v, &f, &t.to_row_major(), &k, 64, 64).unwrap();
        // The square spans u, v in [21.5, 41.5]: pixels 22..=41, 20×20 of them.
        assert_eq!(r.mask.iter().filter(|&&m| m).count(), 400);
        for (d, m) in r.depth.iter().zip(&r.mask) {
            if *m {
                assert!((d - 1.0).abs() < 1e-12);
            } else {
                assert_eq!(*d, 0.0);
            }
        }
    }

    #[test]
    fn clips_against_the_near_plane() {
        // A triangle crossing z = 0 in front of the camera must not wrap around.
        let v: Vec<P3> = vec![[0.0, 0.0, -1.0], [0.05, 0.0, 1.0], [-0.05, 0.0, 1.0]];
        let r = rasterize(
            &v,
            &[[0, 1, 2]],
            &Rigid::identity().to_row_major(),
            &[50.0, 0.0, 16.0, 0.0, 50.0, 16.0, 0.0, 0.0, 1.0],
            32,
            32,
        )
        .unwrap();
        for (d, m) in r.depth.iter().zip(&r.mask) {
            if *m {
                assert!(*d >= ZNEAR && d.is_finite());
            }
        }
    }

    #[test]
    fn silhouette_marks_the_projected_vertex_and_its_cross() {
        let k = [10.0, 0.0, 2.0, 0.0, 10.0, 2.0, 0.0, 0.0, 1.0];
        let eye = Rigid::identity().to_row_major();
        let m = silhouette(&[[0.0, 0.0, 1.0]], &eye, &k, 5, 5).unwrap();
        let on: Vec<usize> = (0..25).filter(|&i| m[i]).collect();
        assert_eq!(on, vec![7, 11, 12, 13, 17]);
    }

    #[test]
    fn silhouette_checks_its_arguments() {
        let k = [10.0, 0.0, 2.0, 0.0, 10.0, 2.0, 0.0, 0.0, 1.0];
        let eye = Rigid::identity().to_row_major();
        let v = [[0.0, 0.0, 1.0]];
        let arg = |r: Result<Vec<bool>>| match r {
            Err(crate::GeomError::Invalid { arg, .. }) => arg,
            other => panic!("expected an invalid-input error, got {other:?}"),
        };
        assert_eq!(
            arg(silhouette(&[[f64::NAN, 0.0, 1.0]], &eye, &k, 5, 5)),
            "vertices"
        );
        assert_eq!(arg(silhouette(&v, &eye, &k, 0, 5)), "height/width");
        let mut scaled = eye;
        scaled[0] = 2.0;
        assert_eq!(arg(silhouette(&v, &scaled, &k, 5, 5)), "T");
        let mut bad_k = k;
        bad_k[0] = -1.0;
        assert_eq!(arg(silhouette(&v, &eye, &bad_k, 5, 5)), "K");
    }
}
