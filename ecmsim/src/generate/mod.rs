//! The synthetic laparoscopy benchmark (scene-set format 2): tissue with folds and vessels, one
//! or two instruments entering from the bottom of the view (the baseball-diamond port layout),
//! and an expert trajectory whose final view is the fixed point of the view rule
//! ([`crate::view_goal`]), so that what the camera sees determines the goal; Table I's
//! statistics as in the paper.

mod expert;
mod goal;
mod instruments;
mod noise;
mod shading;
mod tissue;

use std::path::Path;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

pub use expert::MIN_START_CLEARANCE_MM;
pub use goal::{GoalRuleError, RuleCamera};
pub use shading::{Sampler, Surfel};

/// The closest the camera is expected to get to the tissue in the benchmark (mm): tissue is
/// sampled densely enough to render without holes at 160×128 from here on.
pub const CLOSEST_WORKING_DISTANCE_MM: f64 = MIN_START_CLEARANCE_MM;

/// The expert starts where the aim (the tips' mean) projects within this fraction of the
/// image's half width and half height of the centre: the goal content is in view from the start.
pub const START_VIEW_MARGIN: f64 = 0.7;

/// The rule's correction at the scored goal (the preprocessed expert endpoint) may be at most
/// this (mm, and the same number in degrees); larger ones redraw the scene.
pub const GOAL_TOLERANCE: f64 = 0.25;

use crate::augment::{PreprocessConfig, expert_demonstration};
use crate::camera::Intrinsics;
use crate::points::PointCloud;
use crate::pose::Pose;
use crate::scene::{Manifest, PlyPoints, Provenance, Scene, SceneError, SceneMeta};
use crate::trajectory::Trajectory;
use crate::view_goal::correction;

/// Instruments are sampled at this surface density (points/mm²).
const INSTRUMENT_DENSITY: f32 = 14.0;

/// Draws of one scene before generation gives up (each failed draw is a redraw).
const MAX_DRAWS: usize = 64;

/// What to generate. Defaults follow the paper (95 scenes, 80 train / 15 test, Table I).
#[derive(Debug, Clone)]
pub struct GenerateConfig {
    /// Number of scenes.
    pub count: usize,
    /// How many of them (after the training scenes) form the `test` split.
    pub test: usize,
    /// How many of them (the last ones) form the `test-large` split.
    pub test_large: usize,
    /// Scenes of the `val` split, written after the `count` others (`val-000`, …) and drawn from
    /// a stream of their own: adding them changes no other scene, and none of them is a scene
    /// that a larger `count` would give.
    pub val: usize,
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
            test_large: 0,
            val: 0,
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
    /// The raw expert trajectory (quaternions unit to ~1e-8, as written; the TUM reader and
    /// [`GeneratedScene::into_scene`] renormalize them).
    pub trajectory: Trajectory,
    /// Instrument tips in world coordinates (what the final view centres on).
    pub tips: Vec<Vector3<f64>>,
    /// Index of the first tissue point in `points` (instrument points come first).
    pub first_tissue_point: usize,
    /// Draws rejected before this one (the view rule could not be computed).
    pub redraws: usize,
    /// The rule's correction at the scored goal (mm, rad): how exactly the view fixes it.
    pub goal_residual: (f64, f64),
    tissue: tissue::Tissue,
}

impl GeneratedScene {
    /// The scene as loading its written folder would give it (named `name`, no folder): for
    /// tests and benchmarks that need no files.
    pub fn into_scene(self, name: impl Into<String>) -> Scene {
        // Like the TUM reader, which renormalizes nearly unit quaternions: the fixed point's
        // rotations are unit only to ~1e-8 (they start from an f32 tissue normal).
        let mut trajectory = self.trajectory;
        for pose in &mut trajectory.poses {
            pose.rotation = nalgebra::UnitQuaternion::new_normalize(pose.rotation.into_inner());
        }
        Scene {
            name: name.into(),
            dir: std::path::PathBuf::new(),
            cloud: PointCloud::new(&self.points.positions, &self.points.colors),
            meta: self.meta,
            trajectory,
        }
    }

    /// Height of the tissue surface at (x, y) (mm, world z).
    pub fn tissue_height(&self, x: f64, y: f64) -> f64 {
        self.tissue.height(x as f32, y as f32) as f64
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

/// Salt of the `val` scenes' random streams, apart from every index of the other scenes'.
const VAL_STREAM: u64 = 0x5641_4C5F_5350_4C54;

/// Generates scene `index` of the set with master seed `seed`: the first draw for which the view
/// rule fixes the goal (others are redrawn and counted in [`GeneratedScene::redraws`]). Indices
/// from `cfg.count` on are the `val` scenes (`index − count` in their own stream).
///
/// # Panics
/// When [`MAX_DRAWS`] draws in a row fail, which means the generator itself is broken.
pub fn generate_scene(cfg: &GenerateConfig, index: usize) -> GeneratedScene {
    let mut last = None;
    for draw in 0..MAX_DRAWS {
        match draw_scene(cfg, index, draw) {
            Ok(mut g) => {
                g.redraws = draw;
                return g;
            }
            Err(e) => {
                tracing::debug!("scene {index} draw {draw} redrawn: {e}");
                last = Some(e)
            }
        }
    }
    panic!("scene {index}: no draw satisfies the view rule in {MAX_DRAWS} tries (last: {last:?})");
}

/// One draw of scene `index`.
fn draw_scene(cfg: &GenerateConfig, index: usize, draw: usize) -> Result<GeneratedScene, GoalRuleError> {
    let (salt, k) = if index < cfg.count {
        (0, index)
    } else {
        (VAL_STREAM, index - cfg.count)
    };
    let stream = cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ salt
        ^ (k as u64).wrapping_add(1)
        ^ (draw as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
    let mut rng = Pcg64Mcg::seed_from_u64(stream);
    let total = clamped_normal(&mut rng, cfg.points, 0.9e5, 3.3e5) as usize;
    let half_x: f32 = rng.random_range(46.0..54.0);
    let half_y = half_x * 0.95;
    let tissue = tissue::Tissue::random(&mut rng, half_x, half_y);

    // Ports in a baseball-diamond layout: seen from the goal, the instruments come in from the
    // bottom edge, from the lower left and the lower right. `down` is that bottom's direction
    // on the tissue, random per scene so that nothing world-fixed tells where the goal is.
    let count = if rng.random::<f32>() < 0.5 { 1 } else { 2 };
    let heading: f32 = rng.random_range(0.0..std::f32::consts::TAU);
    let down = Vector3::new(heading.cos(), heading.sin(), 0.0);
    let right = -down.cross(&Vector3::z());
    let centre = Vector3::new(rng.random_range(-8.0..8.0), rng.random_range(-8.0..8.0), 0.0f32);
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
            let at = centre + right * lateral + down * rng.random_range(-3.0..3.0);
            let tip = Vector3::new(at.x, at.y, tissue.height(at.x, at.y) + rng.random_range(3.0..8.0));
            let splay: f32 = rng.random_range(20f32..60.0).to_radians();
            let horizontal = down * splay.cos() + right * (side * splay.sin());
            instruments::Instrument::random(&mut rng, tip, horizontal)
        })
        .collect();
    let tips: Vec<Vector3<f64>> = tools.iter().map(|t| t.tip().cast::<f64>()).collect();
    let aim = tips.iter().sum::<Vector3<f64>>() / tips.len() as f64;

    let mut sampler = Sampler::default();
    for tool in &tools {
        tool.sample(&mut rng, INSTRUMENT_DENSITY, &mut sampler);
    }
    let first_tissue_point = sampler.surfels.len();
    let tissue_points = total.saturating_sub(first_tissue_point).max(total / 2);
    let area = 4.0 * half_x * half_y;
    tissue_grid(&mut rng, &tissue, tissue_points as f32 / area, &mut sampler);
    let positions = sampler.positions();

    let style = expert::MotionStyle {
        distance_mm: clamped_normal(&mut rng, cfg.distance_mm, 1.5, 20.0),
        duration_s: clamped_normal(&mut rng, cfg.duration_s, 0.15, 1.5),
        frame_rate: cfg.frame_rate,
        tremor_mm: 0.06,
        tremor_rad: 0.15f64.to_radians(),
    };
    let intrinsics = source_intrinsics();
    let (near, far) = (1.0, 250.0);
    let camera_for = |colors: &[[u8; 3]]| {
        RuleCamera::new(
            PointCloud::new(&positions, colors),
            &intrinsics,
            near as f32,
            far as f32,
        )
    };
    let accept_start = |start: &Pose| {
        let centre = start.translation.vector;
        if centre.z - (tissue.height(centre.x as f32, centre.y as f32) as f64) < MIN_START_CLEARANCE_MM {
            return false;
        }
        let p = start.inverse_transform_point(&aim.into()).coords;
        let (u, v) = intrinsics.project(&p);
        let (hw, hh) = (intrinsics.width as f64 / 2.0, intrinsics.height as f64 / 2.0);
        p.z > 0.0
            && ((u - intrinsics.cx) / hw).abs() < START_VIEW_MARGIN
            && ((v - intrinsics.cy) / hh).abs() < START_VIEW_MARGIN
    };

    // The scored goal is the *preprocessed* expert endpoint (smoothing moves it by up to a
    // millimetre), and the colours depend on the path through its light; so the raw end is
    // corrected until the rule holds at the scored goal, with the final colours.
    let shafts: Vec<Vector3<f64>> = tools.iter().map(|t| t.axis.cast::<f64>()).collect();
    let n = tissue.normal(aim.x as f32, aim.y as f32).cast::<f64>();
    let guess = goal::initial_guess(&aim, &n, &shafts);
    let mut end = camera_for(&sampler.colors(&[guess.translation.vector.cast::<f32>()]))
        .fixed_point(&guess, count)?
        .0;
    /// A candidate raw path, its colours and the rule's correction at its scored goal.
    type Candidate = (Trajectory, Vec<[u8; 3]>, (f64, f64));
    let mut best: Option<Candidate> = None;
    for _ in 0..goal::MAX_ITERATIONS {
        let mut path_rng = rng.clone();
        let trajectory = expert::raw_trajectory(&mut path_rng, &end, &style, accept_start)
            .ok_or(GoalRuleError::NoStart)?;
        let lights: Vec<Vector3<f32>> = trajectory
            .poses
            .iter()
            .map(|p| p.translation.vector.cast::<f32>())
            .collect();
        let colors = sampler.colors(&lights);
        let scored = *expert_demonstration(&trajectory, &PreprocessConfig::default())
            .map_err(|_| GoalRuleError::NoStart)?
            .endpoint();
        let mut camera = camera_for(&colors);
        let e = camera.estimate(&scored, count, "goal")?;
        let residual = correction(&e);
        if best
            .as_ref()
            .is_none_or(|b| residual.0 + residual.1.to_degrees() < b.2.0 + b.2.1.to_degrees())
        {
            camera.estimate(&trajectory.poses[0], count, "start")?;
            best = Some((trajectory, colors, residual));
        }
        if residual.0 < goal::CONVERGED && residual.1.to_degrees() < goal::CONVERGED {
            break;
        }
        // Move the raw end so that the scored goal moves onto the rule's goal.
        // (Renormalized: the smoothed endpoint's quaternion is unit only to ~1e-3.)
        end = scored * e.camera_from_goal * scored.inverse() * end;
        end.rotation = nalgebra::UnitQuaternion::new_normalize(end.rotation.into_inner());
    }
    let (trajectory, colors, goal_residual) = best.expect("at least one iteration");
    if goal_residual.0 > GOAL_TOLERANCE || goal_residual.1.to_degrees() > GOAL_TOLERANCE {
        return Err(GoalRuleError::NoFixedPoint {
            mm: goal_residual.0,
            deg: goal_residual.1.to_degrees(),
        });
    }
    let meta = SceneMeta {
        intrinsics,
        near,
        far,
        frame_rate: cfg.frame_rate,
        provenance: Provenance {
            source: "synthetic".into(),
            generator: Some(format!("ecmsim {}", env!("CARGO_PKG_VERSION"))),
            seed: Some(cfg.seed),
            notes: Some(format!(
                "{} (draw {draw}): {count} instrument(s); final view = the view rule's fixed point (tips at {} mm)",
                if salt == 0 {
                    format!("scene {k}")
                } else {
                    format!("val scene {k}")
                },
                crate::view_goal::WORKING_DISTANCE_MM
            )),
        },
    };
    Ok(GeneratedScene {
        meta,
        points: PlyPoints { positions, colors },
        trajectory,
        tips,
        first_tissue_point,
        redraws: 0,
        goal_residual,
        tissue,
    })
}

fn tissue_grid(rng: &mut impl Rng, tissue: &tissue::Tissue, density: f32, out: &mut Sampler) {
    let (hx, hy) = (tissue.half_x, tissue.half_y);
    out.jittered_grid(rng, 2.0 * hx, 2.0 * hy, density, |s, t| {
        let (x, y) = (s - hx, t - hy);
        Surfel {
            position: Vector3::new(x, y, tissue.height(x, y)),
            normal: tissue.normal(x, y),
            albedo: tissue.albedo(x, y),
            shininess: 24.0,
        }
    });
}

/// Scene folder name for index `i`.
pub fn scene_name(i: usize) -> String {
    format!("scene-{i:03}")
}

/// Folder name of scene `i` of a set of `cfg`: `scene-NNN`, or `val-NNN` past `cfg.count`.
pub fn set_scene_name(cfg: &GenerateConfig, i: usize) -> String {
    if i < cfg.count {
        scene_name(i)
    } else {
        format!("val-{:03}", i - cfg.count)
    }
}

/// What [`generate_set`] did.
#[derive(Debug, Clone)]
pub struct SetSummary {
    /// The manifest written.
    pub manifest: Manifest,
    /// Draws rejected because the view rule could not be computed, over all scenes.
    pub redraws: usize,
    /// Largest correction the rule asks for at a scored goal (mm, degrees).
    pub worst_goal_residual: (f64, f64),
}

/// Generates and writes a whole set (scenes in parallel) with its manifest; `on_scene` is
/// called once per finished scene (for a progress bar).
pub fn generate_set(
    cfg: &GenerateConfig,
    out: &Path,
    on_scene: impl Fn() + Sync,
) -> Result<SetSummary, SceneError> {
    std::fs::create_dir_all(out).map_err(|e| SceneError::io(out, e))?;
    let per_scene = (0..cfg.count + cfg.val)
        .into_par_iter()
        .map(|i| {
            let g = generate_scene(cfg, i);
            Scene::write(
                &out.join(set_scene_name(cfg, i)),
                &g.meta,
                &g.points,
                &g.trajectory,
            )?;
            on_scene();
            Ok::<_, SceneError>((g.redraws, g.goal_residual))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let names: Vec<String> = (0..cfg.count + cfg.val).map(|i| set_scene_name(cfg, i)).collect();
    let large = cfg.test_large.min(cfg.count);
    let test = cfg.test.min(cfg.count - large);
    let (a, b) = (cfg.count - large - test, cfg.count - large);
    let mut splits: std::collections::BTreeMap<String, Vec<String>> = [
        ("train".to_owned(), names[..a].to_vec()),
        ("test".to_owned(), names[a..b].to_vec()),
    ]
    .into_iter()
    .collect();
    if large > 0 {
        splits.insert("test-large".to_owned(), names[b..cfg.count].to_vec());
    }
    if cfg.val > 0 {
        splits.insert("val".to_owned(), names[cfg.count..].to_vec());
    }
    let manifest = Manifest {
        format: crate::scene::SCENE_SET_FORMAT,
        scenes: names,
        splits,
    };
    let path = out.join(crate::scene::MANIFEST_FILE);
    manifest.write(&path).map_err(|e| SceneError::io(&path, e))?;
    Ok(SetSummary {
        manifest,
        redraws: per_scene.iter().map(|r| r.0).sum(),
        worst_goal_residual: per_scene.iter().fold((0.0, 0.0), |w, r| {
            (f64::max(w.0, r.1.0), f64::max(w.1, r.1.1.to_degrees()))
        }),
    })
}
