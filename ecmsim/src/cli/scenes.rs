//! `ecmsim scenes generate` (the synthetic benchmark) and `ecmsim scenes stats` (Table I).

use std::path::PathBuf;

use anyhow::{Result, bail};
use ecmsim::generate::{GenerateConfig, generate_set};
use ecmsim::scene::SceneSet;

/// Arguments of `ecmsim scenes generate`.
#[derive(clap::Args)]
pub struct GenerateArgs {
    /// Number of scenes.
    #[arg(long, default_value_t = 95)]
    pub count: usize,
    /// How many (after the training scenes) form the `test` split.
    #[arg(long, default_value_t = 15)]
    pub test: usize,
    /// How many (the last ones) form the `test-large` split (none by default).
    #[arg(long, default_value_t = 0)]
    pub test_large: usize,
    /// Scenes of the `val` split (the one that chooses presets, epochs and checkpoints), written
    /// besides the `--count` others as `val-000`, … from a random stream of their own.
    #[arg(long, default_value_t = 0)]
    pub val: usize,
    /// Master seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (created; existing scenes of the same names are overwritten).
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `ecmsim scenes stats`.
#[derive(clap::Args)]
pub struct StatsArgs {
    /// Scene set folder (with manifest.toml).
    pub dir: PathBuf,
    /// Print JSON instead of a markdown table.
    #[arg(long)]
    pub json: bool,
}

/// Generates the scene set, with a progress bar, and reports what it wrote on stderr.
pub fn generate(args: &GenerateArgs) -> Result<()> {
    let GenerateArgs {
        count,
        test,
        test_large,
        val,
        seed,
        ref out,
    } = *args;
    if test + test_large > count {
        bail!("--test {test} and --test-large {test_large} together exceed --count {count}");
    }
    let cfg = GenerateConfig {
        count,
        test,
        test_large,
        val,
        seed,
        ..GenerateConfig::default()
    };
    let bar = indicatif::ProgressBar::new((count + val) as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:40}] {pos}/{len} scenes, {elapsed} (eta {eta})",
        )?
        .progress_chars("=> "),
    );
    bar.set_prefix("generating");
    let t = std::time::Instant::now();
    let summary = generate_set(&cfg, out, || bar.inc(1))?;
    bar.finish_and_clear();
    eprintln!(
        "wrote {} scenes ({} train, {val} val, {test} test, {test_large} test-large) to {} in {:.1} s; \
         {} draw(s) redrawn because the view rule could not be computed; largest rule correction \
         at a goal {:.3} mm / {:.3}°",
        count + val,
        count - test - test_large,
        out.display(),
        t.elapsed().as_secs_f64(),
        summary.redraws,
        summary.worst_goal_residual.0,
        summary.worst_goal_residual.1,
    );
    Ok(())
}

/// Prints the per-split statistics as a markdown table or JSON.
pub fn stats(args: &StatsArgs) -> Result<()> {
    let set = SceneSet::load(&args.dir)?;
    let rows = ecmsim::stats::table(&set);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print!("{}", ecmsim::stats::markdown(&rows));
    }
    Ok(())
}
