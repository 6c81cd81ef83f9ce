//! The resident point cloud: structure-of-arrays, 16 bytes a point, in spatial (Morton) order.
//!
//! Spatial order keeps consecutive points on nearby pixels (cache-friendly z-buffer writes) and
//! lets the renderer skip whole chunks outside the view frustum with one bounding-box test.

/// Points per chunk for frustum culling. Small enough to cull finely, large enough that the
/// bounding boxes (24 bytes a chunk) cost nothing.
pub const CHUNK: usize = 512;

/// Points per block: the finer frustum test inside a chunk that the frustum cuts (the exact
/// renderer skips blocks wholly outside; 24 bytes of bounds a block, 0.375 a point).
pub const BLOCK: usize = 64;

/// Axis-aligned bounding box of one chunk of points (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: [f32; 3],
    /// Largest corner.
    pub max: [f32; 3],
}

impl Aabb {
    /// The eight corners.
    pub fn corners(&self) -> [[f32; 3]; 8] {
        let (a, b) = (self.min, self.max);
        std::array::from_fn(|i| {
            [
                if i & 1 == 0 { a[0] } else { b[0] },
                if i & 2 == 0 { a[1] } else { b[1] },
                if i & 4 == 0 { a[2] } else { b[2] },
            ]
        })
    }
}

/// A coloured point cloud in world coordinates (mm).
#[derive(Debug, Clone, Default)]
pub struct PointCloud {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// Packed colour `r | g << 8 | b << 16` (alpha byte unused).
    rgb: Vec<u32>,
    chunks: Vec<Aabb>,
    /// Bounding boxes of consecutive runs of [`BLOCK`] points (a chunk holds `CHUNK / BLOCK`).
    blocks: Vec<Aabb>,
    /// The surface each chunk's points sample ([`Surface::of`]), for the level of detail
    /// (`render::lod`).
    surfaces: Vec<Surface>,
}

/// The patch of surface a chunk's points sample: its area and normal, from the spread of the
/// points (a chunk of Morton order is a compact cell, so its points are one patch of surface, or
/// two nearly parallel ones, and the direction they spread least in is its normal).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Surface {
    /// `12 √(λ₁ λ₂)` for the two largest eigenvalues of the points' covariance: the area of a
    /// uniformly sampled rectangle with those variances (mm²).
    pub area: f32,
    /// Unit eigenvector of the smallest eigenvalue (zero for fewer than 3 points).
    pub normal: [f32; 3],
}

/// Packs an RGB triple the way [`PointCloud::colors`] stores it.
pub fn pack_rgb(c: [u8; 3]) -> u32 {
    c[0] as u32 | (c[1] as u32) << 8 | (c[2] as u32) << 16
}

/// Unpacks a colour stored by [`pack_rgb`].
pub fn unpack_rgb(c: u32) -> [u8; 3] {
    [c as u8, (c >> 8) as u8, (c >> 16) as u8]
}

impl PointCloud {
    /// Builds a cloud from positions (finite, mm) and colours, reordering the points spatially.
    ///
    /// # Panics
    /// If the two slices differ in length; callers validate their input first.
    pub fn new(positions: &[[f32; 3]], colors: &[[u8; 3]]) -> Self {
        assert_eq!(positions.len(), colors.len(), "one colour per point");
        let order = morton_order(positions);
        let n = positions.len();
        let mut cloud = PointCloud {
            x: Vec::with_capacity(n),
            y: Vec::with_capacity(n),
            z: Vec::with_capacity(n),
            rgb: Vec::with_capacity(n),
            chunks: Vec::with_capacity(n.div_ceil(CHUNK)),
            blocks: Vec::with_capacity(n.div_ceil(BLOCK)),
            surfaces: Vec::with_capacity(n.div_ceil(CHUNK)),
        };
        for &i in &order {
            let p = positions[i as usize];
            cloud.x.push(p[0]);
            cloud.y.push(p[1]);
            cloud.z.push(p[2]);
            cloud.rgb.push(pack_rgb(colors[i as usize]));
        }
        let chunks = 0..n.div_ceil(CHUNK);
        cloud.chunks = chunks
            .clone()
            .map(|c| cloud.bounds_of(cloud.chunk_range(c)))
            .collect();
        cloud.blocks = (0..n.div_ceil(BLOCK))
            .map(|b| cloud.bounds_of(b * BLOCK..((b + 1) * BLOCK).min(n)))
            .collect();
        cloud.surfaces = chunks.map(|c| cloud.surface_of(cloud.chunk_range(c))).collect();
        cloud
    }

    fn bounds_of(&self, range: std::ops::Range<usize>) -> Aabb {
        let mut b = Aabb {
            min: [f32::INFINITY; 3],
            max: [f32::NEG_INFINITY; 3],
        };
        for i in range {
            for (k, v) in [self.x[i], self.y[i], self.z[i]].into_iter().enumerate() {
                b.min[k] = b.min[k].min(v);
                b.max[k] = b.max[k].max(v);
            }
        }
        b
    }

    /// The [`Surface`] the points of `range` sample.
    fn surface_of(&self, range: std::ops::Range<usize>) -> Surface {
        let n = range.len() as f64;
        if n < 3.0 {
            return Surface::default();
        }
        let mut mean = nalgebra::Vector3::<f64>::zeros();
        for i in range.clone() {
            mean += nalgebra::Vector3::new(self.x[i] as f64, self.y[i] as f64, self.z[i] as f64) / n;
        }
        let mut cov = nalgebra::Matrix3::<f64>::zeros();
        for i in range {
            let d = nalgebra::Vector3::new(self.x[i] as f64, self.y[i] as f64, self.z[i] as f64) - mean;
            cov += d * d.transpose() / n;
        }
        let eig = cov.symmetric_eigen();
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let l = |k: usize| eig.eigenvalues[order[k]].max(0.0);
        let normal = eig.eigenvectors.column(order[2]);
        Surface {
            area: (12.0 * (l(0) * l(1)).sqrt()) as f32,
            normal: [normal[0] as f32, normal[1] as f32, normal[2] as f32],
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// True when the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// x coordinates (mm), in storage order.
    pub fn xs(&self) -> &[f32] {
        &self.x
    }
    /// y coordinates (mm), in storage order.
    pub fn ys(&self) -> &[f32] {
        &self.y
    }
    /// z coordinates (mm), in storage order.
    pub fn zs(&self) -> &[f32] {
        &self.z
    }
    /// Packed colours (see [`pack_rgb`]), in storage order.
    pub fn colors(&self) -> &[u32] {
        &self.rgb
    }
    /// Bounding boxes of consecutive runs of [`CHUNK`] points.
    pub fn chunks(&self) -> &[Aabb] {
        &self.chunks
    }

    /// Bounding boxes of consecutive runs of [`BLOCK`] points; block `b` holds storage indices
    /// `b * BLOCK..` (the last one may be short).
    pub fn blocks(&self) -> &[Aabb] {
        &self.blocks
    }

    /// Storage indices of chunk `c`'s points (the last chunk may be short).
    pub fn chunk_range(&self, c: usize) -> std::ops::Range<usize> {
        let start = (c * CHUNK).min(self.len());
        start..(start + CHUNK).min(self.len())
    }

    /// The surface each chunk's points sample, for the level of detail.
    pub fn chunk_surfaces(&self) -> &[Surface] {
        &self.surfaces
    }

    /// Position of point `i` (storage order).
    pub fn position(&self, i: usize) -> [f32; 3] {
        [self.x[i], self.y[i], self.z[i]]
    }

    /// Bounding box of the whole cloud.
    pub fn bounds(&self) -> Aabb {
        self.chunks.iter().fold(
            Aabb {
                min: [f32::INFINITY; 3],
                max: [f32::NEG_INFINITY; 3],
            },
            |acc, c| Aabb {
                min: std::array::from_fn(|k| acc.min[k].min(c.min[k])),
                max: std::array::from_fn(|k| acc.max[k].max(c.max[k])),
            },
        )
    }

    /// Bytes held in memory for the points, their chunks' and blocks' tables included.
    pub fn resident_bytes(&self) -> usize {
        self.len() * 16
            + self.chunks.len() * (std::mem::size_of::<Aabb>() + std::mem::size_of::<Surface>())
            + self.blocks.len() * std::mem::size_of::<Aabb>()
    }
}

/// Indices sorting the points along a 3-D Morton (Z-order) curve over their bounding box.
fn morton_order(positions: &[[f32; 3]]) -> Vec<u32> {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let scale: [f32; 3] = std::array::from_fn(|k| {
        let extent = hi[k] - lo[k];
        if extent > 0.0 { 1023.0 / extent } else { 0.0 }
    });
    let mut keyed: Vec<(u32, u32)> = positions
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q: [u32; 3] = std::array::from_fn(|k| ((p[k] - lo[k]) * scale[k]) as u32);
            (
                spread_bits(q[0]) | spread_bits(q[1]) << 1 | spread_bits(q[2]) << 2,
                i as u32,
            )
        })
        .collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Spreads the low 10 bits of `v` so that bit k lands on bit 3k.
fn spread_bits(v: u32) -> u32 {
    let mut x = v & 0x3ff;
    x = (x | x << 16) & 0x030000ff;
    x = (x | x << 8) & 0x0300f00f;
    x = (x | x << 4) & 0x030c30c3;
    x = (x | x << 2) & 0x09249249;
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_every_point_with_its_colour() {
        let pos: Vec<[f32; 3]> = (0..2000)
            .map(|i| [(i % 37) as f32, (i % 11) as f32 * 2.0, i as f32 * 0.01])
            .collect();
        let col: Vec<[u8; 3]> = (0..2000).map(|i| [i as u8, (i >> 8) as u8, 7]).collect();
        let cloud = PointCloud::new(&pos, &col);
        assert_eq!(cloud.len(), 2000);
        let mut seen: Vec<([u32; 3], [u8; 3])> = (0..cloud.len())
            .map(|i| (cloud.position(i).map(f32::to_bits), unpack_rgb(cloud.colors()[i])))
            .collect();
        let mut want: Vec<([u32; 3], [u8; 3])> = pos
            .iter()
            .zip(&col)
            .map(|(p, c)| (p.map(f32::to_bits), *c))
            .collect();
        seen.sort();
        want.sort();
        assert_eq!(seen, want);
        assert_eq!(cloud.chunks().len(), 2000usize.div_ceil(CHUNK));
        for (c, b) in cloud.chunks().iter().enumerate() {
            for i in c * CHUNK..((c + 1) * CHUNK).min(2000) {
                let p = cloud.position(i);
                assert!((0..3).all(|k| b.min[k] <= p[k] && p[k] <= b.max[k]));
            }
        }
        assert_eq!(cloud.blocks().len(), 2000usize.div_ceil(BLOCK));
        for (j, b) in cloud.blocks().iter().enumerate() {
            for i in j * BLOCK..((j + 1) * BLOCK).min(2000) {
                let p = cloud.position(i);
                assert!((0..3).all(|k| b.min[k] <= p[k] && p[k] <= b.max[k]));
            }
        }
        assert_eq!(cloud.resident_bytes() / cloud.len(), 16);
    }

    #[test]
    fn spread_bits_interleaves() {
        assert_eq!(spread_bits(0b11), 0b1001);
        assert_eq!(spread_bits(0x3ff).count_ones(), 10);
    }

    #[test]
    fn surface_of_a_tilted_square() {
        // A 10 mm × 10 mm square sampled on a 32 × 16 grid (one chunk), tilted 30° about x.
        let (c, sn) = (30f32.to_radians().cos(), 30f32.to_radians().sin());
        let pos: Vec<[f32; 3]> = (0..CHUNK)
            .map(|i| {
                let (u, v) = ((i % 32) as f32 / 31.0 * 10.0, (i / 32) as f32 / 15.0 * 10.0);
                [u, v * c, v * sn]
            })
            .collect();
        let cloud = PointCloud::new(&pos, &vec![[0; 3]; CHUNK]);
        let s = cloud.chunk_surfaces()[0];
        // A grid's variance is a little above L²/12 (its ends are sampled): area within 15 %.
        assert!((s.area - 100.0).abs() < 15.0, "{s:?}");
        let n = s.normal;
        let dot = (n[1] * -sn + n[2] * c).abs();
        assert!(dot > 0.999, "{s:?}");
        // Fewer than 3 points have no surface.
        assert_eq!(
            PointCloud::new(&pos[..2], &[[0; 3]; 2]).chunk_surfaces()[0],
            Surface::default()
        );
    }
}
