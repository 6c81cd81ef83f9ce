//! The `ecmsim` command line: generate and inspect scenes, render pictures, serve, benchmark.
//! Parsing and dispatch only: each subcommand lives in its `cli/<command>.rs`.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod cli;

/// ECMSim: laparoscope simulator over point-cloud surgical scenes.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Vulkan's loader prints `error: XDG_RUNTIME_DIR is invalid or not set` on every adapter probe
/// (`--renderer auto` probes) unless that variable names a private directory: give it one.
/// The one `unsafe` of the crate: `set_var` before any thread exists is sound.
#[allow(unsafe_code)]
fn private_runtime_dir() {
    use std::os::unix::fs::PermissionsExt;
    let usable = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir());
    if usable {
        return;
    }
    // One per user (the uid from /proc), as scripts/setup.sh makes it.
    let uid = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| {
                l.strip_prefix("Uid:")?
                    .split_whitespace()
                    .next()
                    .map(String::from)
            })
        })
        .unwrap_or_else(|| "0".into());
    let dir = std::env::temp_dir().join(format!("ecmsim-xdg-{uid}"));
    if std::fs::create_dir_all(&dir).is_ok()
        && std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).is_ok()
    {
        // SAFETY: called first thing in `main`, before any other thread exists.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
    }
}

#[derive(Subcommand)]
enum Command {
    /// Serve the scenes to many clients over Zenoh (protocol/PROTOCOL.md).
    Serve(cli::serve::ServeArgs),
    /// A Zenoh router that servers and clients on other machines connect to (docker-compose.yml).
    Router(cli::router::RouterArgs),
    /// List the live servers an endpoint knows of (a router, or a server): id, namespace,
    /// renderer, splits with their digests, free capacity.
    Servers(cli::servers::ServersArgs),
    /// Scene sets: generate the synthetic benchmark, print statistics.
    Scenes {
        #[command(subcommand)]
        command: ScenesCommand,
    },
    /// Render a scene to PNG files (RGB and colour-mapped depth).
    Render(cli::render::RenderArgs),
    /// Run the expert policy from random starts and print SR, action efficiency and steps per
    /// scene and overall (mean ± std across scenes), as the paper's "Expert policy" row.
    Expert(cli::expert::ExpertArgs),
    /// Write the (SPTA-augmented) expert demonstrations of a split as safetensors shards plus
    /// index.json (format: docs/demos.md).
    Demos(cli::demos::DemosArgs),
    /// Picture of a scene's trajectories over its point cloud, seen from above and behind the
    /// camera path: raw (red), smoothed (yellow), resampled waypoints (green) and SPTA-augmented
    /// paths (blue), like the paper's trajectory figure.
    PlotTrajectories(cli::plot_trajectories::PlotTrajectoriesArgs),
    /// Build a scene from an RGB-D clip (TUM RGB-D layout, docs/rgbd.md): ICP odometry gives the
    /// camera path, fusion the coloured cloud.
    Reconstruct(cli::reconstruct::ReconstructArgs),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
}

#[derive(Subcommand)]
enum ScenesCommand {
    /// Generate synthetic laparoscopy scenes (deterministic per seed).
    Generate(cli::scenes::GenerateArgs),
    /// Print the paper's Table I (num, duration, points, distance) per split.
    Stats(cli::scenes::StatsArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Env-steps/s and step latency over Zenoh (loopback), outside-render share, C clients vs one.
    Step(cli::bench_step::BenchStepArgs),
    /// Env step (actions, render, scoring) against the render alone, alternating the two so that
    /// both see the same machine state; prints medians and the overhead ratio.
    Episode(cli::bench_episode::BenchEpisodeArgs),
    /// Reconstruction of every scene of a split from its rendered clip: ATE, RPE, chamfer
    /// distances to the generator's cloud, frames per second.
    Reconstruct(cli::bench_reconstruct::BenchReconstructArgs),
    /// Render throughput (frames/s) per batch size, on one scene and on mixed scenes.
    Render(cli::bench_render::BenchRenderArgs),
}

fn main() -> Result<()> {
    private_runtime_dir();
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,wgpu=warn,naga=warn".into()),
        )
        .with_writer(std::io::stderr)
        // Colour codes only for people: a log file gets plain text.
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    match Cli::parse().command {
        Command::Scenes { command } => match command {
            ScenesCommand::Generate(args) => cli::scenes::generate(&args),
            ScenesCommand::Stats(args) => cli::scenes::stats(&args),
        },
        Command::Serve(args) => cli::serve::serve(&args),
        Command::Router(args) => cli::router::router(&args),
        Command::Servers(args) => cli::servers::servers(&args),
        Command::Render(args) => cli::render::render(&args),
        Command::PlotTrajectories(args) => cli::plot_trajectories::plot_trajectories(&args),
        Command::Expert(args) => cli::expert::expert(&args),
        Command::Demos(args) => cli::demos::demos(&args),
        Command::Reconstruct(args) => cli::reconstruct::reconstruct(&args),
        Command::Bench { command } => match command {
            BenchCommand::Step(args) => cli::bench_step::bench_step(&args),
            BenchCommand::Episode(args) => cli::bench_episode::bench_episode(&args),
            BenchCommand::Render(args) => cli::bench_render::bench_render(&args),
            BenchCommand::Reconstruct(args) => cli::bench_reconstruct::bench_reconstruct(&args),
        },
    }
}
