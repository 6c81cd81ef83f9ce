//! `ecmsim servers`: the live servers an endpoint (a router, or a server) knows of, with what
//! each offers.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use zenoh::Wait;

use ecmsim::discovery::{LiveServer, discover};
use ecmsim::net::{Mode, ZenohArgs};

/// Arguments of `ecmsim servers`.
#[derive(Debug, clap::Args)]
pub struct ServersArgs {
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// How long to wait for tokens and for each namespace's `info` replies (s).
    #[arg(long, default_value_t = 3.0)]
    pub timeout_s: f64,
    /// Print JSON (one object per server, with its full `info`) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Fail (exit status 1) when fewer live servers are found: a readiness check for scripts
    /// and container health checks.
    #[arg(long, default_value_t = 0)]
    pub min: usize,
    /// With `--min`: keep looking this long (s) before failing. A session just opened, or a
    /// server just joining a router under load, can miss one round of replies.
    #[arg(long, default_value_t = 10.0)]
    pub wait_s: f64,
}

/// Lists the live servers.
pub fn servers(args: &ServersArgs) -> Result<()> {
    anyhow::ensure!(
        args.timeout_s.is_finite() && args.timeout_s > 0.0,
        "--timeout-s must be positive"
    );
    anyhow::ensure!(
        args.wait_s.is_finite() && args.wait_s >= 0.0,
        "--wait-s must be zero or positive"
    );
    let session = args
        .zenoh
        .open(Mode::Client)
        .map_err(anyhow::Error::msg)
        .with_context(|| format!("connecting to {}", args.zenoh.connect.join(", ")))?;
    let timeout = Duration::from_secs_f64(args.timeout_s);
    let deadline = Instant::now() + Duration::from_secs_f64(args.wait_s);
    let mut found = discover(&session, timeout)?;
    while found.len() < args.min && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(250));
        found = discover(&session, timeout)?;
    }
    let _ = session.close().wait();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&found)?);
    } else {
        print_table(&found);
        eprintln!("{} live server(s)", found.len());
    }
    anyhow::ensure!(
        found.len() >= args.min,
        "{} live server(s), fewer than --min {}",
        found.len(),
        args.min
    );
    Ok(())
}

fn print_table(found: &[LiveServer]) {
    println!("| server | namespace | renderer | splits (scenes, digest) | free envs | groups |");
    println!("|---|---|---|---|---|---|");
    for s in found {
        let splits: Vec<String> = s
            .info
            .splits
            .iter()
            .map(|(name, scenes)| {
                let digest = s.info.split_digests.get(name).map_or("-", String::as_str);
                format!("{name} ({}, {digest})", scenes.len())
            })
            .collect();
        println!(
            "| {} | {} | {} | {} | {} of {} | {} |",
            s.server_id,
            s.namespace,
            s.info.renderer,
            splits.join(", "),
            s.free_envs,
            s.info.limits.max_envs_total,
            s.info.load.groups
        );
    }
}
