//! The ECMSim server: scenes held once, env groups of many clients served over Zenoh with the
//! wire types of the `protocol` crate (specified in protocol/PROTOCOL.md).
//!
//! Threads: Zenoh delivers queries, stamped on arrival, into one FIFO; `workers` threads take
//! them (dropping those whose `timeout_ms` has passed, `deadline`), so a slow request
//! (a large group, a demos page) occupies one worker while the others go on. Requests on one
//! group are serialized by the group's lock; rendering of all groups shares the rayon pool.

mod arena;
mod catalog;
mod deadline;
mod group;
mod handlers;
mod registry;
mod strict;
pub mod transport;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use protocol::{ErrorCode, ErrorReply, keys};
use zenoh::Wait;
use zenoh::sample::SampleKind;

pub use catalog::Catalog;
pub use handlers::{Encoder, VecEncoder, handle};

use crate::episode::mix;
use crate::render::{Detail, RendererKind};
use crate::scene::SceneSet;
use registry::Registry;

/// Server settings (the CLI's `serve` arguments without the transport ones).
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Scene set folder.
    pub scenes: PathBuf,
    /// Renderer backend.
    pub renderer: RendererKind,
    /// Level of detail of every render (`render::lod`).
    pub detail: Detail,
    /// Key namespace: `ecmsim/<namespace>/<method>`.
    pub namespace: String,
    /// Worker threads taking requests.
    pub workers: usize,
    /// Most envs in one group.
    pub max_envs_per_group: u32,
    /// Most envs over all groups.
    pub max_envs_total: u32,
    /// Largest request payload (bytes).
    pub max_request_bytes: u64,
    /// Largest reply a request may ask for (bytes), checked before any rendering: a group whose
    /// step reply would be larger is refused at `create`, a `demos` page stops before it.
    pub max_reply_bytes: u64,
    /// Largest width × height of an image.
    pub max_pixels: u64,
    /// Most demonstrations per `demos` reply.
    pub max_demos_per_request: u32,
    /// Idle time after which a group without a live owner is freed.
    pub lease: Duration,
    /// Default image size.
    pub default_width: u32,
    /// Default image size.
    pub default_height: u32,
    /// Shared-memory pool that large replies are encoded into (same-host clients read them
    /// without a copy through TCP); `None` = plain buffers only.
    pub shm_pool_bytes: Option<usize>,
}

/// Default reply budget: the default shared-memory pool (a larger reply could not use it), and
/// with 8 workers at most ≈ 4 GB in flight (render buffers and encoded replies, twice the budget
/// each).
pub const DEFAULT_MAX_REPLY_BYTES: u64 = 256 << 20;

/// Queries waiting for a worker before Zenoh is held back (Zenoh's own FIFO default).
const QUEUE_DEPTH: usize = 256;

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            scenes: PathBuf::new(),
            renderer: RendererKind::Auto,
            detail: Detail::Exact,
            namespace: keys::DEFAULT_NAMESPACE.into(),
            workers: 8,
            max_envs_per_group: 1024,
            max_envs_total: 4096,
            max_request_bytes: 4 << 20,
            max_reply_bytes: DEFAULT_MAX_REPLY_BYTES,
            max_pixels: 1280 * 1024,
            max_demos_per_request: 256,
            lease: Duration::from_secs(60),
            default_width: 160,
            default_height: 128,
            shm_pool_bytes: Some(256 << 20),
        }
    }
}

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The scene set did not load.
    #[error(transparent)]
    Scenes(#[from] crate::scene::SceneError),
    /// A scene's expert path could not be preprocessed.
    #[error(transparent)]
    Episode(#[from] crate::episode::EpisodeError),
    /// Zenoh configuration or session failure.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A setting is invalid.
    #[error("{0}")]
    Config(String),
}

/// Shared state of a running server.
pub struct Server {
    /// Settings.
    pub config: ServerConfig,
    /// Unique id of this process.
    pub id: String,
    /// The scenes.
    pub catalog: Catalog,
    /// Renderer backend name.
    pub renderer_name: String,
    registry: Registry,
}

impl Server {
    /// Loads the scenes and prepares the renderer.
    pub fn new(config: ServerConfig) -> Result<Server, ServerError> {
        if !keys::valid_chunk(&config.namespace) {
            return Err(ServerError::Config(format!(
                "namespace '{}' must be one key chunk of [A-Za-z0-9_.-]",
                config.namespace
            )));
        }
        let set = SceneSet::load(&config.scenes)?;
        let catalog = Catalog::new(set, config.renderer)?.with_detail(config.detail);
        let renderer_name = catalog
            .renderer(config.default_width, config.default_height)
            .map_err(|e| ServerError::Config(format!("renderer: {e}")))?
            .name();
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        Ok(Server {
            id: format!("{:016x}", mix(nanos, u64::from(std::process::id()))),
            registry: Registry::new(config.max_envs_total as usize, config.lease),
            catalog,
            renderer_name,
            config,
        })
    }

    /// Groups and envs alive now.
    pub fn counts(&self) -> (usize, usize) {
        self.registry.counts()
    }

    /// Answers one request that arrived at `arrived` (its `timeout_ms` counts from then),
    /// never panicking: a panic inside becomes an `internal` error reply.
    pub fn answer<E: Encoder>(
        &self,
        method: &str,
        payload: &[u8],
        arrived: Instant,
        enc: &E,
    ) -> Result<E::Out, ErrorReply> {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            handle(self, method, payload, arrived, enc)
        }))
        .unwrap_or_else(|panic| {
            let what = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            tracing::error!("request to {method} panicked: {what}");
            Err(ErrorReply::new(
                ErrorCode::Internal,
                format!("server error: {what}"),
            ))
        })
    }

    /// Serves on an open Zenoh session until `shutdown` is set.
    pub fn run(
        self: Arc<Self>,
        session: &zenoh::Session,
        shutdown: Arc<AtomicBool>,
    ) -> Result<(), ServerError> {
        let ns = self.config.namespace.clone();
        let zerr = |e: zenoh::Error| ServerError::Zenoh(e.to_string());
        // Each query is stamped on arrival, so that a request's `timeout_ms` counts the time
        // it waits for a worker. The bounded queue holds back Zenoh (as its own FIFO would)
        // when every worker is busy.
        let (queue, queued) = crossbeam_channel::bounded::<(Instant, zenoh::query::Query)>(QUEUE_DEPTH);
        let _queryable = session
            .declare_queryable(keys::all_methods(&ns))
            .complete(true)
            .callback(move |query| {
                let _ = queue.send((Instant::now(), query));
            })
            .wait()
            .map_err(zerr)?;
        // What `ecmsim servers` and pools find: this server, for as long as it serves.
        let _token = session
            .liveliness()
            .declare_token(keys::server_token(&ns, &self.id))
            .wait()
            .map_err(zerr)?;
        let me = self.clone();
        let _clients = session
            .liveliness()
            .declare_subscriber(keys::all_client_tokens(&ns))
            .history(true)
            .callback(move |sample| {
                let client = sample.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_owned();
                match sample.kind() {
                    SampleKind::Put => {
                        tracing::info!(client = %client, "client connected");
                        me.registry.client_alive(&client);
                    }
                    SampleKind::Delete => {
                        let freed = me.registry.client_gone(&client);
                        tracing::info!(client = %client, groups = ?freed, "client gone; its groups are freed");
                    }
                }
            })
            .wait()
            .map_err(zerr)?;
        let encoder = Arc::new(transport::ZenohEncoder::new(self.config.shm_pool_bytes));
        let workers: Vec<_> = (0..self.config.workers.max(1))
            .map(|i| {
                let (me, q, stop) = (self.clone(), queued.clone(), shutdown.clone());
                let enc = encoder.clone();
                std::thread::Builder::new()
                    .name(format!("ecmsim-worker-{i}"))
                    .spawn(move || {
                        while !stop.load(Ordering::Relaxed) {
                            match q.recv_timeout(Duration::from_millis(100)) {
                                Ok((arrived, query)) => transport::answer_query(&me, &query, arrived, &enc),
                                Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
                                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
                            }
                        }
                    })
                    .expect("spawn worker")
            })
            .collect();
        tracing::info!(
            "serving {} scenes on ecmsim/{ns}/* with {} workers, renderer {}",
            self.catalog.scenes.len(),
            workers.len(),
            self.renderer_name
        );
        while !shutdown.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(100));
            for (id, owner) in self.registry.reap() {
                tracing::info!(client = %owner, group = id, "lease expired; group freed");
            }
        }
        tracing::info!("shutting down");
        for w in workers {
            let _ = w.join();
        }
        Ok(())
    }
}
