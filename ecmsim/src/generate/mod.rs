//! The synthetic laparoscopy benchmark: tissue with folds and vessels, one or two instruments,
//! and an expert trajectory whose final view is fixed by what is visible (the instrument tips
//! centred at a working distance), with the statistics of the paper's Table I.

mod expert;
mod instruments;
mod noise;
mod tissue;

use std::path::Path;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

pub use expert::{MIN_START_CLEARANCE_MM, VIEW_TILT_DEG, WORKING_DISTANCE_MM};

/// The closest the camera is expected to get to the tissue in the benchmark (mm): tissue is
/// sampled densely enough to render without holes at 160×128 from here on.
pub const CLOSEST_WORKING_DISTANCE_MM: f64 = MIN_START_CLEARANCE_MM;

use crate::camera::Intrinsics;
use crate::scene::{Manifest, PlyPoints, Provenance, Scene, SceneError, SceneMeta};
use crate::trajectory::Trajectory;

/// Jitter of the sampling grid as a fraction of a cell: enough to break up grid patterns, small
/// enough that no gap exceeds 1.4 cells (which the renderer's 3×3 fill closes at 160×128 from
/// the closest working distance on).
const GRID_JITTER: f32 = 0.4;

/// Instruments are sampled at this surface density (points/mm²).
const INSTRUMENT_DENSITY: f32 = 14.0;

/// What to generate. Defaults follow the paper (95 scenes, 80 train / 15 test, Table I).
#[derive(Debug, Clone)]
pub struct GenerateConfig {
    /// Number of scenes.
    pub count: usize,
    /// How many of them (the last ones) form the test split.
    pub test: usize,
    /// Master seed; scene i uses a stream derived from (seed, i).
    pub seed: u64,
    /// Mean and standard deviation of the point count.
    pub points: (f64, f64),
    /// Mean and standard deviation of the start-to-end distance (mm).
    pub distance_mm: (f64, f64),
    /// Mean and standard deviation of the duration (s).
    pub duration_s: (f64, f64),
    /// Frame rate of the simulated video (Hz).
    pub frame_rate: f64,
}

impl Default for GenerateConfig {
    fn default() -> Self {
        Self {
            count: 95,
            test: 15,
            seed: 0,
            points: (1.85e5, 0.53e5),
            distance_mm: (7.6, 4.8),
            duration_s: (0.48, 0.31),
            frame_rate: 30.0,
        }
    }
}

/// The source camera of every synthetic scene: 1280×1024, 65° horizontal field of view.
pub fn source_intrinsics() -> Intrinsics {
    Intrinsics {
        fx: 1000.0,
        fy: 1000.0,
        cx: 639.5,
        cy: 511.5,
        width: 1280,
        height: 1024,
    }
}

/// A generated scene before it is written.
#[derive(Debug, Clone)]
pub struct GeneratedScene {
    /// `scene.toml`.
    pub meta: SceneMeta,
    /// The points.
    pub points: PlyPoints,
    /// The raw expert trajectory.
    pub trajectory: Trajectory,
    /// Instrument tips in world coordinates (what the final view centres on).
    pub tips: Vec<Vector3<f64>>,
    /// Index of the first tissue point in `points` (instrument points come first).
    pub first_tissue_point: usize,
    tissue: tissue::Tissue,
}

impl GeneratedScene {
    /// The scene as loading its written folder would give it (named `name`, no folder): for
    /// tests and benchmarks that need no files.
    pub fn into_scene(self, name: impl Into<String>) -> Scene {
        Scene {
            name: name.into(),
            dir: std::path::PathBuf::new(),
            cloud: crate::points::PointCloud::new(&self.points.positions, &self.points.colors),
            meta: self.meta,
            trajectory: self.trajectory,
        }
    }

    /// Height of the tissue surface at (x, y) (mm, world z).
    pub fn tissue_height(&self, x: f64, y: f64) -> f64 {
        self.tissue.height(x as f32, y as f32) as f64
    }
}

/// Collects surface samples.
#[derive(Debug, Default)]
pub struct Sampler {
    /// Positions so far.
    pub positions: Vec<[f32; 3]>,
    /// Colours so far.
    pub colors: Vec<[u8; 3]>,
}

impl Sampler {
    /// Samples an `a`×`b` parameter rectangle with one point per cell of a jittered grid of
    /// `density` cells per unit area (stratified, [`GRID_JITTER`]: no clumps, no large gaps), mapping each
    /// (s, t) through `f` to a position and colour.
    pub fn jittered_grid(
        &mut self,
        rng: &mut impl Rng,
        a: f32,
        b: f32,
        density: f32,
        mut f: impl FnMut(f32, f32) -> (Vector3<f32>, [u8; 3]),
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
                let (p, c) = f(s, t);
                self.positions.push([p.x, p.y, p.z]);
                self.colors.push(c);
            }
        }
    }
}

/// A standard normal sample (Box–Muller).
pub fn normal<R: Rng + ?Sized>(rng: &mut R) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// A normal sample with the given mean and standard deviation, clamped to [lo, hi].
fn clamped_normal(rng: &mut impl Rng, (mean, std): (f64, f64), lo: f64, hi: f64) -> f64 {
    (mean + std * normal(rng) as f64).clamp(lo, hi)
}

/// Generates scene `index` of the set with master seed `seed`.
pub fn generate_scene(cfg: &GenerateConfig, index: usize) -> GeneratedScene {
    let stream = cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (index as u64).wrapping_add(1);
    let mut rng = Pcg64Mcg::seed_from_u64(stream);
    let total = clamped_normal(&mut rng, cfg.points, 0.9e5, 3.3e5) as usize;
    let half_x: f32 = rng.random_range(46.0..54.0);
    let half_y = half_x * 0.95;
    let tissue = tissue::Tissue::random(&mut rng, half_x, half_y);

    // Instruments: tips hover over the middle of the field, towards −y because the expert view
    // is tilted towards +y and sees farther that way.
    let count = if rng.random::<f32>() < 0.5 { 1 } else { 2 };
    let centre = Vector3::new(
        rng.random_range(-12.0..12.0),
        rng.random_range(-16.0..0.0),
        0.0f32,
    );
    let spread: f32 = rng.random_range(6.0..14.0);
    let tools: Vec<instruments::Instrument> = (0..count)
        .map(|k| {
            let side = if count == 1 {
                if rng.random::<bool>() { 1.0 } else { -1.0 }
            } else if k == 0 {
                -1.0
            } else {
                1.0
            };
            let lateral = if count == 1 { 0.0 } else { side * spread * 0.5 };
            let (x, y) = (centre.x + lateral, centre.y + rng.random_range(-3.0..3.0));
            let tip = Vector3::new(x, y, tissue.height(x, y) + rng.random_range(3.0..8.0));
            instruments::Instrument::random(&mut rng, tip, side)
        })
        .collect();
    let tips: Vec<Vector3<f64>> = tools.iter().map(|t| t.tip().cast::<f64>()).collect();
    let aim = tips.iter().sum::<Vector3<f64>>() / tips.len() as f64;
    let end = expert::final_view(&mut rng, &aim);
    let light = end.translation.vector.cast::<f32>();

    let mut sampler = Sampler::default();
    for tool in &tools {
        tool.sample(&mut rng, INSTRUMENT_DENSITY, &light, &mut sampler);
    }
    let first_tissue_point = sampler.positions.len();
    let tissue_points = total.saturating_sub(first_tissue_point).max(total / 2);
    let area = 4.0 * half_x * half_y;
    tissue_grid(
        &mut rng,
        &tissue,
        tissue_points as f32 / area,
        &light,
        &mut sampler,
    );

    let style = expert::MotionStyle {
        distance_mm: clamped_normal(&mut rng, cfg.distance_mm, 1.5, 20.0),
        duration_s: clamped_normal(&mut rng, cfg.duration_s, 0.15, 1.5),
        frame_rate: cfg.frame_rate,
        tremor_mm: 0.06,
        tremor_rad: 0.15f64.to_radians(),
    };
    let trajectory = expert::raw_trajectory(&mut rng, &end, &style, |p| {
        p.z - tissue.height(p.x as f32, p.y as f32) as f64
    });
    let meta = SceneMeta {
        intrinsics: source_intrinsics(),
        near: 1.0,
        far: 250.0,
        frame_rate: cfg.frame_rate,
        provenance: Provenance {
            source: "synthetic".into(),
            generator: Some(format!("ecmsim {}", env!("CARGO_PKG_VERSION"))),
            seed: Some(cfg.seed),
            notes: Some(format!(
                "scene {index}: {count} instrument(s); final view centres the tips at {WORKING_DISTANCE_MM} mm"
            )),
        },
    };
    GeneratedScene {
        meta,
        points: PlyPoints {
            positions: sampler.positions,
            colors: sampler.colors,
        },
        trajectory,
        tips,
        first_tissue_point,
        tissue,
    }
}

fn tissue_grid(
    rng: &mut impl Rng,
    tissue: &tissue::Tissue,
    density: f32,
    light: &Vector3<f32>,
    out: &mut Sampler,
) {
    let (hx, hy) = (tissue.half_x, tissue.half_y);
    out.jittered_grid(rng, 2.0 * hx, 2.0 * hy, density, |s, t| {
        let (x, y) = (s - hx, t - hy);
        let p = Vector3::new(x, y, tissue.height(x, y));
        let n = tissue.normal(x, y);
        (p, instruments::shade(tissue.albedo(x, y), &n, &p, light, 24.0))
    });
}

/// Scene folder name for index `i`.
pub fn scene_name(i: usize) -> String {
    format!("scene-{i:03}")
}

/// Generates and writes a whole set (scenes in parallel) with its manifest; `on_scene` is
/// called once per finished scene (for a progress bar).
pub fn generate_set(
    cfg: &GenerateConfig,
    out: &Path,
    on_scene: impl Fn() + Sync,
) -> Result<Manifest, SceneError> {
    std::fs::create_dir_all(out).map_err(|e| SceneError::io(out, e))?;
    (0..cfg.count).into_par_iter().try_for_each(|i| {
        let g = generate_scene(cfg, i);
        Scene::write(&out.join(scene_name(i)), &g.meta, &g.points, &g.trajectory)?;
        on_scene();
        Ok::<(), SceneError>(())
    })?;
    let names: Vec<String> = (0..cfg.count).map(scene_name).collect();
    let test = cfg.test.min(cfg.count);
    let split_at = cfg.count - test;
    let manifest = Manifest {
        format: 1,
        scenes: names.clone(),
        splits: [
            ("train".to_owned(), names[..split_at].to_vec()),
            ("test".to_owned(), names[split_at..].to_vec()),
        ]
        .into_iter()
        .collect(),
    };
    let path = out.join(crate::scene::MANIFEST_FILE);
    manifest.write(&path).map_err(|e| SceneError::io(&path, e))?;
    Ok(manifest)
}
