//! Closest points on a triangle mesh (parry's `TriMesh` point projection over its BVH).

use crate::error::{degenerate, Result};
use crate::parallel;
use crate::types::{check_faces, check_finite, check_points, P3};
use parry3d_f64::math::Vector;
use parry3d_f64::query::PointQueryWithLocation;
use parry3d_f64::shape::{TriMesh, TriMeshFlags};

/// Triangles whose doubled area is below this fraction of their squared longest edge are
/// treated as zero-area and left out of the projection structure: their closest points are on
/// their edges, which the neighbouring faces of a mesh share.
const DEGENERATE_RATIO: f64 = 1e-14;

/// A triangle mesh ready for closest-point queries.
pub struct Mesh {
    trimesh: TriMesh,
    /// Index of each kept triangle in the caller's face array.
    original_face: Vec<u32>,
    /// Unit normal of each kept triangle, from its winding (right-hand rule).
    normals: Vec<P3>,
}

/// Result of `Mesh::closest_points`, one entry per query point.
#[derive(Debug, Clone, Default)]
pub struct ClosestPoints {
    pub points: Vec<P3>,
    pub distance: Vec<f64>,
    pub triangle: Vec<u64>,
    pub normal: Vec<P3>,
}

fn sub(a: &P3, b: &P3) -> P3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: &P3, b: &P3) -> P3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn norm(a: &P3) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

impl Mesh {
    /// Builds the mesh from `vertices (V,3)` and `faces (F,3)` (vertex indices).
    ///
    /// Fails on non-finite vertices, out-of-range indices, no faces, or when every face has
    /// zero area.
    pub fn new(vertices: &[P3], faces: &[[i64; 3]]) -> Result<Self> {
        check_points("vertices", vertices)?;
        let faces = check_faces("faces", faces, vertices.len())?;
        let mut kept = Vec::with_capacity(faces.len());
        let mut original_face = Vec::with_capacity(faces.len());
        let mut normals = Vec::with_capacity(faces.len());
        for (i, f) in faces.iter().enumerate() {
            let (a, b, c) = (
                &vertices[f[0] as usize],
                &vertices[f[1] as usize],
                &vertices[f[2] as usize],
            );
            let (ab, ac, bc) = (sub(b, a), sub(c, a), sub(c, b));
            let n = cross(&ab, &ac);
            let area2 = norm(&n);
            let longest = norm(&ab).max(norm(&ac)).max(norm(&bc));
            if area2 <= DEGENERATE_RATIO * longest * longest || area2 == 0.0 {
                continue;
            }
            kept.push(*f);
            original_face.push(i as u32);
            normals.push([n[0] / area2, n[1] / area2, n[2] / area2]);
        }
        if kept.is_empty() {
            return Err(degenerate("faces", "every face has zero area"));
        }
        let verts: Vec<Vector> = vertices
            .iter()
            .map(|p| Vector::new(p[0], p[1], p[2]))
            .collect();
        let trimesh = TriMesh::with_flags(verts, kept, TriMeshFlags::empty())
            .map_err(|e| degenerate("faces", format!("{e:?}")))?;
        Ok(Mesh {
            trimesh,
            original_face,
            normals,
        })
    }

    /// Closest surface point of one query point: `(point, distance, face index, face normal)`.
    #[inline]
    pub fn closest_point(&self, q: &P3) -> (P3, f64, u64, P3) {
        let qv = Vector::new(q[0], q[1], q[2]);
        let (proj, (tri, _)) = self.trimesh.project_local_point_and_get_location(qv, false);
        let p = [proj.point.x, proj.point.y, proj.point.z];
        let d = norm(&sub(&p, q));
        (
            p,
            d,
            self.original_face[tri as usize] as u64,
            self.normals[tri as usize],
        )
    }

    /// Closest surface points of `points (N,3)`, in parallel over points.
    pub fn closest_points(&self, points: &[P3]) -> Result<ClosestPoints> {
        check_finite("points", points.as_flattened())?;
        let rows = parallel::map_range(points.len(), 256, |i| self.closest_point(&points[i]));
        let mut out = ClosestPoints::default();
        for (p, d, t, n) in rows {
            out.points.push(p);
            out.distance.push(d);
            out.triangle.push(t);
            out.normal.push(n);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_cube() -> (Vec<P3>, Vec<[i64; 3]>) {
        let v = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 1.0],
            [1.0, 1.0, 1.0],
            [0.0, 1.0, 1.0],
        ];
        let f = vec![
            [0, 2, 1],
            [0, 3, 2],
            [4, 5, 6],
            [4, 6, 7],
            [0, 1, 5],
            [0, 5, 4],
            [1, 2, 6],
            [1, 6, 5],
            [2, 3, 7],
            [2, 7, 6],
            [3, 0, 4],
            [3, 4, 7],
        ];
        (v, f)
    }

    #[test]
    fn projects_onto_cube_faces() {
        let (v, f) = unit_cube();
        let mesh = Mesh::new(&v, &f).unwrap();
        let (p, d, t, n) = mesh.closest_point(&[0.5, 0.5, 2.0]);
        assert!((d - 1.0).abs() < 1e-12);
        assert!((p[2] - 1.0).abs() < 1e-12);
        assert!(t == 2 || t == 3);
        assert!((n[2] - 1.0).abs() < 1e-12);
        // From inside, the nearest face is the closest boundary point.
        let (p, d, _, n) = mesh.closest_point(&[0.5, 0.5, 0.1]);
        assert!((d - 0.1).abs() < 1e-12 && p[2].abs() < 1e-12 && (n[2] + 1.0).abs() < 1e-12);
    }

    #[test]
    fn rejects_degenerate_meshes() {
        let v = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        assert!(matches!(
            Mesh::new(&v, &[[0, 1, 2]]),
            Err(crate::GeomError::Degenerate { .. })
        ));
        assert!(matches!(
            Mesh::new(&v, &[]),
            Err(crate::GeomError::Degenerate { .. })
        ));
        assert!(matches!(
            Mesh::new(&v, &[[0, 1, 3]]),
            Err(crate::GeomError::Invalid { .. })
        ));
    }
}
