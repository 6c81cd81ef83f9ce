//! Fusion of aligned frames into one cloud: a voxel grid that averages position, colour and
//! normal over every frame that saw a voxel, coarsened to a point budget, then statistical
//! outlier removal.

use nalgebra::Vector3;

use super::neighbours::mean_neighbour_distances;
use super::voxel::{VoxelMap, floor_i32};

type Cells = VoxelMap<Cell>;

/// Sums of the points that fell in one voxel (coarsened voxels, in f64).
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

/// Voxels per block edge: a block's `EDGE³` voxels lie together in memory, so that the points
/// of neighbouring pixels, which fall in neighbouring voxels, touch the same few cache lines,
/// and the hash map is consulted once per block rather than once per point (with a hash map of
/// voxels, its inserts were 45 % of a reconstruction's CPU time: docs/benchmarks.md).
const EDGE: i32 = 4;
const EDGE_SHIFT: u32 = 2;
const PER_BLOCK: usize = (EDGE * EDGE * EDGE) as usize;

/// Sums of one voxel in a block: positions relative to the block's corner, so that f32 keeps
/// them to a fraction of a micrometre, and the one attribute the grid carries (colour sums are
/// integers, exact in f32 up to 65 793 points of one voxel). 28 bytes: the voxel loads are the
/// cost of `add`, and a smaller voxel means fewer cache lines.
#[derive(Debug, Clone, Copy, Default)]
struct Voxel {
    offset: [f32; 3],
    attribute: [f32; 3],
    count: u32,
}

/// What a grid averages beside positions: the model ICP aligns to needs normals, the scene
/// needs colours, and neither needs the other.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Carries {
    /// Normals (`Fused::normals`; `colors` stays empty).
    Normals,
    /// Colours (`Fused::colors`; `normals` stays empty).
    Colours,
}

/// A sparse voxel grid of world points: dense blocks of `EDGE³` voxels, found by their block
/// key in a hash map and kept in the order they were first touched (deterministic, so no sort).
#[derive(Debug, Clone)]
pub struct VoxelGrid {
    voxel_mm: f64,
    carries: Carries,
    inv_voxel: f64,
    index: VoxelMap<u32>,
    keys: Vec<[i32; 3]>,
    blocks: Vec<[Voxel; PER_BLOCK]>,
    filled: usize,
    /// The block of the last point added (key, slot, corner): the next point is usually in it too.
    last: Option<([i32; 3], u32, Vector3<f64>)>,
}

/// A fused cloud: positions, and colours or unit normals (what its grid carries).
#[derive(Debug, Clone, Default)]
pub struct Fused {
    /// World positions (mm).
    pub positions: Vec<Vector3<f64>>,
    /// Colours, averaged over the frames that saw each point (empty for a grid of normals).
    pub colors: Vec<[u8; 3]>,
    /// Normals (unit, or zero where they cancelled; empty for a grid of colours).
    pub normals: Vec<Vector3<f64>>,
}

impl Fused {
    /// Keeps the points whose `keep` is true, with what they carry; returns how many went.
    pub fn retain(&mut self, keep: &[bool]) -> usize {
        fn pick<T: Copy>(items: &[T], keep: &[bool]) -> Vec<T> {
            items
                .iter()
                .zip(keep)
                .filter(|(_, k)| **k)
                .map(|(x, _)| *x)
                .collect()
        }
        let before = self.positions.len();
        self.positions = pick(&self.positions, keep);
        self.colors = pick(&self.colors, keep);
        self.normals = pick(&self.normals, keep);
        before - self.positions.len()
    }
}

impl VoxelGrid {
    /// An empty grid of `voxel_mm` voxels that averages positions and what it `carries`.
    pub fn new(voxel_mm: f64, carries: Carries) -> VoxelGrid {
        VoxelGrid {
            voxel_mm,
            carries,
            inv_voxel: 1.0 / voxel_mm,
            index: VoxelMap::default(),
            keys: Vec::new(),
            blocks: Vec::new(),
            filled: 0,
            last: None,
        }
    }

    /// Voxels filled.
    pub fn len(&self) -> usize {
        self.filled
    }

    /// True when nothing was added.
    pub fn is_empty(&self) -> bool {
        self.filled == 0
    }

    /// The corner of block `b` (mm).
    fn corner(&self, b: &[i32; 3]) -> Vector3<f64> {
        let size = self.voxel_mm * f64::from(EDGE);
        Vector3::new(f64::from(b[0]), f64::from(b[1]), f64::from(b[2])) * size
    }

    /// Adds one point (world frame); of `normal` and `color`, only what the grid carries is read.
    #[inline]
    pub fn add(&mut self, position: Vector3<f64>, normal: Vector3<f64>, color: [u8; 3]) {
        let v = [
            floor_i32(position.x * self.inv_voxel),
            floor_i32(position.y * self.inv_voxel),
            floor_i32(position.z * self.inv_voxel),
        ];
        let b = v.map(|c| c >> EDGE_SHIFT); // floor division, negatives included
        let (slot, corner) = match self.last {
            Some((k, i, corner)) if k == b => (i, corner),
            _ => {
                let next = self.blocks.len() as u32;
                let i = *self.index.entry(b).or_insert(next);
                if i == next {
                    self.blocks.push([Voxel::default(); PER_BLOCK]);
                    self.keys.push(b);
                }
                let corner = self.corner(&b);
                self.last = Some((b, i, corner));
                (i, corner)
            }
        };
        let local = v.map(|c| (c & (EDGE - 1)) as usize);
        let cell =
            &mut self.blocks[slot as usize][local[0] | local[1] << EDGE_SHIFT | local[2] << (2 * EDGE_SHIFT)];
        self.filled += usize::from(cell.count == 0);
        let offset = position - corner;
        let attribute = match self.carries {
            Carries::Normals => normal.map(|v| v as f32).into(),
            Carries::Colours => color.map(f32::from),
        };
        for a in 0..3 {
            cell.offset[a] += offset[a] as f32;
            cell.attribute[a] += attribute[a];
        }
        cell.count += 1;
    }

    /// Every filled voxel with its (voxel) key and its sums in f64, in the grid's order.
    fn cells(&self) -> impl Iterator<Item = ([i32; 3], Cell)> + '_ {
        self.keys.iter().zip(&self.blocks).flat_map(move |(b, block)| {
            let corner = self.corner(b);
            block
                .iter()
                .enumerate()
                .filter(|(_, c)| c.count > 0)
                .map(move |(l, c)| {
                    let local = [
                        l as i32 & (EDGE - 1),
                        (l as i32 >> EDGE_SHIFT) & (EDGE - 1),
                        l as i32 >> (2 * EDGE_SHIFT),
                    ];
                    let n = f64::from(c.count);
                    let key = [0, 1, 2].map(|a| (b[a] << EDGE_SHIFT) + local[a]);
                    let attribute = c.attribute.map(f64::from);
                    let (normal, color) = match self.carries {
                        Carries::Normals => (attribute.into(), [0.0; 3]),
                        Carries::Colours => (Vector3::zeros(), attribute),
                    };
                    let cell = Cell {
                        position: corner * n + Vector3::from(c.offset.map(f64::from)),
                        normal,
                        color,
                        count: c.count,
                    };
                    (key, cell)
                })
        })
    }

    /// The grid merged into voxels `factor` times as large.
    fn coarsened(&self, factor: i32) -> Cells {
        let mut out = Cells::with_capacity_and_hasher(self.filled / 2, Default::default());
        for (k, c) in self.cells() {
            out.entry(k.map(|v| v.div_euclid(factor))).or_default().add(&c);
        }
        out
    }

    /// For a `factor` that divides the block edge, a coarse voxel lies inside one block: the
    /// blocks are merged one at a time, into at most `(EDGE / factor)³` sums each, with no hash
    /// map (a map of every voxel cost 40 ms at the end of a 36-frame clip). `emit` sees each
    /// non-empty coarse voxel's sums, in the grid's order.
    fn coarsened_in_blocks(&self, factor: i32, mut emit: impl FnMut(&Cell)) {
        debug_assert!(EDGE % factor == 0);
        let side = EDGE / factor;
        let mut sums = vec![Cell::default(); (side * side * side) as usize];
        let mut block = None;
        let mut flush = |sums: &mut Vec<Cell>| {
            for c in sums.iter_mut().filter(|c| c.count > 0) {
                emit(c);
                *c = Cell::default();
            }
        };
        for (k, c) in self.cells() {
            let b = k.map(|v| v >> EDGE_SHIFT);
            if block != Some(b) {
                flush(&mut sums);
                block = Some(b);
            }
            let l = k.map(|v| (v & (EDGE - 1)) / factor);
            sums[(l[0] + side * (l[1] + side * l[2])) as usize].add(&c);
        }
        flush(&mut sums);
    }

    /// The mean of every voxel, in the grid's order (blocks as first touched).
    pub fn means(&self) -> Fused {
        let mut out = Fused::default();
        for (_, c) in self.cells() {
            push_mean(&mut out, &c, self.carries);
        }
        out
    }

    /// The voxel means, in voxels coarsened by the smallest integer factor that leaves at most
    /// `budget` of them; returns the cloud and the voxel size used (mm).
    pub fn to_budget(&self, budget: usize) -> (Fused, f64) {
        let budget = budget.max(1);
        if self.filled <= budget {
            return (self.means(), self.voxel_mm);
        }
        let mut factor = 2;
        loop {
            if EDGE % factor == 0 {
                let mut count = 0;
                self.coarsened_in_blocks(factor, |_| count += 1);
                if count <= budget {
                    let mut out = Fused::default();
                    self.coarsened_in_blocks(factor, |c| push_mean(&mut out, c, self.carries));
                    return (out, self.voxel_mm * f64::from(factor));
                }
            } else {
                let cells = self.coarsened(factor);
                if cells.len() <= budget {
                    return (means(&cells, self.carries), self.voxel_mm * f64::from(factor));
                }
            }
            factor += 1;
        }
    }
}

fn push_mean(out: &mut Fused, c: &Cell, carries: Carries) {
    let n = f64::from(c.count);
    out.positions.push(c.position / n);
    match carries {
        Carries::Colours => out
            .colors
            .push(c.color.map(|v| (v / n).round().clamp(0.0, 255.0) as u8)),
        Carries::Normals => out
            .normals
            .push(c.normal.try_normalize(1e-9).unwrap_or_else(Vector3::zeros)),
    }
}

fn means(cells: &Cells, carries: Carries) -> Fused {
    let mut keys: Vec<_> = cells.keys().copied().collect();
    keys.sort_unstable(); // a deterministic order (HashMap's is not)
    let mut out = Fused::default();
    for k in keys {
        push_mean(&mut out, &cells[&k], carries);
    }
    out
}

/// Removes points whose mean distance to their `k` nearest neighbours is more than `std_ratio`
/// standard deviations above the mean of that distance (PCL's and Open3D's rule); returns the
/// number removed. `spacing_mm`, the cloud's voxel, sets only the speed of the neighbour search.
pub fn remove_outliers(cloud: &mut Fused, k: usize, std_ratio: f64, spacing_mm: f64) -> usize {
    if cloud.positions.len() <= k + 1 {
        return 0;
    }
    let mean_d = mean_neighbour_distances(&cloud.positions, k, 2.0 * spacing_mm);
    let mu = mean_d.iter().sum::<f64>() / mean_d.len() as f64;
    let sd = (mean_d.iter().map(|d| (d - mu).powi(2)).sum::<f64>() / mean_d.len() as f64).sqrt();
    let limit = mu + std_ratio * sd;
    let keep: Vec<bool> = mean_d.iter().map(|d| *d <= limit).collect();
    cloud.retain(&keep)
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use super::*;

    #[test]
    fn voxels_average_and_coarsen_to_the_budget() {
        let up = Vector3::new(0.0, 0.0, -1.0);
        let fill = |g: &mut VoxelGrid| {
            g.add(Vector3::new(0.2, 0.2, 0.2), up, [10, 20, 30]);
            g.add(Vector3::new(0.8, 0.8, 0.8), up, [30, 40, 50]);
            for i in 0..10 {
                g.add(Vector3::new(5.5 + i as f64, 0.5, 0.5), up, [0, 0, 0]);
            }
        };
        let mut normals = VoxelGrid::new(1.0, Carries::Normals);
        fill(&mut normals);
        let (with_normals, _) = normals.to_budget(100);
        assert_eq!(with_normals.normals[0], up);
        assert!(with_normals.colors.is_empty());
        let mut g = VoxelGrid::new(1.0, Carries::Colours);
        fill(&mut g);
        assert_eq!(g.len(), 11);
        let (all, v) = g.to_budget(100);
        assert_eq!((all.positions.len(), v), (11, 1.0));
        assert!((all.positions[0] - Vector3::new(0.5, 0.5, 0.5)).norm() < 1e-6);
        assert_eq!(all.colors[0], [20, 30, 40]);
        assert!(all.normals.is_empty());
        let (few, v) = g.to_budget(4);
        assert!(
            few.positions.len() <= 4 && v > 1.0,
            "{} at {v}",
            few.positions.len()
        );
    }

    #[test]
    fn blocks_average_like_a_map_of_voxels() {
        // Points on both sides of zero, in many blocks: each voxel's mean and colour are those
        // of a plain map from voxel to points, and `len` counts the voxels.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let voxel = 0.3;
        let mut g = VoxelGrid::new(voxel, Carries::Colours);
        type Points = Vec<(Vector3<f64>, [u8; 3])>;
        let mut reference: HashMap<[i64; 3], Points> = HashMap::new();
        for _ in 0..5000 {
            let p = Vector3::new(
                rng.random_range(-4.0..4.0),
                rng.random_range(-4.0..4.0),
                rng.random_range(-1.0..1.0),
            );
            let c = [rng.random(), rng.random(), rng.random()];
            g.add(p, Vector3::new(0.0, 0.0, -1.0), c);
            let k = [p.x, p.y, p.z].map(|v| (v / voxel).floor() as i64);
            reference.entry(k).or_default().push((p, c));
        }
        assert_eq!(g.len(), reference.len());
        let fused = g.means();
        assert_eq!(fused.positions.len(), reference.len());
        for (p, c) in fused.positions.iter().zip(&fused.colors) {
            let k = [p.x, p.y, p.z].map(|v| (v / voxel).floor() as i64);
            let pts = &reference[&k];
            let mean = pts.iter().map(|(q, _)| q).sum::<Vector3<f64>>() / pts.len() as f64;
            assert!((p - mean).norm() < 1e-6, "{p} against {mean}");
            let red = pts.iter().map(|(_, c)| f64::from(c[0])).sum::<f64>() / pts.len() as f64;
            assert_eq!(c[0], red.round() as u8);
        }
    }

    #[test]
    fn coarsening_in_blocks_matches_the_map_of_coarse_voxels() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let mut g = VoxelGrid::new(0.25, Carries::Colours);
        for _ in 0..4000 {
            let p = Vector3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-0.5..0.5),
            );
            g.add(p, Vector3::zeros(), [rng.random(), 0, 0]);
        }
        for factor in [2, 4] {
            let mut blocks = Fused::default();
            g.coarsened_in_blocks(factor, |c| push_mean(&mut blocks, c, Carries::Colours));
            let map = means(&g.coarsened(factor), Carries::Colours);
            assert_eq!(blocks.positions.len(), map.positions.len());
            let sorted = |f: &Fused| {
                let mut v: Vec<_> = f
                    .positions
                    .iter()
                    .zip(&f.colors)
                    .map(|(p, c)| ([p.x, p.y, p.z], *c))
                    .collect();
                v.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
                v
            };
            for ((p, c), (q, d)) in sorted(&blocks).into_iter().zip(sorted(&map)) {
                assert!(
                    (0..3).all(|a| (p[a] - q[a]).abs() < 1e-9) && c == d,
                    "{p:?} {q:?}"
                );
            }
        }
        // The budget takes the smallest factor that fits, through either path.
        let (fused, voxel) = g.to_budget(g.len() / 5);
        assert!(fused.positions.len() <= g.len() / 5 && voxel > 0.25);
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
        assert_eq!(remove_outliers(&mut c, 8, 2.0, 0.5), 1);
        assert_eq!(c.positions.len(), 400);
        assert!(c.positions.iter().all(|p| p.z == 0.0));
    }
}
