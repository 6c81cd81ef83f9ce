//! Zenoh session settings shared by the server, the Rust client and the benchmarks.

use std::path::PathBuf;

/// Where a Zenoh session listens and what it connects to.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh configuration file (JSON5): TLS, user/password authentication, routers, ... The
    /// flags below are applied on top of it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoint to connect to (repeatable), e.g. a router's tcp/10.0.0.5:7447.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Find peers and routers by UDP multicast (off unless asked: explicit endpoints are
    /// predictable and cannot collide with other jobs on the network).
    #[arg(long)]
    pub multicast_scouting: bool,
    /// Shared-memory pool (MiB) that large messages to peers on the same host travel through
    /// instead of TCP; 0 turns shared memory off. Default: 256 for a server, Zenoh's 16 for a client.
    #[arg(long)]
    pub shm_pool_mib: Option<usize>,
}

/// Zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A peer: the server's default.
    Peer,
    /// A client: connects to the given endpoints and fails fast when nobody is there.
    Client,
    /// A router (`ecmsim router`): forwards between the peers and clients that connect to it.
    Router,
}

impl ZenohArgs {
    /// A client connecting to one endpoint.
    pub fn connect_to(endpoint: &str) -> ZenohArgs {
        ZenohArgs {
            connect: vec![endpoint.to_owned()],
            ..Default::default()
        }
    }

    /// The Zenoh configuration: the file (or defaults), then mode, endpoints and scouting.
    /// Without a file and without `--listen`, a peer or router listens on `tcp/127.0.0.1:7447`.
    pub fn zenoh_config(&self, mode: Mode) -> Result<zenoh::Config, String> {
        let mut c = match &self.config {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| format!("{}: {e}", path.display()))?,
            None => zenoh::Config::default(),
        };
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| format!("{key} = {value}: {e}"))
        };
        if self.config.is_none() || mode != Mode::Peer {
            let m = match mode {
                Mode::Peer => "peer",
                Mode::Client => "client",
                Mode::Router => "router",
            };
            set(&mut c, "mode", format!("\"{m}\""))?;
        }
        let json = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
        if !self.listen.is_empty() {
            set(&mut c, "listen/endpoints", json(&self.listen))?;
        } else if self.config.is_none() && mode != Mode::Client {
            set(
                &mut c,
                "listen/endpoints",
                json(&["tcp/127.0.0.1:7447".to_owned()]),
            )?;
        }
        if !self.connect.is_empty() {
            set(&mut c, "connect/endpoints", json(&self.connect))?;
        }
        let pool = match (self.shm_pool_mib, mode) {
            (Some(p), _) => Some(p),
            (None, Mode::Peer) if self.config.is_none() => Some(256),
            (None, _) => None,
        };
        match pool {
            Some(0) => set(&mut c, "transport/shared_memory/enabled", "false".into())?,
            Some(mib) => set(
                &mut c,
                "transport/shared_memory/transport_optimization/pool_size",
                (mib << 20).to_string(),
            )?,
            None => {}
        }
        if self.config.is_none() || self.multicast_scouting {
            set(
                &mut c,
                "scouting/multicast/enabled",
                self.multicast_scouting.to_string(),
            )?;
        }
        Ok(c)
    }

    /// The shared-memory pool size this session's settings ask for (None: off or Zenoh's own).
    pub fn shm_pool_bytes(&self, mode: Mode) -> Option<usize> {
        match (self.shm_pool_mib, mode) {
            (Some(0), _) => None,
            (Some(mib), _) => Some(mib << 20),
            (None, Mode::Peer) => Some(256 << 20),
            (None, Mode::Client | Mode::Router) => None,
        }
    }

    /// Opens a session.
    pub fn open(&self, mode: Mode) -> Result<zenoh::Session, String> {
        use zenoh::Wait;
        let config = self.zenoh_config(mode)?;
        zenoh::open(config).wait().map_err(|e| e.to_string())
    }
}
