//! Smooth 2-D value noise (fractal sums of it) for tissue texture and folds.

use rand::Rng;

/// A periodic lattice of random values, bilinearly blended with a smoothstep.
#[derive(Debug, Clone)]
pub struct ValueNoise {
    size: usize,
    values: Vec<f32>,
}

impl ValueNoise {
    /// A lattice of `size`×`size` random values in [0, 1].
    pub fn new(rng: &mut impl Rng, size: usize) -> Self {
        Self {
            size,
            values: (0..size * size).map(|_| rng.random::<f32>()).collect(),
        }
    }

    /// Noise at lattice coordinates (x, y), in [0, 1]; wraps around.
    pub fn at(&self, x: f32, y: f32) -> f32 {
        let (fx, fy) = (x.floor(), y.floor());
        let (tx, ty) = (smooth(x - fx), smooth(y - fy));
        let n = self.size as i64;
        let ix = (fx as i64).rem_euclid(n) as usize;
        let iy = (fy as i64).rem_euclid(n) as usize;
        let (jx, jy) = ((ix + 1) % self.size, (iy + 1) % self.size);
        let v = |a: usize, b: usize| self.values[b * self.size + a];
        let top = v(ix, iy) + (v(jx, iy) - v(ix, iy)) * tx;
        let bottom = v(ix, jy) + (v(jx, jy) - v(ix, jy)) * tx;
        top + (bottom - top) * ty
    }

    /// Fractal sum of `octaves` octaves starting at `freq` lattice cells per unit, in [0, 1].
    pub fn fbm(&self, x: f32, y: f32, freq: f32, octaves: u32) -> f32 {
        let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, freq);
        for o in 0..octaves {
            // Offset each octave so their lattices do not line up.
            let shift = o as f32 * 17.31;
            sum += amp * self.at(x * f + shift, y * f - shift);
            norm += amp;
            amp *= 0.5;
            f *= 2.0;
        }
        sum / norm
    }
}

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}
