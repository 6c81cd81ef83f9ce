//! `ecmsim demos`: the (SPTA-augmented) expert demonstrations of a split, rendered, as
//! safetensors shards plus index.json (format: docs/demos.md).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use ecmsim::demos::{DemoConfig, DepthStorage, write_demos};
use ecmsim::render::{RendererKind, create};
use ecmsim::scene::{Scene, SceneSet};

/// Arguments of `ecmsim demos`.
#[derive(clap::Args)]
pub struct DemosArgs {
    /// Scene set folder.
    #[arg(long)]
    pub scenes: PathBuf,
    /// Split (`train`, `test` or `all`).
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Augmentation rate R: augmented demonstrations per scene (0 = the expert's only).
    #[arg(long, default_value_t = 32)]
    pub rate: usize,
    /// Seed of the augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder.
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
    /// Storage type of depth (f16 halves the files).
    #[arg(long, value_enum, default_value_t = DepthStorage::F32)]
    pub depth: DepthStorage,
}

/// Renders and writes the demonstrations, with a progress bar, and reports them on stderr.
pub fn demos(args: &DemosArgs) -> Result<()> {
    let DemosArgs {
        scenes: dir,
        split,
        rate,
        seed,
        out,
        width,
        height,
        renderer: kind,
        depth,
    } = args;
    let (dir, split, rate, seed, out) = (dir.as_path(), split.as_str(), *rate, *seed, out.as_path());
    let (width, height, kind, depth) = (*width, *height, *kind, *depth);
    let mut set = SceneSet::load(dir)?;
    let ids = set
        .split(split)
        .with_context(|| format!("the manifest has no split `{split}`"))?;
    let mut renderer = create(kind, width, height)?;
    // The renderer takes the clouds; the scenes keep their trajectories and metadata.
    let slots = ids
        .iter()
        .map(|&i| renderer.add_scene(Arc::new(std::mem::take(&mut set.scenes[i].cloud))))
        .collect::<Result<Vec<_>, _>>()?;
    let scenes: Vec<&Scene> = ids.iter().map(|&i| &set.scenes[i]).collect();
    let mut cfg = DemoConfig {
        seed,
        depth,
        ..DemoConfig::default()
    };
    cfg.spta.rate = rate;
    let bar = indicatif::ProgressBar::new(scenes.len() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:40}] {pos}/{len} scenes, {elapsed} (eta {eta})",
        )?
        .progress_chars("=> "),
    );
    bar.set_prefix("demos");
    let index = write_demos(&scenes, &ids, &slots, renderer.as_mut(), &cfg, out, || bar.inc(1))?;
    bar.finish_and_clear();
    eprintln!(
        "wrote {} transitions from {} demonstrations ({} scenes, R = {rate}) in {} shards to {}",
        index.transitions,
        index.demonstrations,
        index.scenes.len(),
        index.shards.len(),
        out.display()
    );
    Ok(())
}
