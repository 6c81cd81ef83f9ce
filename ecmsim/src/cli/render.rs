//! `ecmsim render`: a scene's views (a pose, a frame of the expert trajectory or all of them)
//! as PNG files, RGB and colour-mapped depth.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use ecmsim::picture::{colorize_depth, contact_sheet, write_rgb_png};
use ecmsim::pose::{Pose, pose_from_tum};
use ecmsim::render::{RendererKind, RgbdBatch, create};
use ecmsim::rgbd::{DepthNoise, ImageNoise, scene_views, write_scene_clip, write_stereo_clip};
use ecmsim::scene::Scene;

/// Arguments of `ecmsim render`.
#[derive(clap::Args)]
pub struct RenderArgs {
    /// Scene folder.
    #[arg(long)]
    pub scene: PathBuf,
    /// Camera pose "tx ty tz qx qy qz qw" (world_from_camera, mm).
    #[arg(long, group = "what")]
    pub pose: Option<String>,
    /// Frame K of the expert trajectory (negative counts from the end: -1 is the final view).
    #[arg(long, group = "what", allow_hyphen_values = true)]
    pub frame: Option<i64>,
    /// Every frame of the expert trajectory, plus a contact sheet.
    #[arg(long, group = "what")]
    pub trajectory: bool,
    /// Output path: `X.png` writes X.png and X_depth.png; with --trajectory, a folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Image width.
    #[arg(long, default_value_t = 160)]
    pub width: u32,
    /// Image height.
    #[arg(long, default_value_t = 128)]
    pub height: u32,
    /// Renderer backend.
    #[arg(long, value_enum, default_value_t = RendererKind::Auto)]
    pub renderer: RendererKind,
    /// What `--trajectory` writes: PNG pictures, or the clip in the TUM RGB-D layout (16-bit
    /// depth, rgb.txt, depth.txt, groundtruth.txt in metres as TUM defines it, intrinsics.toml;
    /// docs/rgbd.md), which `ecmsim reconstruct` reads.
    #[arg(long, value_enum, default_value_t = RenderFormat::Png)]
    pub format: RenderFormat,
    /// With `--format tum-rgbd`: add stereo-depth noise (depth² error, holes at grazing angles and
    /// edges, dropout; docs/rgbd.md), seeded by --noise-seed.
    #[arg(long)]
    pub depth_noise: bool,
    /// Seed of `--depth-noise` and `--image-noise`.
    #[arg(long, default_value_t = 0)]
    pub noise_seed: u64,
    /// With `--format stereo`: the distance between the two cameras (mm; a da Vinci Xi
    /// endoscope's is about 5).
    #[arg(long, default_value_t = 5.0)]
    pub baseline_mm: f64,
    /// With `--format stereo`: sensor noise in each camera and specular highlights from a light
    /// between the lenses (docs/rgbd.md), seeded by --noise-seed.
    #[arg(long)]
    pub image_noise: bool,
}

/// Output of `ecmsim render --trajectory`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RenderFormat {
    /// RGB and colour-mapped depth PNGs, and a contact sheet.
    Png,
    /// The TUM RGB-D layout.
    TumRgbd,
    /// A rectified stereo pair per frame in SCARED's layout (data/left_finalpass,
    /// data/right_finalpass, endoscope_calibration.yaml, stereo.txt, groundtruth.txt in metres;
    /// docs/rgbd.md), which `ecmsim reconstruct --stereo` reads.
    Stereo,
}

/// Parses `--pose`: 7 numbers "tx ty tz qx qy qz qw" (mm, a unit quaternion), separated by
/// white space or commas.
fn parse_pose(s: &str) -> Result<Pose> {
    let v: Vec<f64> = s
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .with_context(|| format!("--pose: `{t}` is not a number"))
        })
        .collect::<Result<_>>()?;
    if v.len() != 7 {
        bail!("--pose needs 7 numbers \"tx ty tz qx qy qz qw\", got {}", v.len());
    }
    pose_from_tum([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]], 1e-3)
        .context("--pose: the quaternion must have unit norm and all values must be finite")
}

/// Renders the chosen views and writes the PNG files.
pub fn render(args: &RenderArgs) -> Result<()> {
    let scene = Scene::load(&args.scene)?;
    if args.image_noise && args.format != RenderFormat::Stereo {
        bail!("--image-noise needs --format stereo");
    }
    if args.format == RenderFormat::Stereo {
        if !args.trajectory || args.depth_noise {
            bail!("--format stereo needs --trajectory, and its noise is --image-noise, not --depth-noise");
        }
        let mut renderer = create(args.renderer, args.width, args.height)?;
        let noise = args.image_noise.then_some(ImageNoise {
            seed: args.noise_seed,
            ..ImageNoise::default()
        });
        let n = write_stereo_clip(
            &scene,
            renderer.as_mut(),
            args.baseline_mm,
            noise.as_ref(),
            &args.out,
        )?;
        eprintln!(
            "wrote a {n}-frame rectified stereo clip ({}×{}, baseline {} mm{}) to {}",
            args.width,
            args.height,
            args.baseline_mm,
            if noise.is_some() { ", image noise" } else { "" },
            args.out.display()
        );
        return Ok(());
    }
    if args.format == RenderFormat::TumRgbd || args.depth_noise {
        if !args.trajectory || args.format != RenderFormat::TumRgbd {
            bail!("--format tum-rgbd needs --trajectory, and --depth-noise needs --format tum-rgbd");
        }
        let mut renderer = create(args.renderer, args.width, args.height)?;
        let noise = args.depth_noise.then_some(DepthNoise {
            seed: args.noise_seed,
            ..DepthNoise::default()
        });
        let n = write_scene_clip(&scene, renderer.as_mut(), noise.as_ref(), &args.out)?;
        eprintln!(
            "wrote a {n}-frame TUM RGB-D clip ({}×{}{}) to {}",
            args.width,
            args.height,
            if noise.is_some() {
                ", stereo depth noise"
            } else {
                ""
            },
            args.out.display()
        );
        return Ok(());
    }
    let poses: Vec<Pose> = if let Some(p) = &args.pose {
        vec![parse_pose(p)?]
    } else if let Some(k) = args.frame {
        let n = scene.trajectory.len() as i64;
        let i = if k < 0 { n + k } else { k };
        if !(0..n).contains(&i) {
            bail!("--frame {k} is outside the trajectory's {n} frames");
        }
        vec![scene.trajectory.poses[i as usize]]
    } else if args.trajectory {
        scene.trajectory.poses.clone()
    } else {
        bail!("give one of --pose, --frame or --trajectory");
    };
    let mut renderer = create(args.renderer, args.width, args.height)?;
    let slot = renderer.add_scene(Arc::new(scene.cloud.clone()))?;
    let views = scene_views(&scene, slot, &poses, args.width, args.height);
    let mut batch = RgbdBatch::default();
    renderer.render(&views, &mut batch)?;
    let (w, h) = (args.width, args.height);
    if args.trajectory {
        std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
        for f in 0..batch.frames {
            write_pair(&args.out.join(format!("frame_{f:03}.png")), w, h, &batch, f)?;
        }
        let (sw, sh, sheet) = contact_sheet(&batch, 8);
        let path = args.out.join("contact_sheet.png");
        write_rgb_png(&path, sw, sh, &sheet)?;
        eprintln!("wrote {} frames and {}", batch.frames, path.display());
    } else {
        if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
        }
        write_pair(&args.out, w, h, &batch, 0)?;
        eprintln!("wrote {} and its _depth.png", args.out.display());
    }
    Ok(())
}

/// Writes `X.png` (RGB) and `X_depth.png` (colour-mapped depth).
fn write_pair(path: &Path, w: u32, h: u32, batch: &RgbdBatch, frame: usize) -> Result<()> {
    write_rgb_png(path, w, h, batch.rgb_frame(frame))
        .with_context(|| format!("writing {}", path.display()))?;
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    let depth_path = path.with_file_name(format!("{stem}_depth.png"));
    write_rgb_png(&depth_path, w, h, &colorize_depth(batch.depth_frame(frame)))
        .with_context(|| format!("writing {}", depth_path.display()))?;
    Ok(())
}
