//! Integer cell keys of points, shared by `fusion` (the grid's blocks and coarsened voxels) and
//! `neighbours` (the outlier test's cells).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// FxHash's multiply-rotate over the key's bytes: several times cheaper than the default SipHash
/// for 12-byte voxel keys (which no adversary chooses), and the same on every run, so that
/// `fusion`'s coarsened sums are added in the same order each time (the default hasher is seeded
/// per process).
#[derive(Default)]
pub(crate) struct VoxelHasher(u64);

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

/// A map from cell keys, hashed with [`VoxelHasher`].
pub(crate) type VoxelMap<V> = HashMap<[i32; 3], V, BuildHasherDefault<VoxelHasher>>;

/// `floor(v)` as an integer without a libm call (x86-64's baseline has no `roundsd`).
#[inline]
pub(crate) fn floor_i32(v: f64) -> i32 {
    let t = v as i32;
    t - i32::from(f64::from(t) > v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_matches_the_library() {
        for v in [-2.5, -2.0, -1e-12, 0.0, 1e-12, 0.999_999, 1.0, 7.25, -7.25] {
            assert_eq!(floor_i32(v), v.floor() as i32, "{v}");
        }
    }
}
