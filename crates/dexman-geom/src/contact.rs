//! Offline contact-prior extraction (DexMan §3.4).
//!
//! For each hand keypoint `j` at frame `t` and each object `o`, the closest vertex of `o` to the
//! keypoint is found; the pair is kept when its distance is at most the keypoint's threshold
//! `τ_j`. Keypoints are moved into each object's frame (`R⁻¹(p − t)`), so one k-d tree per
//! object serves every frame, and distances are unchanged because the transform is rigid.

use crate::error::{invalid, Result};
use crate::nearest::PointIndex;
use crate::parallel;
use crate::types::{check_finite, Rigid, P3};

/// The kept keypoint–vertex pairs, as equal-length columns sorted by (frame, keypoint, object).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContactPairs {
    pub frame: Vec<u32>,
    pub keypoint: Vec<u32>,
    pub object: Vec<u32>,
    /// Index into that object's vertex array.
    pub vertex: Vec<u64>,
    /// Keypoint–vertex distance, metres.
    pub distance: Vec<f64>,
}

/// Extracts contact pairs.
///
/// * `keypoints`: `(T·J)` points, frame-major (`keypoints[t*J + j]`), world frame, metres.
/// * `objects`: per object its `(V_o,3)` vertices in the object frame.
/// * `poses`: `(T·O)` object-to-world transforms, frame-major (`poses[t*O + o]`).
/// * `thresholds`: `(J,)` per-keypoint thresholds τ_j, metres, non-negative.
pub fn contact_pairs(
    keypoints: &[P3],
    num_keypoints: usize,
    objects: &[&[P3]],
    poses: &[[f64; 16]],
    thresholds: &[f64],
) -> Result<ContactPairs> {
    let j = num_keypoints;
    let o = objects.len();
    if j == 0 {
        return Err(invalid("keypoints", "has no keypoints (J = 0)"));
    }
    if o == 0 {
        return Err(invalid(
            "objects",
            "is empty; at least one object is needed",
        ));
    }
    if !keypoints.len().is_multiple_of(j) {
        return Err(invalid("keypoints", "length is not a multiple of J"));
    }
    let t = keypoints.len() / j;
    if poses.len() != t * o {
        return Err(invalid(
            "poses",
            format!("expected shape ({t}, {o}, 4, 4) for T = {t} frames and O = {o} objects, got {} transforms", poses.len()),
        ));
    }
    if thresholds.len() != j {
        return Err(invalid(
            "thresholds",
            format!(
                "expected {j} values (one per keypoint), got {}",
                thresholds.len()
            ),
        ));
    }
    check_finite("thresholds", thresholds)?;
    if let Some(k) = thresholds.iter().position(|&v| v < 0.0) {
        return Err(invalid(
            "thresholds",
            format!("value {k} is negative ({})", thresholds[k]),
        ));
    }
    check_finite("keypoints", keypoints.as_flattened())?;
    let poses = Rigid::batch_from_row_major("poses", poses)?;
    let indices: Vec<PointIndex> = parallel::map_range(objects.len(), 1, |k| {
        PointIndex::new(&format!("objects[{k}]"), objects[k])
    })
    .into_iter()
    .collect::<Result<_>>()?;
    // Only pairs within τ_j are kept, so each search is bounded by τ_j: keypoints far from an
    // object (most of them, most of the time) are dismissed near the tree's root.
    let per_frame = parallel::map_range(t, 8, |f| {
        let mut rows = Vec::new();
        for (jj, p) in keypoints[f * j..(f + 1) * j].iter().enumerate() {
            for (oo, index) in indices.iter().enumerate() {
                let q = poses[f * o + oo].apply_inverse(p);
                // Search a hair beyond τ (squared distances round differently), then keep
                // exactly the pairs with distance ≤ τ.
                if let Some((v, d)) = index.nearest_within(&q, thresholds[jj] * (1.0 + 1e-12)) {
                    if d <= thresholds[jj] {
                        rows.push((jj as u32, oo as u32, v as u64, d));
                    }
                }
            }
        }
        rows
    });
    let mut out = ContactPairs::default();
    for (f, rows) in per_frame.into_iter().enumerate() {
        for (jj, oo, v, d) in rows {
            out.frame.push(f as u32);
            out.keypoint.push(jj);
            out.object.push(oo);
            out.vertex.push(v);
            out.distance.push(d);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_pairs_within_threshold_in_the_object_frame() {
        let verts: Vec<P3> = vec![[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]];
        // Object translated by +1 m in x at frame 0 and rotated 90° about z at frame 1.
        let pose0 = Rigid {
            r: nalgebra::Matrix3::identity(),
            t: nalgebra::Vector3::new(1.0, 0.0, 0.0),
        };
        let rz = nalgebra::Rotation3::from_axis_angle(
            &nalgebra::Vector3::z_axis(),
            std::f64::consts::FRAC_PI_2,
        );
        let pose1 = Rigid {
            r: *rz.matrix(),
            t: nalgebra::Vector3::zeros(),
        };
        let keypoints = vec![
            [1.1, 0.0, 0.02],
            [5.0, 5.0, 5.0], // frame 0
            [0.0, 0.1, 0.0],
            [0.0, 0.0, 0.2], // frame 1: (0, 0.1, 0) is vertex 1 rotated
        ];
        let cp = contact_pairs(
            &keypoints,
            2,
            &[&verts],
            &[pose0.to_row_major(), pose1.to_row_major()],
            &[0.03, 0.05],
        )
        .unwrap();
        assert_eq!(cp.frame, vec![0, 1]);
        assert_eq!(cp.keypoint, vec![0, 0]);
        assert_eq!(cp.vertex, vec![1, 1]);
        assert!((cp.distance[0] - 0.02).abs() < 1e-12 && cp.distance[1] < 1e-12);
    }

    #[test]
    fn rejects_bad_shapes() {
        let v: Vec<P3> = vec![[0.0; 3]];
        let id = Rigid::identity().to_row_major();
        assert!(contact_pairs(&[[0.0; 3]; 2], 2, &[&v], &[id, id], &[0.1, 0.1]).is_err());
        assert!(contact_pairs(&[[0.0; 3]; 2], 2, &[&v], &[id], &[0.1]).is_err());
        assert!(contact_pairs(&[[0.0; 3]; 2], 2, &[], &[], &[0.1, 0.1]).is_err());
        let mut bad = id;
        bad[0] = 2.0;
        assert!(contact_pairs(&[[0.0; 3]; 2], 2, &[&v], &[bad], &[0.1, 0.1]).is_err());
    }
}
