//! Surface samples before lighting, and lighting baked the way a reconstruction would see it:
//! averaged over the camera positions of the frames it merges.

use nalgebra::Vector3;
use rand::Rng;

/// One surface sample: where, which way it faces, and its unlit colour.
#[derive(Debug, Clone, Copy)]
pub struct Surfel {
    /// Position (mm, world).
    pub position: Vector3<f32>,
    /// Unit normal.
    pub normal: Vector3<f32>,
    /// Albedo in 0..255.
    pub albedo: [f32; 3],
    /// Exponent of the wet highlight (higher: smaller, sharper).
    pub shininess: f32,
}

/// Collects surface samples.
#[derive(Debug, Default, Clone)]
pub struct Sampler {
    /// The samples so far.
    pub surfels: Vec<Surfel>,
}

/// Jitter of the sampling grid as a fraction of a cell: enough to break up grid patterns, small
/// enough that no gap exceeds 1.4 cells (which the renderer's 3×3 fill closes at 160×128 from
/// the closest working distance on).
const GRID_JITTER: f32 = 0.4;

impl Sampler {
    /// Samples an `a`×`b` parameter rectangle with one point per cell of a jittered grid of
    /// `density` cells per unit area (stratified, [`GRID_JITTER`]: no clumps, no large gaps),
    /// mapping each (s, t) through `f` to a surfel.
    pub fn jittered_grid(
        &mut self,
        rng: &mut impl Rng,
        a: f32,
        b: f32,
        density: f32,
        mut f: impl FnMut(f32, f32) -> Surfel,
    ) {
        let cell = 1.0 / density.sqrt();
        let (na, nb) = (
            (a / cell).ceil().max(1.0) as usize,
            (b / cell).ceil().max(1.0) as usize,
        );
        let (ca, cb) = (a / na as f32, b / nb as f32);
        for i in 0..na {
            for j in 0..nb {
                let s = (i as f32 + 0.5 + GRID_JITTER * (rng.random::<f32>() - 0.5)) * ca;
                let t = (j as f32 + 0.5 + GRID_JITTER * (rng.random::<f32>() - 0.5)) * cb;
                self.surfels.push(f(s, t));
            }
        }
    }

    /// Positions as stored in PLY.
    pub fn positions(&self) -> Vec<[f32; 3]> {
        self.surfels.iter().map(|s| s.position.into()).collect()
    }

    /// Colours lit by a point light at each of `lights` in turn, averaged (rayon over points).
    pub fn colors(&self, lights: &[Vector3<f32>]) -> Vec<[u8; 3]> {
        use rayon::prelude::*;
        self.surfels.par_iter().map(|s| shade(s, lights)).collect()
    }
}

/// The colour of `s` under a point light at the laparoscope, averaged over `lights`: ambient +
/// Lambert + a wet specular highlight (light and eye coincide, so the half vector is the light
/// direction). Averaging radiance, not colours, is what fusing frames taken along a path does.
pub fn shade(s: &Surfel, lights: &[Vector3<f32>]) -> [u8; 3] {
    let (mut diffuse, mut spec) = (0.0f32, 0.0f32);
    for light in lights {
        let lambert = s.normal.dot(&(light - s.position).normalize()).abs();
        diffuse += 0.3 + 0.75 * lambert;
        spec += 110.0 * lambert.powf(s.shininess);
    }
    let n = lights.len().max(1) as f32;
    s.albedo
        .map(|a| (a * diffuse / n + spec / n).clamp(0.0, 255.0) as u8)
}
