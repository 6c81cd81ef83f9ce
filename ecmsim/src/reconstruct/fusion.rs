//! Fusion of aligned frames into one cloud: a voxel grid that averages position, colour and
//! normal over every frame that saw a voxel, coarsened to a point budget, then statistical
//! outlier removal.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Vector3;
use rayon::prelude::*;

/// FxHash's multiply-rotate over the key's bytes: several times cheaper than the default SipHash
/// for 12-byte voxel keys (which no adversary chooses), and the same on every run, so that
/// `coarsened`'s sums are added in the same order each time (the default hasher is seeded per
/// process).
#[derive(Default)]
struct VoxelHasher(u64);

impl Hasher for VoxelHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut word = [0u8; 8];
            word[..chunk.len()].copy_from_slice(chunk);
            self.0 = (self.0.rotate_left(5) ^ u64::from_le_bytes(word)).wrapping_mul(0x517c_c1b7_2722_0a95);
        }
    }
}

type Cells = HashMap<[i32; 3], Cell, BuildHasherDefault<VoxelHasher>>;

/// Sums of the points that fell in one voxel.
#[derive(Debug, Clone, Copy, Default)]
struct Cell {
    position: Vector3<f64>,
    normal: Vector3<f64>,
    color: [f64; 3],
    count: u32,
}

impl Cell {
    fn add(&mut self, other: &Cell) {
        self.position += other.position;
        self.normal += other.normal;
        for c in 0..3 {
            self.color[c] += other.color[c];
        }
        self.count += other.count;
    }
}

/// A sparse voxel grid of world points.
#[derive(Debug, Clone)]
pub struct VoxelGrid {
    voxel_mm: f64,
    cells: Cells,
}

fn key(p: &Vector3<f64>, voxel: f64) -> [i32; 3] {
    [
        (p.x / voxel).floor() as i32,
        (p.y / voxel).floor() as i32,
        (p.z / voxel).floor() as i32,
    ]
}

/// A fused cloud: positions, colours and unit normals.
#[derive(Debug, Clone, Default)]
pub struct Fused {
    /// World positions (mm).
    pub positions: Vec<Vector3<f64>>,
    /// Colours, averaged over the frames that saw each point.
    pub colors: Vec<[u8; 3]>,
    /// Normals (unit, or zero where they cancelled).
    pub normals: Vec<Vector3<f64>>,
}

impl VoxelGrid {
    /// An empty grid of `voxel_mm` voxels.
    pub fn new(voxel_mm: f64) -> VoxelGrid {
        VoxelGrid {
            voxel_mm,
            cells: Cells::default(),
        }
    }

    /// Voxels filled.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// True when nothing was added.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Adds one point (world frame).
    pub fn add(&mut self, position: Vector3<f64>, normal: Vector3<f64>, color: [u8; 3]) {
        let c = self.cells.entry(key(&position, self.voxel_mm)).or_default();
        c.add(&Cell {
            position,
            normal,
            color: color.map(f64::from),
            count: 1,
        });
    }

    /// The grid merged into voxels `factor` times as large.
    fn coarsened(&self, factor: i32) -> Cells {
        let mut out = Cells::with_capacity_and_hasher(self.cells.len() / 2, Default::default());
        for (k, c) in &self.cells {
            out.entry(k.map(|v| v.div_euclid(factor))).or_default().add(c);
        }
        out
    }

    /// The mean of every voxel.
    pub fn means(&self) -> Fused {
        means(&self.cells)
    }

    /// The voxel means, in voxels coarsened by the smallest integer factor that leaves at most
    /// `budget` of them; returns the cloud and the voxel size used (mm).
    pub fn to_budget(&self, budget: usize) -> (Fused, f64) {
        if self.cells.len() <= budget.max(1) {
            return (self.means(), self.voxel_mm);
        }
        let mut factor = 2;
        let mut cells = self.coarsened(factor);
        while cells.len() > budget.max(1) {
            factor += 1;
            cells = self.coarsened(factor);
        }
        (means(&cells), self.voxel_mm * f64::from(factor))
    }
}

fn means(cells: &Cells) -> Fused {
    let mut keys: Vec<_> = cells.keys().copied().collect();
    keys.sort_unstable(); // a deterministic order (HashMap's is not)
    let mut out = Fused::default();
    for k in keys {
        let c = &cells[&k];
        let n = f64::from(c.count);
        out.positions.push(c.position / n);
        out.colors
            .push(c.color.map(|v| (v / n).round().clamp(0.0, 255.0) as u8));
        out.normals
            .push(c.normal.try_normalize(1e-9).unwrap_or_else(Vector3::zeros));
    }
    out
}

/// Removes points whose mean distance to their `k` nearest neighbours is more than `std_ratio`
/// standard deviations above the mean of that distance (PCL's and Open3D's rule); returns the
/// number removed.
pub fn remove_outliers(cloud: &mut Fused, k: usize, std_ratio: f64) -> usize {
    if cloud.positions.len() <= k + 1 {
        return 0;
    }
    let coords: Vec<[f64; 3]> = cloud.positions.iter().map(|p| [p.x, p.y, p.z]).collect();
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&coords);
    let k1 = std::num::NonZeroUsize::new(k + 1).expect("k + 1 > 0");
    // Each point's neighbours are found independently: in parallel, the same result on any
    // number of threads.
    let mean_d: Vec<f64> = coords
        .par_iter()
        .map(|p| {
            let nn = tree.nearest_n::<SquaredEuclidean>(p, k1);
            // The first neighbour is the point itself.
            nn.iter().skip(1).map(|n| n.distance.sqrt()).sum::<f64>() / k as f64
        })
        .collect();
    let mu = mean_d.iter().sum::<f64>() / mean_d.len() as f64;
    let sd = (mean_d.iter().map(|d| (d - mu).powi(2)).sum::<f64>() / mean_d.len() as f64).sqrt();
    let limit = mu + std_ratio * sd;
    let before = cloud.positions.len();
    let kept = Fused {
        positions: filter(&cloud.positions, &mean_d, limit),
        colors: filter(&cloud.colors, &mean_d, limit),
        normals: filter(&cloud.normals, &mean_d, limit),
    };
    *cloud = kept;
    before - cloud.positions.len()
}

/// The items whose mean neighbour distance is within `limit`.
fn filter<T: Copy>(items: &[T], mean_d: &[f64], limit: f64) -> Vec<T> {
    items
        .iter()
        .zip(mean_d)
        .filter(|(_, d)| **d <= limit)
        .map(|(x, _)| *x)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn voxels_average_and_coarsen_to_the_budget() {
        let mut g = VoxelGrid::new(1.0);
        let up = Vector3::new(0.0, 0.0, -1.0);
        g.add(Vector3::new(0.2, 0.2, 0.2), up, [10, 20, 30]);
        g.add(Vector3::new(0.8, 0.8, 0.8), up, [30, 40, 50]);
        for i in 0..10 {
            g.add(Vector3::new(5.5 + i as f64, 0.5, 0.5), up, [0, 0, 0]);
        }
        assert_eq!(g.len(), 11);
        let (all, v) = g.to_budget(100);
        assert_eq!((all.positions.len(), v), (11, 1.0));
        assert!((all.positions[0] - Vector3::new(0.5, 0.5, 0.5)).norm() < 1e-12);
        assert_eq!(all.colors[0], [20, 30, 40]);
        assert_eq!(all.normals[0], up);
        let (few, v) = g.to_budget(4);
        assert!(
            few.positions.len() <= 4 && v > 1.0,
            "{} at {v}",
            few.positions.len()
        );
    }

    #[test]
    fn an_isolated_point_is_an_outlier() {
        let mut c = Fused::default();
        for x in 0..20 {
            for y in 0..20 {
                c.positions
                    .push(Vector3::new(x as f64 * 0.5, y as f64 * 0.5, 0.0));
            }
        }
        c.positions.push(Vector3::new(5.0, 5.0, 30.0));
        c.colors = vec![[0; 3]; c.positions.len()];
        c.normals = vec![Vector3::zeros(); c.positions.len()];
        assert_eq!(remove_outliers(&mut c, 8, 2.0), 1);
        assert_eq!(c.positions.len(), 400);
        assert!(c.positions.iter().all(|p| p.z == 0.0));
    }
}
