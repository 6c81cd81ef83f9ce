//! The tissue surface: a height field with bumps and folds, a textured colour with fat patches
//! and branching vessels, and baked lighting from the laparoscope's light.

use super::normal;
use nalgebra::Vector3;
use rand::Rng;

use super::noise::ValueNoise;

/// Cell size of the vessel mask (mm): finer than the point spacing.
const VESSEL_CELL_MM: f32 = 0.1;

/// A procedural tissue surface `z = height(x, y)` over `[-half_x, half_x] × [-half_y, half_y]`.
#[derive(Debug, Clone)]
pub struct Tissue {
    /// Half extent along x (mm).
    pub half_x: f32,
    /// Half extent along y (mm).
    pub half_y: f32,
    bumps: Vec<(f32, f32, f32, f32)>,
    folds: Vec<(f32, f32, f32, f32, f32)>,
    noise: ValueNoise,
    base: [f32; 3],
    fat: [f32; 3],
    vessel: [f32; 3],
    vessels: VesselMask,
}

impl Tissue {
    /// Draws a random tissue of the given half extents.
    pub fn random(rng: &mut impl Rng, half_x: f32, half_y: f32) -> Self {
        let bumps = (0..rng.random_range(4..9))
            .map(|_| {
                (
                    rng.random_range(-half_x..half_x),
                    rng.random_range(-half_y..half_y),
                    rng.random_range(-6.0..8.0),
                    rng.random_range(8.0..22.0),
                )
            })
            .collect();
        let folds = (0..rng.random_range(2..5))
            .map(|_| {
                let angle: f32 = rng.random_range(0.0..std::f32::consts::PI);
                (
                    angle.cos(),
                    angle.sin(),
                    rng.random_range(0.5..2.0),
                    std::f32::consts::TAU / rng.random_range(16.0..36.0),
                    rng.random_range(0.0..std::f32::consts::TAU),
                )
            })
            .collect();
        // Colours: pink-red mucosa, yellowish fat, dark red vessels, each varied per scene.
        let mut jitter = |c: [f32; 3], s: f32| c.map(|v| (v + normal(rng) * s).clamp(0.0, 255.0));
        let base = jitter([196.0, 92.0, 82.0], 12.0);
        let fat = jitter([222.0, 178.0, 118.0], 10.0);
        let vessel = jitter([118.0, 24.0, 34.0], 8.0);
        let noise = ValueNoise::new(rng, 64);
        let vessels = VesselMask::random(rng, half_x, half_y);
        Self {
            half_x,
            half_y,
            bumps,
            folds,
            noise,
            base,
            fat,
            vessel,
            vessels,
        }
    }

    /// Surface height (mm) at (x, y).
    pub fn height(&self, x: f32, y: f32) -> f32 {
        let mut h = 0.0;
        for &(bx, by, amp, sigma) in &self.bumps {
            let d2 = (x - bx).powi(2) + (y - by).powi(2);
            h += amp * (-d2 / (2.0 * sigma * sigma)).exp();
        }
        for &(dx, dy, amp, k, phase) in &self.folds {
            h += amp * (k * (dx * x + dy * y) + phase).sin();
        }
        h + 0.6 * (self.noise.fbm(x, y, 0.15, 3) - 0.5)
    }

    /// Unit surface normal at (x, y) (pointing up, towards the camera side).
    pub fn normal(&self, x: f32, y: f32) -> Vector3<f32> {
        let e = 0.05;
        let dx = (self.height(x + e, y) - self.height(x - e, y)) / (2.0 * e);
        let dy = (self.height(x, y + e) - self.height(x, y - e)) / (2.0 * e);
        Vector3::new(-dx, -dy, 1.0).normalize()
    }

    /// Albedo at (x, y) before lighting, in 0..255.
    pub fn albedo(&self, x: f32, y: f32) -> [f32; 3] {
        let grain = self.noise.fbm(x + 100.0, y - 50.0, 0.6, 4);
        let patches = self.noise.fbm(x - 300.0, y + 200.0, 0.06, 3);
        let fat = ((patches - 0.58) * 8.0).clamp(0.0, 1.0);
        let mut c: [f32; 3] = std::array::from_fn(|k| self.base[k] + (self.fat[k] - self.base[k]) * fat);
        let brightness = 0.82 + 0.3 * grain;
        c = c.map(|v| v * brightness);
        let v = self.vessels.coverage(x, y);
        std::array::from_fn(|k| c[k] + (self.vessel[k] - c[k]) * v)
    }
}

/// Branching vessels rasterized into a coverage mask over the tissue.
#[derive(Debug, Clone)]
struct VesselMask {
    nx: usize,
    ny: usize,
    x0: f32,
    y0: f32,
    cells: Vec<u8>,
}

impl VesselMask {
    fn random(rng: &mut impl Rng, half_x: f32, half_y: f32) -> Self {
        let nx = (2.0 * half_x / VESSEL_CELL_MM).ceil() as usize + 1;
        let ny = (2.0 * half_y / VESSEL_CELL_MM).ceil() as usize + 1;
        let mut mask = Self {
            nx,
            ny,
            x0: -half_x,
            y0: -half_y,
            cells: vec![0; nx * ny],
        };
        let mut stack: Vec<(f32, f32, f32, f32, u32)> = (0..rng.random_range(3..7))
            .map(|_| {
                (
                    rng.random_range(-half_x..half_x),
                    rng.random_range(-half_y..half_y),
                    rng.random_range(0.0..std::f32::consts::TAU),
                    rng.random_range(0.5..1.1),
                    0,
                )
            })
            .collect();
        // Random walks that turn smoothly, thin out, and branch.
        while let Some((mut x, mut y, mut heading, mut width, depth)) = stack.pop() {
            let steps = rng.random_range(40..140);
            for _ in 0..steps {
                let (nx, ny) = (x + heading.cos() * 0.5, y + heading.sin() * 0.5);
                mask.stamp_segment((x, y), (nx, ny), width * 0.5);
                (x, y) = (nx, ny);
                heading += normal(rng) * 0.15;
                width *= 0.995;
                if depth < 3 && rng.random::<f32>() < 0.025 {
                    let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
                    stack.push((
                        x,
                        y,
                        heading + side * rng.random_range(0.4..1.1),
                        width * 0.7,
                        depth + 1,
                    ));
                }
                if x.abs() > half_x || y.abs() > half_y || width < 0.15 {
                    break;
                }
            }
        }
        mask
    }

    fn stamp_segment(&mut self, a: (f32, f32), b: (f32, f32), radius: f32) {
        let r = radius + VESSEL_CELL_MM;
        let (lo_x, hi_x) = (a.0.min(b.0) - r, a.0.max(b.0) + r);
        let (lo_y, hi_y) = (a.1.min(b.1) - r, a.1.max(b.1) + r);
        let cell = |v: f32, o: f32, n: usize| (((v - o) / VESSEL_CELL_MM).max(0.0) as usize).min(n - 1);
        let (ab_x, ab_y) = (b.0 - a.0, b.1 - a.1);
        let len2 = (ab_x * ab_x + ab_y * ab_y).max(1e-12);
        for j in cell(lo_y, self.y0, self.ny)..=cell(hi_y, self.y0, self.ny) {
            for i in cell(lo_x, self.x0, self.nx)..=cell(hi_x, self.x0, self.nx) {
                let (px, py) = (
                    self.x0 + i as f32 * VESSEL_CELL_MM,
                    self.y0 + j as f32 * VESSEL_CELL_MM,
                );
                let t = (((px - a.0) * ab_x + (py - a.1) * ab_y) / len2).clamp(0.0, 1.0);
                let d = ((px - a.0 - t * ab_x).powi(2) + (py - a.1 - t * ab_y).powi(2)).sqrt();
                // Soft edge over one cell, so vessels are anti-aliased.
                let cover = ((radius - d) / VESSEL_CELL_MM + 0.5).clamp(0.0, 1.0);
                let c = &mut self.cells[j * self.nx + i];
                *c = (*c).max((cover * 255.0) as u8);
            }
        }
    }

    fn coverage(&self, x: f32, y: f32) -> f32 {
        let i = ((x - self.x0) / VESSEL_CELL_MM).round();
        let j = ((y - self.y0) / VESSEL_CELL_MM).round();
        if i < 0.0 || j < 0.0 || i as usize >= self.nx || j as usize >= self.ny {
            return 0.0;
        }
        self.cells[j as usize * self.nx + i as usize] as f32 / 255.0
    }
}
