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
    pub fn nearest_many(&self, queries: &[P3]) -> (Vec<u64>, Vec<f64>) {
        let pairs = parallel::map_range(queries.len(), QUERY_RUN, |i| self.nearest(&queries[i]));
        pairs.into_iter().map(|(i, d)| (i as u64, d)).unzip()
    }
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
