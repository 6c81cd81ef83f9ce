//! `ecmsim serve`: host a scene set for many clients over Zenoh.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, Result};
use ecmsim::net::{Mode, ZenohArgs};
use ecmsim::render::{Detail, RendererKind};
use ecmsim::server::{Server, ServerConfig};
use zenoh::Wait;

/// Arguments of `ecmsim serve`.
#[derive(clap::Args)]
pub struct ServeArgs {
    /// Scene set folder (with manifest.toml).
    #[arg(long)]
    pub scenes: PathBuf,
    /// Zenoh session settings.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Renderer backend.
    #[arg(long, value_enum, default_value_t = RendererKind::Auto)]
    pub renderer: RendererKind,
    /// Level of detail: `exact` (every point) or `lod` (each chunk of points thinned to its
    /// pixel footprint; docs/benchmarks.md, "Level of detail").
    #[arg(long, value_enum, default_value_t = Detail::Exact)]
    pub detail: Detail,
    /// Key namespace: the server answers `ecmsim/<namespace>/<method>`.
    #[arg(long, default_value = protocol::keys::DEFAULT_NAMESPACE)]
    pub namespace: String,
    /// Worker threads taking requests.
    #[arg(long, default_value_t = 8)]
    pub workers: usize,
    /// Most envs in one group.
    #[arg(long, default_value_t = 1024)]
    pub max_envs_per_group: u32,
    /// Most envs over all groups.
    #[arg(long, default_value_t = 4096)]
    pub max_envs_total: u32,
    /// Largest request (bytes).
    #[arg(long, default_value_t = 4 << 20)]
    pub max_request_bytes: u64,
    /// Largest reply a request may ask for (bytes), sized before rendering: larger groups are
    /// refused at `create` and `demos` pages end before it (`too_large` with the numbers).
    #[arg(long, default_value_t = ecmsim::server::DEFAULT_MAX_REPLY_BYTES)]
    pub max_reply_bytes: u64,
    /// Seconds without a request after which a group whose client shows no liveliness token is freed.
    #[arg(long, default_value_t = 60.0)]
    pub lease_s: f64,
}

/// Runs the server until SIGINT or SIGTERM.
pub fn serve(args: &ServeArgs) -> Result<()> {
    let config = ServerConfig {
        scenes: args.scenes.clone(),
        renderer: args.renderer,
        detail: args.detail,
        namespace: args.namespace.clone(),
        workers: args.workers,
        max_envs_per_group: args.max_envs_per_group,
        max_envs_total: args.max_envs_total,
        max_request_bytes: args.max_request_bytes,
        max_reply_bytes: args.max_reply_bytes,
        lease: Duration::from_secs_f64(args.lease_s.max(0.0)),
        shm_pool_bytes: args.zenoh.shm_pool_bytes(Mode::Peer),
        ..ServerConfig::default()
    };
    let t = std::time::Instant::now();
    let server = Arc::new(Server::new(config).with_context(|| format!("loading {}", args.scenes.display()))?);
    tracing::info!(
        "loaded {} scenes in {:.1} s",
        server.catalog.scenes.len(),
        t.elapsed().as_secs_f64()
    );
    let session = args
        .zenoh
        .open(Mode::Peer)
        .map_err(anyhow::Error::msg)
        .context("opening zenoh")?;
    let shutdown = Arc::new(AtomicBool::new(false));
    let flag = shutdown.clone();
    ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed))
        .context("installing the signal handler")?;
    for l in session.info().locators().wait() {
        tracing::info!("listening on {l}");
    }
    server.run(&session, shutdown)?;
    session
        .close()
        .wait()
        .map_err(|e| anyhow::anyhow!("closing zenoh: {e}"))?;
    Ok(())
}
