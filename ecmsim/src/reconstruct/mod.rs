//! Scenes from RGB-D video, as the paper builds them: each frame's depth back-projected, its
//! camera pose found by frame-to-model point-to-plane ICP (the first frame defines the world),
//! and all frames fused into one static coloured cloud, whose poses are the expert trajectory.
//!
//! - `checks`: which frames to trust (depth present and in range, ICP converged);
//! - `frame`: back-projection with validity masks, normals from the depth map;
//! - `icp`: the alignment, coarse to fine, Huber-weighted, against a k-d tree of the model;
//! - `fusion`: voxel averaging to a point budget, statistical outlier removal;
//! - `views`: multi-view consistency, which drops fused points the other frames' depth contradicts;
//! - `neighbours`: the outlier test's k-nearest-neighbour distances, from a grid of cells;
//! - `voxel`: the cell keys and their hasher, which `fusion` and `neighbours` share;
//! - `eval`: ATE/RPE against ground truth, chamfer distance between clouds.

pub mod checks;
pub mod eval;
pub mod frame;
pub mod fusion;
pub mod icp;
pub mod neighbours;
pub mod views;
mod voxel;

use nalgebra::Vector3;

use crate::pose::Pose;
use crate::rgbd::{RgbdClip, RgbdError};
use crate::trajectory::Trajectory;
use checks::{AlignmentCheck, DepthStats, FrameChecks, Skip, likely_units_per_mm};
use frame::back_project;
use fusion::{Carries, Fused, VoxelGrid, remove_outliers};
use icp::{IcpConfig, Model, align};
use views::{ViewCheck, ViewSet};

/// Settings of a reconstruction.
#[derive(Debug, Clone, PartialEq)]
pub struct ReconstructConfig {
    /// Depths outside `[near_mm, far_mm]` are not measurements.
    pub near_mm: f64,
    /// See `near_mm`.
    pub far_mm: f64,
    /// No normal across a depth step larger than this (mm): an occlusion edge.
    pub edge_mm: f64,
    /// The alignment.
    pub icp: IcpConfig,
    /// Voxel of the model frames are aligned to (mm).
    pub model_voxel_mm: f64,
    /// The model's k-d tree is rebuilt every this many frames (1: before every frame). The
    /// frames in between align to a model a few frames old, which still overlaps them.
    pub model_every: usize,
    /// Voxel the fused cloud starts from, before it is coarsened to the budget (mm).
    pub fusion_voxel_mm: f64,
    /// Points in the scene at most (Table I's scenes have about 1.9e5).
    pub point_budget: usize,
    /// Neighbours of the outlier test.
    pub outlier_neighbours: usize,
    /// Standard deviations above the mean neighbour distance that make an outlier.
    pub outlier_std: f64,
    /// Fused points that too few kept frames' depth maps agree with are dropped (off by default).
    pub views: ViewCheck,
    /// Which frames are skipped, and how many may be.
    pub checks: FrameChecks,
}

impl Default for ReconstructConfig {
    fn default() -> Self {
        ReconstructConfig {
            near_mm: 1.0,
            far_mm: 250.0,
            edge_mm: 2.0,
            icp: IcpConfig::default(),
            model_voxel_mm: 0.5,
            model_every: 1,
            fusion_voxel_mm: 0.2,
            point_budget: 190_000,
            outlier_neighbours: 8,
            outlier_std: 2.0,
            views: ViewCheck::default(),
            checks: FrameChecks::default(),
        }
    }
}

/// How one frame went.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FrameReport {
    /// Why the frame was left out of the scene and the trajectory (`None`: it is in both).
    pub skipped: Option<Skip>,
    /// Frame index in the clip.
    pub frame: usize,
    /// Its (depth) timestamp (s).
    pub time: f64,
    /// Valid points of the frame.
    pub points: usize,
    /// RMS point-to-plane residual of the inliers at the finest level (mm; 0 for frame 0).
    pub residual_mm: f64,
    /// Inliers over the points tried at the finest level (1 for frame 0).
    pub inlier_ratio: f64,
    /// ICP iterations, all levels.
    pub iterations: usize,
}

/// A reconstructed scene.
#[derive(Debug, Clone)]
pub struct Reconstruction {
    /// The fused cloud (world = the first frame's camera; mm).
    pub positions: Vec<[f32; 3]>,
    /// Its colours.
    pub colors: Vec<[u8; 3]>,
    /// The camera path: one `world_from_camera` per kept frame, at the depth timestamps.
    pub trajectory: Trajectory,
    /// The frames of the trajectory, by index in the clip (all but the skipped ones). The first
    /// is the world's frame.
    pub kept: Vec<usize>,
    /// Per-frame reports.
    pub frames: Vec<FrameReport>,
    /// Voxel size the budget needed (mm).
    pub voxel_mm: f64,
    /// Points the outlier test removed.
    pub outliers_removed: usize,
    /// Points removed because too few depth maps agreed with them (`ReconstructConfig::views`).
    pub unconfirmed_removed: usize,
}

fn add_frame(grid: &mut VoxelGrid, pose: &Pose, f: &frame::FramePoints) {
    // A rotation matrix costs less per point than rotating by the quaternion.
    let r = pose.rotation.to_rotation_matrix();
    let t = pose.translation.vector;
    for ((p, n), c) in f.positions.iter().zip(&f.normals).zip(&f.colors) {
        grid.add(r * p + t, r * n, *c);
    }
}

fn model_of(grid: &VoxelGrid) -> Model {
    let Fused {
        positions, normals, ..
    } = grid.means();
    let (p, n): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) = positions
        .into_iter()
        .zip(normals)
        .filter(|(_, n)| *n != Vector3::zeros())
        .unzip();
    Model::new(p, n)
}

/// The next pose if the camera keeps its last motion (identity for the first frame); `gap` is
/// the frames from the last pose to the next over those from the one before to the last (1
/// unless frames were skipped), and scales the motion.
///
/// Renormalized: this composes three rotations per frame, one an inverse (which nalgebra takes as
/// the conjugate), so an error in a quaternion's norm is cubed each frame; without it, a 36-frame
/// clip's last rotation came out with norm 0.9986, and loading the trajectory failed.
fn constant_velocity(poses: &[Pose], gap: f64) -> Pose {
    let mut next = match poses {
        [] => Pose::identity(),
        [only] => *only,
        [.., before, last] => {
            let motion = before.inverse() * last;
            if gap == 1.0 {
                last * motion
            } else {
                let scaled = Pose::from_parts(
                    (motion.translation.vector * gap).into(),
                    motion.rotation.powf(gap),
                );
                last * scaled
            }
        }
    };
    next.rotation.renormalize();
    next
}

/// A frame read and back-projected, with what its depth map measured.
struct Loaded {
    points: frame::FramePoints,
    depth: DepthStats,
    /// The measured depths (mm; 0 where out of range or masked), kept for the view check only.
    depth_mm: Option<Vec<f32>>,
}

/// The error for a clip whose first measured frame has its depths mostly out of range.
fn depth_scale_error(clip: &RgbdClip, i: usize, d: &DepthStats, cfg: &ReconstructConfig) -> RgbdError {
    let units = clip.camera.depth_units_per_mm;
    let hint = likely_units_per_mm(d.median_mm, units, cfg.near_mm, cfg.far_mm).map_or(String::new(), |u| {
        format!(
            "; with depth_units_per_mm = {u} the median would be {:.1} mm",
            d.median_mm * units / u
        )
    });
    RgbdError::DepthScale {
        path: clip.frames[i].depth.clone(),
        frame: i,
        message: format!(
            "median depth {:.3} mm, and {:.0} % of the measured pixels within [{}, {}] mm: is \
             intrinsics.toml's depth_units_per_mm = {units} right (or --near/--far){hint}",
            d.median_mm,
            100.0 * d.in_range as f64 / d.measured.max(1) as f64,
            cfg.near_mm,
            cfg.far_mm
        ),
    }
}

/// The error for a clip with too many frames skipped, naming the first few.
fn skipped_error(clip: &RgbdClip, reports: &[FrameReport], cfg: &ReconstructConfig) -> RgbdError {
    let skipped: Vec<&FrameReport> = reports.iter().filter(|r| r.skipped.is_some()).collect();
    let listed: Vec<String> = skipped
        .iter()
        .take(5)
        .map(|r| {
            let reason = r.skipped.as_ref().expect("a skipped frame");
            format!(
                "frame {} ({}): {reason}",
                r.frame,
                clip.frames[r.frame].depth.display()
            )
        })
        .collect();
    let kept = reports.len() - skipped.len();
    RgbdError::Frames {
        dir: clip.dir.clone(),
        message: format!(
            "{} of {} frames skipped ({kept} kept; at most {:.0} % may be, and two must be kept), so no scene \
             is written; {}{}",
            skipped.len(),
            reports.len(),
            100.0 * cfg.checks.max_skipped_fraction,
            listed.join("; "),
            if skipped.len() > listed.len() { "; …" } else { "" }
        ),
    }
}

/// Reconstructs a clip; `progress` sees each frame's report as it is done.
///
/// A frame whose depth is missing or implausible, or whose alignment fails the checks
/// (`ReconstructConfig::checks`), is skipped: it is in neither the scene nor the trajectory, and
/// the next frame is aligned as if it had not been there. The first kept frame defines the
/// world. If the first frame with measurements has its depths mostly out of range, the depth
/// scale is wrong and the run stops; if too many frames are skipped, it fails rather than
/// return a scene built from the rest.
pub fn reconstruct(
    clip: &RgbdClip,
    cfg: &ReconstructConfig,
    mut progress: impl FnMut(&FrameReport),
) -> Result<Reconstruction, RgbdError> {
    let k = clip.camera.intrinsics;
    // A frame whose images cannot be read (a corrupt PNG, another size, depth that is not 16-bit
    // grey, a missing file) is skipped with the file and the reason, like any untrusted frame.
    let load = |i: usize| -> Result<Loaded, Skip> {
        let images = clip.read_frame(i).map_err(|e| {
            let (file, message) = e
                .frame_file_problem()
                .map(|(p, m)| (p.to_owned(), m))
                .unwrap_or_else(|| (clip.frames[i].depth.clone(), e.to_string()));
            Skip::Image { file, message }
        })?;
        let depth = DepthStats::of(&images.depth_mm, cfg.near_mm, cfg.far_mm, &cfg.checks);
        let points = back_project(
            &k,
            &images.rgb,
            &images.depth_mm,
            images.mask.as_deref(),
            cfg.near_mm,
            cfg.far_mm,
            cfg.edge_mm,
        );
        let depth_mm = (cfg.views.min_agreement > 0.0).then(|| {
            let mut d = images.depth_mm;
            for i in 0..d.len() {
                if !frame::measured(&d, images.mask.as_deref(), cfg.near_mm, cfg.far_mm, i) {
                    d[i] = 0.0;
                }
            }
            d
        });
        Ok(Loaded {
            points,
            depth,
            depth_mm,
        })
    };
    let n = clip.frames.len();
    let mut model_grid = VoxelGrid::new(cfg.model_voxel_mm, Carries::Normals);
    let mut fusion_grid = VoxelGrid::new(cfg.fusion_voxel_mm, Carries::Colours);
    let mut model: Option<(Model, usize)> = None; // and the first frame it was built for
    let mut poses: Vec<Pose> = Vec::with_capacity(n);
    let mut kept: Vec<usize> = Vec::with_capacity(n);
    let mut reports = Vec::with_capacity(n);
    let mut alignments = AlignmentCheck::default();
    let mut views = ViewSet::new(cfg.views.max_views);
    let mut scale_checked = false;
    let mut next = (n > 0).then(|| load(0));
    // A frame fused into the scene's grid while the next one is aligned: ICP needs only the model.
    let mut pending: Option<(Pose, frame::FramePoints)> = None;
    for i in 0..n {
        let Loaded {
            points,
            depth,
            depth_mm,
        } = match next.take().expect("frame i was loaded") {
            Ok(loaded) => loaded,
            Err(skip) => {
                let report = FrameReport {
                    skipped: Some(skip),
                    frame: i,
                    time: clip.frames[i].depth_time,
                    points: 0,
                    residual_mm: 0.0,
                    inlier_ratio: 0.0,
                    iterations: 0,
                };
                // The read of the next frame is not overlapped with an alignment here.
                if let Some((pose, last)) = pending.take() {
                    add_frame(&mut fusion_grid, &pose, &last);
                }
                next = (i + 1 < n).then(|| load(i + 1));
                progress(&report);
                reports.push(report);
                continue;
            }
        };
        if !scale_checked && depth.has_measurements(&cfg.checks) {
            if !depth.plausible(&cfg.checks) {
                return Err(depth_scale_error(clip, i, &depth, cfg));
            }
            scale_checked = true;
        }
        let mut report = FrameReport {
            skipped: depth.check(points.len(), &cfg.checks),
            frame: i,
            time: clip.frames[i].depth_time,
            points: points.len(),
            residual_mm: 0.0,
            inlier_ratio: 1.0,
            iterations: 0,
        };
        let gap = match kept[..] {
            [.., before, last] => (i - last) as f64 / (last - before) as f64,
            _ => 1.0,
        };
        let guess = constant_velocity(&poses, gap);
        let depth_ok = report.skipped.is_none();
        // Two lanes: this frame is aligned, checked, added to the model, and the model rebuilt
        // for the next frame; the last kept frame is fused and the next one read and
        // back-projected.
        let (aligned, loaded) = rayon::join(
            || {
                if !depth_ok {
                    return None;
                }
                let r = model.as_ref().map(|(m, _)| align(&points, m, guess, &cfg.icp));
                let skip = r
                    .as_ref()
                    .and_then(|r| alignments.check(r.inlier_ratio, r.residual_mm, &cfg.checks));
                if skip.is_none() {
                    let pose = r.map_or(Pose::identity(), |r| r.pose);
                    // The model's voxels are coarser than two pixels: every other pixel fills them.
                    add_frame(&mut model_grid, &pose, &points.every(2));
                    let stale = model
                        .as_ref()
                        .is_none_or(|(_, at)| i + 1 - at >= cfg.model_every.max(1));
                    if i + 1 < n && stale {
                        model = Some((model_of(&model_grid), i + 1));
                    }
                }
                Some((r, skip))
            },
            || {
                if let Some((pose, last)) = pending.take() {
                    add_frame(&mut fusion_grid, &pose, &last);
                }
                (i + 1 < n).then(|| load(i + 1))
            },
        );
        next = loaded;
        if let Some((r, skip)) = aligned {
            if let Some(r) = r {
                report.residual_mm = r.residual_mm;
                report.inlier_ratio = r.inlier_ratio;
                report.iterations = r.iterations;
            }
            let keep = skip.is_none();
            report.skipped = skip;
            if keep {
                let pose = r.map_or(Pose::identity(), |r| r.pose);
                if r.is_some() {
                    alignments.keep(report.inlier_ratio, report.residual_mm);
                }
                pending = Some((pose, points));
                if let Some(d) = &depth_mm {
                    views.offer(&pose, d);
                }
                poses.push(pose);
                kept.push(i);
            }
        }
        progress(&report);
        reports.push(report);
    }
    if let Some((pose, last)) = pending {
        add_frame(&mut fusion_grid, &pose, &last);
    }
    let skipped = n - kept.len();
    if kept.len() < 2 || skipped as f64 > cfg.checks.max_skipped_fraction * n as f64 {
        return Err(skipped_error(clip, &reports, cfg));
    }
    let (mut cloud, voxel_mm) = fusion_grid.to_budget(cfg.point_budget);
    let unconfirmed_removed = if views.is_empty() {
        0
    } else {
        cloud.retain(&views.agreed(&cloud.positions, &k, &cfg.views))
    };
    let outliers_removed = remove_outliers(&mut cloud, cfg.outlier_neighbours, cfg.outlier_std, voxel_mm);
    Ok(Reconstruction {
        positions: cloud
            .positions
            .iter()
            .map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect(),
        colors: cloud.colors,
        trajectory: Trajectory {
            timestamps: kept.iter().map(|&i| reports[i].time).collect(),
            poses,
        },
        kept,
        frames: reports,
        voxel_mm,
        outliers_removed,
        unconfirmed_removed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn constant_velocity_keeps_rotations_unit() {
        let mut poses = vec![
            Pose::identity(),
            Pose::from_parts(
                Translation3::new(0.1, -0.2, 0.3),
                UnitQuaternion::from_euler_angles(0.01, -0.02, 0.005),
            ),
        ];
        for _ in 0..80 {
            poses.push(constant_velocity(&poses, 1.0));
        }
        for p in &poses {
            let n = p.rotation.quaternion().norm();
            assert!((n - 1.0).abs() < 1e-12, "|q| = {n}");
        }
        // And it is the constant motion: the last step equals the first.
        let first = poses[0].inverse() * poses[1];
        let last = poses[80].inverse() * poses[81];
        assert!((first.translation.vector - last.translation.vector).norm() < 1e-9);
        // Over a skipped frame (a gap of 2) the motion is taken twice: the rotation exactly, the
        // translation to first order in the rotation (here 0.37 mm and 1.3° a frame: 6 µm off), far
        // inside the 6 mm that ICP's coarse level reaches.
        let over_gap = constant_velocity(&poses[..2], 2.0);
        let twice = constant_velocity(&[poses[1], constant_velocity(&poses[..2], 1.0)], 1.0);
        assert!((over_gap.rotation.angle_to(&twice.rotation)) < 1e-12);
        let off = (over_gap.translation.vector - twice.translation.vector).norm();
        assert!(off < 0.01, "{off} mm");
    }
}
