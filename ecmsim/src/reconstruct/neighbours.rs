//! Mean distance to the `k` nearest neighbours of every point of a cloud, for the outlier test.
//!
//! The fused cloud has one point per voxel, so a point's neighbours are a few voxels away. The
//! points are binned into cells of `cell_mm`; a point's candidates are the points of the 3×3×3
//! cells around its own, gathered once per cell for all of that cell's points. The result is
//! exact where the k-th candidate is no farther than the region's boundary (any point outside it
//! is at least that far); the few points where it is not (isolated ones: the outliers) are
//! answered by a k-d tree. A k-d tree query for every point cost 75–275 ms at the end of a
//! reconstruction (docs/benchmarks.md).

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Vector3;
use rayon::prelude::*;

use super::voxel::{VoxelMap, floor_i32};

/// `Σ √d² / k` over the `k` smallest `d²` of `nearest` (which holds the point itself at 0), in
/// ascending order so that the sum is the same however the candidates came.
fn mean_of(nearest: &[f64], k: usize) -> f64 {
    nearest.iter().map(|d2| d2.sqrt()).sum::<f64>() / k as f64
}

/// For each point, the mean distance to its `k` nearest other points (a duplicate counts, at
/// 0). `cell_mm` only sets the speed: about twice the spacing of the points is best.
pub fn mean_neighbour_distances(points: &[Vector3<f64>], k: usize, cell_mm: f64) -> Vec<f64> {
    let n = points.len();
    if n <= k {
        return vec![f64::INFINITY; n];
    }
    let inv = 1.0 / cell_mm;
    let key = |p: &Vector3<f64>| [floor_i32(p.x * inv), floor_i32(p.y * inv), floor_i32(p.z * inv)];
    // Cells in first-seen order, their members contiguous (counting sort).
    let mut ids: VoxelMap<u32> = VoxelMap::default();
    let mut cell_of = Vec::with_capacity(n);
    let mut keys = Vec::new();
    for p in points {
        let next = keys.len() as u32;
        let id = *ids.entry(key(p)).or_insert(next);
        if id == next {
            keys.push(key(p));
        }
        cell_of.push(id);
    }
    let mut start = vec![0u32; keys.len() + 1];
    for &c in &cell_of {
        start[c as usize + 1] += 1;
    }
    for c in 0..keys.len() {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut members = vec![0u32; n];
    for (i, &c) in cell_of.iter().enumerate() {
        members[fill[c as usize] as usize] = i as u32;
        fill[c as usize] += 1;
    }
    let members_of = |c: u32| &members[start[c as usize] as usize..start[c as usize + 1] as usize];
    let k1 = k + 1;
    // Per cell: (point, mean distance, or NaN where the tree must answer).
    let found: Vec<(u32, f64)> = (0..keys.len() as u32)
        .into_par_iter()
        .with_min_len(64)
        .flat_map_iter(|c| {
            let b = keys[c as usize];
            let mut candidates: Vec<Vector3<f64>> = Vec::new();
            for dz in -1..=1 {
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        if let Some(&d) = ids.get(&[b[0] + dx, b[1] + dy, b[2] + dz]) {
                            candidates.extend(members_of(d).iter().map(|&j| points[j as usize]));
                        }
                    }
                }
            }
            let lo = Vector3::new(f64::from(b[0] - 1), f64::from(b[1] - 1), f64::from(b[2] - 1)) * cell_mm;
            let hi = lo.add_scalar(3.0 * cell_mm);
            let mut nearest = Vec::with_capacity(k1 + 1);
            members_of(c)
                .iter()
                .map(|&i| {
                    let p = points[i as usize];
                    nearest.clear();
                    for q in &candidates {
                        let d2 = (q - p).norm_squared();
                        if nearest.len() == k1 && d2 >= nearest[k] {
                            continue;
                        }
                        let at = nearest.partition_point(|&x| x <= d2);
                        nearest.insert(at, d2);
                        nearest.truncate(k1);
                    }
                    // Any point outside the 3×3×3 region is at least this far.
                    let reach = (0..3)
                        .map(|a| (p[a] - lo[a]).min(hi[a] - p[a]))
                        .fold(f64::INFINITY, f64::min);
                    let exact = nearest.len() == k1 && nearest[k] <= reach * reach;
                    (i, if exact { mean_of(&nearest, k) } else { f64::NAN })
                })
                .collect::<Vec<_>>()
        })
        .collect();
    let mut mean_d = vec![f64::NAN; n];
    for (i, d) in found {
        mean_d[i as usize] = d;
    }
    let rest: Vec<usize> = (0..n).filter(|&i| mean_d[i].is_nan()).collect();
    if !rest.is_empty() {
        let coords: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&coords);
        let k1 = std::num::NonZeroUsize::new(k1).expect("k + 1 > 0");
        let answered: Vec<f64> = rest
            .par_iter()
            .map(|&i| {
                let mut d2: Vec<f64> = tree
                    .nearest_n_within::<SquaredEuclidean>(&coords[i], f64::INFINITY, k1, false)
                    .iter()
                    .map(|nn| nn.distance)
                    .collect();
                d2.sort_by(f64::total_cmp);
                mean_of(&d2, k)
            })
            .collect();
        for (&i, d) in rest.iter().zip(answered) {
            mean_d[i] = d;
        }
    }
    mean_d
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Brute force: every pair.
    fn reference(points: &[Vector3<f64>], k: usize) -> Vec<f64> {
        points
            .iter()
            .map(|p| {
                let mut d2: Vec<f64> = points.iter().map(|q| (q - p).norm_squared()).collect();
                d2.sort_by(f64::total_cmp);
                mean_of(&d2[..=k], k)
            })
            .collect()
    }

    #[test]
    fn grid_neighbours_are_the_exact_ones() {
        // A bumpy sheet on a grid (the fused cloud's case), a duplicate, and scattered points
        // far from everything (the tree's case), with several cell sizes.
        let mut rng = rand_pcg::Pcg64::seed_from_u64(9);
        let mut points = Vec::new();
        for x in 0..30 {
            for y in 0..30 {
                let (x, y) = (f64::from(x) * 0.2, f64::from(y) * 0.2);
                points.push(Vector3::new(
                    x,
                    y,
                    0.3 * (x * 0.7).sin() + rng.random_range(-0.02..0.02),
                ));
            }
        }
        points.push(points[100]);
        for _ in 0..20 {
            points.push(Vector3::new(
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
                5.0,
            ));
        }
        let want = reference(&points, 8);
        for cell in [0.1, 0.4, 1.0, 50.0] {
            let got = mean_neighbour_distances(&points, 8, cell);
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!((g - w).abs() < 1e-12, "cell {cell}, point {i}: {g} against {w}");
            }
        }
    }

    #[test]
    fn too_few_points_have_no_neighbours() {
        let points = vec![Vector3::zeros(); 3];
        assert!(
            mean_neighbour_distances(&points, 8, 1.0)
                .iter()
                .all(|d| d.is_infinite())
        );
    }
}
