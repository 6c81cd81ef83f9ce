//! `ecmsim plot-trajectories`: a scene's trajectories over its point cloud, seen from beside and
//! above the camera path (raw, smoothed, resampled waypoints, SPTA-augmented paths).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use ecmsim::augment::{PreprocessConfig, SptaConfig, augment, expert_demonstration, smooth};
use ecmsim::picture::write_rgb_png;
use ecmsim::pose::Pose;
use ecmsim::render::{RendererKind, RgbdBatch, View, create};
use ecmsim::scene::Scene;
use ecmsim::trajectory::Trajectory;
use nalgebra::Vector3;

/// Arguments of `ecmsim plot-trajectories`.
#[derive(clap::Args)]
pub struct PlotTrajectoriesArgs {
    /// Scene folder.
    #[arg(long)]
    pub scene: PathBuf,
    /// Augmented paths to draw.
    #[arg(long, default_value_t = 8)]
    pub rate: usize,
    /// Seed of the augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the drawn paths as TUM files into this folder: `raw.txt`, `smoothed.txt`,
    /// `resampled.txt` (the waypoints) and `spta-K.txt` (timestamps are indices where the path
    /// has none), so that other tools (`illc view`) show exactly these paths.
    #[arg(long)]
    pub tum: Option<PathBuf>,
}

/// Draws the picture and writes it as a PNG.
pub fn plot_trajectories(args: &PlotTrajectoriesArgs) -> Result<()> {
    let (dir, rate, seed, out) = (args.scene.as_path(), args.rate, args.seed, args.out.as_path());
    let scene = Scene::load(dir)?;
    let pre = PreprocessConfig::default();
    let smoothed = smooth(&scene.trajectory, pre.window)?;
    let expert = expert_demonstration(&scene.trajectory, &pre)?;
    let augmented = augment(
        &expert,
        &SptaConfig {
            rate,
            ..SptaConfig::default()
        },
        seed,
    )?;
    // A viewpoint beside the path and a little above it, looking slightly down so that the
    // field lies behind the paths; the distance scales with the path's extent.
    let positions: Vec<Vector3<f64>> = scene
        .trajectory
        .poses
        .iter()
        .map(|p| p.translation.vector)
        .collect();
    let centre = positions.iter().sum::<Vector3<f64>>() / positions.len() as f64;
    let start = positions[0];
    let end = expert.endpoint().translation.vector;
    let along = (end - start).try_normalize(1e-6).unwrap_or(Vector3::x());
    let side = along
        .cross(&Vector3::z())
        .try_normalize(1e-6)
        .unwrap_or(Vector3::y());
    let reach = (end - start).norm().max(4.0) * 2.2 + 6.0;
    let eye = centre + side * reach + Vector3::z() * (reach * 0.6);
    let target = centre - Vector3::z() * (reach * 0.3);
    let pose = ecmsim::pose::look_at(&eye, &target, &Vector3::z());
    let (w, h) = (960, 768);
    let intrinsics = scene.meta.intrinsics.scaled_to(w, h);
    let mut renderer = create(RendererKind::Cpu, w, h)?;
    renderer.add_scene(Arc::new(scene.cloud.clone()))?;
    let mut batch = RgbdBatch::default();
    let view = View {
        scene: 0,
        world_from_camera: pose,
        intrinsics,
        near: 1.0,
        far: 500.0,
    };
    renderer.render(&[view], &mut batch)?;
    // Dim the scene so the paths stand out.
    let mut rgb: Vec<u8> = batch.rgb.iter().map(|&c| (c as f32 * 0.6) as u8).collect();
    let project = |poses: &[Pose]| -> Vec<(f64, f64)> {
        poses
            .iter()
            .map(|p| pose.inverse_transform_point(&p.translation.vector.into()))
            .filter(|c| c.z > 1.0)
            .map(|c| intrinsics.project(&c.coords))
            .collect()
    };
    for a in &augmented {
        ecmsim::picture::draw_polyline(
            &mut rgb,
            w,
            h,
            &project(&a.demonstration.waypoints),
            [70, 140, 255],
        );
    }
    ecmsim::picture::draw_polyline(&mut rgb, w, h, &project(&scene.trajectory.poses), [255, 40, 40]);
    ecmsim::picture::draw_polyline(&mut rgb, w, h, &project(&smoothed.poses), [255, 230, 0]);
    ecmsim::picture::draw_polyline(&mut rgb, w, h, &project(&expert.waypoints), [40, 230, 60]);
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    write_rgb_png(out, w, h, &rgb).with_context(|| format!("writing {}", out.display()))?;
    if let Some(dir) = &args.tum {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let indexed = |poses: &[Pose]| Trajectory {
            timestamps: (0..poses.len()).map(|i| i as f64).collect(),
            poses: poses.to_vec(),
        };
        let mut files = vec![
            ("raw.txt".to_owned(), scene.trajectory.clone()),
            ("smoothed.txt".to_owned(), smoothed.clone()),
            ("resampled.txt".to_owned(), indexed(&expert.waypoints)),
        ];
        for (k, a) in augmented.iter().enumerate() {
            files.push((
                format!("spta-{:02}.txt", k + 1),
                indexed(&a.demonstration.waypoints),
            ));
        }
        for (name, t) in &files {
            let path = dir.join(name);
            t.write_tum(&path)
                .with_context(|| format!("writing {}", path.display()))?;
        }
    }
    eprintln!(
        "wrote {} (raw red, smoothed yellow, waypoints green, {} SPTA paths blue)",
        out.display(),
        augmented.len()
    );
    Ok(())
}
