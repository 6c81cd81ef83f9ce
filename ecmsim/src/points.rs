//! The resident point cloud: structure-of-arrays, 16 bytes a point, in spatial (Morton) order.
//!
//! Spatial order keeps consecutive points on nearby pixels (cache-friendly z-buffer writes) and
//! lets the renderer skip whole chunks outside the view frustum with one bounding-box test.

/// Points per chunk for frustum culling. Small enough to cull finely, large enough that the
/// bounding boxes (24 bytes a chunk) cost nothing.
pub const CHUNK: usize = 512;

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
        };
        for &i in &order {
            let p = positions[i as usize];
            cloud.x.push(p[0]);
            cloud.y.push(p[1]);
            cloud.z.push(p[2]);
            cloud.rgb.push(pack_rgb(colors[i as usize]));
        }
        cloud.chunks = (0..n.div_ceil(CHUNK))
            .map(|c| cloud.bounds_of(c * CHUNK..((c + 1) * CHUNK).min(n)))
            .collect();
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

    /// Bytes held in memory for the points (excluding the small chunk table).
    pub fn resident_bytes(&self) -> usize {
        self.len() * 16 + self.chunks.len() * std::mem::size_of::<Aabb>()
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
        assert_eq!(cloud.resident_bytes() / cloud.len(), 16);
    }

    #[test]
    fn spread_bits_interleaves() {
        assert_eq!(spread_bits(0b11), 0b1001);
        assert_eq!(spread_bits(0x3ff).count_ones(), 10);
    }
}
