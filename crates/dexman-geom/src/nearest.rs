//! Nearest-neighbour queries over point sets with a k-d tree (kiddo's immutable tree).

use crate::error::Result;
use crate::parallel;
use crate::types::{check_points, P3};
use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// Queries handed to one thread at a time; below two runs the work stays on the caller's thread.
pub(crate) const QUERY_RUN: usize = 2048;

/// A static spatial index over a point set.
pub struct PointIndex {
    tree: ImmutableKdTree<f64, 3>,
    len: usize,
}

impl PointIndex {
    /// Builds the index; `points` must be non-empty and finite (`arg` names it in errors).
    pub fn new(arg: &str, points: &[P3]) -> Result<Self> {
        check_points(arg, points)?;
        Ok(PointIndex {
            tree: ImmutableKdTree::new_from_slice(points),
            len: points.len(),
        })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Index of the nearest point to `q` and its Euclidean distance.
    #[inline]
    pub fn nearest(&self, q: &P3) -> (usize, f64) {
        let nn = self.tree.nearest_one::<SquaredEuclidean>(q);
        (nn.item as usize, nn.distance.sqrt())
    }

    /// The nearest point to `q` if one lies within `radius` (inclusive), with its distance.
    /// Cheaper than [`PointIndex::nearest`] for far queries: the search prunes at `radius`.
    #[inline]
    pub fn nearest_within(&self, q: &P3, radius: f64) -> Option<(usize, f64)> {
        self.tree
            .nearest_n_within::<SquaredEuclidean>(
                q,
                radius * radius,
                std::num::NonZero::<usize>::MIN,
                true,
            )
            .first()
            .map(|nn| (nn.item as usize, nn.distance.sqrt()))
    }

    /// The `k` nearest points to `q`, nearest first, as `(index, distance)`.
    pub fn nearest_k(&self, q: &P3, k: usize) -> Vec<(usize, f64)> {
        let k = std::num::NonZero::new(k.min(self.len).max(1)).unwrap();
        self.tree
            .nearest_n::<SquaredEuclidean>(q, k)
            .into_iter()
            .map(|nn| (nn.item as usize, nn.distance.sqrt()))
            .collect()
    }

    /// Nearest point to each query, in parallel over queries.
    ///
    /// Queries are visited in a space-filling-curve order so that consecutive searches touch
    /// the same tree leaves (they stay in cache); results come back in the caller's order.
    pub fn nearest_many(&self, queries: &[P3]) -> (Vec<u64>, Vec<f64>) {
        let order = spatial_order(queries);
        let found = parallel::map_range(queries.len(), QUERY_RUN, |k| {
            self.nearest(&queries[order[k] as usize])
        });
        let mut index = vec![0u64; queries.len()];
        let mut distance = vec![0.0; queries.len()];
        for (k, (i, d)) in found.into_iter().enumerate() {
            index[order[k] as usize] = i as u64;
            distance[order[k] as usize] = d;
        }
        (index, distance)
    }
}

/// Spreads the low 21 bits of `v` to every third bit (for a 63-bit Morton code).
fn spread(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | x << 32) & 0x1f00000000ffff;
    x = (x | x << 16) & 0x1f0000ff0000ff;
    x = (x | x << 8) & 0x100f00f00f00f00f;
    x = (x | x << 4) & 0x10c30c30c30c30c3;
    (x | x << 2) & 0x1249249249249249
}

/// Indices of `points` sorted along a Morton (Z-order) curve over their bounding box.
/// Non-finite points sort last.
pub fn spatial_order(points: &[P3]) -> Vec<u32> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let scale: Vec<f64> = (0..3)
        .map(|a| {
            if hi[a] > lo[a] {
                ((1u64 << 21) - 1) as f64 / (hi[a] - lo[a])
            } else {
                0.0
            }
        })
        .collect();
    let mut keyed: Vec<(u64, u32)> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            if !p.iter().all(|v| v.is_finite()) {
                return (u64::MAX, i as u32);
            }
            let c = |a: usize| ((p[a] - lo[a]) * scale[a]) as u64;
            (
                spread(c(0)) | spread(c(1)) << 1 | spread(c(2)) << 2,
                i as u32,
            )
        })
        .collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// For each of `points (N,3)` the index of the nearest of `vertices (V,3)` and the Euclidean
/// distance to it. Ties between equidistant vertices go to either one.
pub fn nearest_vertices(points: &[P3], vertices: &[P3]) -> Result<(Vec<u64>, Vec<f64>)> {
    crate::types::check_finite("points", points.as_flattened())?;
    let index = PointIndex::new("vertices", vertices)?;
    Ok(index.nearest_many(points))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(points: &[P3], q: &P3) -> f64 {
        points
            .iter()
            .map(|p| crate::types::dist(p, q))
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn matches_brute_force_with_duplicates_and_flat_sets() {
        // A flat grid with every vertex repeated: the shape that breaks naive bucketed trees.
        let mut verts = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let p = [i as f64 * 0.01, j as f64 * 0.01, 0.0];
                verts.push(p);
                verts.push(p);
            }
        }
        let queries: Vec<P3> = (0..500)
            .map(|k| {
                let f = k as f64;
                [
                    (f * 0.37).sin() * 0.4 + 0.3,
                    (f * 0.11).cos() * 0.4 + 0.3,
                    (f * 0.7).sin() * 0.05,
                ]
            })
            .collect();
        let (idx, d) = nearest_vertices(&queries, &verts).unwrap();
        for (k, q) in queries.iter().enumerate() {
            let b = brute(&verts, q);
            assert!((d[k] - b).abs() < 1e-12, "query {k}: {} vs {b}", d[k]);
            assert!((crate::types::dist(&verts[idx[k] as usize], q) - b).abs() < 1e-12);
        }
    }

    #[test]
    fn rejects_empty_and_non_finite() {
        assert!(nearest_vertices(&[[0.0; 3]], &[]).is_err());
        assert!(nearest_vertices(&[[f64::NAN, 0.0, 0.0]], &[[0.0; 3]]).is_err());
        assert!(nearest_vertices(&[[0.0; 3]], &[[f64::INFINITY, 0.0, 0.0]]).is_err());
        let (i, d) = nearest_vertices(&[], &[[0.0; 3]]).unwrap();
        assert!(i.is_empty() && d.is_empty());
    }
}
