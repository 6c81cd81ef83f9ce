//! A real `ecmsim serve` process on a free loopback port, over a small generated scene set.

#![allow(dead_code)]

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use ecmsim::client::Client;
use ecmsim::generate::{GenerateConfig, generate_set};
use ecmsim::net::ZenohArgs;

/// A small set (6 train + 2 test scenes, ~4e4 points each), generated once per test binary.
pub fn scene_set() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir");
        let cfg = GenerateConfig {
            count: 8,
            test: 2,
            seed: 7,
            points: (4e4, 1e4),
            ..GenerateConfig::default()
        };
        generate_set(&cfg, dir.path(), || {}).expect("generate");
        dir
    })
    .path()
}

/// A free loopback TCP port (bound, then released for the server to take).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port()
}

/// A running server; killed on drop.
pub struct ServerProcess {
    pub child: Child,
    pub endpoint: String,
    pub log: PathBuf,
    client_config: Option<PathBuf>,
    namespace: String,
    _logdir: tempfile::TempDir,
}

impl ServerProcess {
    /// Starts `ecmsim serve` with extra arguments and waits until it answers `ping`.
    pub fn start(extra: &[&str]) -> ServerProcess {
        Self::start_impl(extra, None, "tcp")
    }

    /// As `start`, for a server that only lets in clients with this Zenoh config (auth).
    pub fn start_with_client_config(extra: &[&str], client_config: &Path) -> ServerProcess {
        Self::start_impl(extra, Some(client_config.to_owned()), "tcp")
    }

    /// As `start_with_client_config`, listening on a TLS endpoint (`tls/127.0.0.1:PORT`).
    pub fn start_tls(extra: &[&str], client_config: &Path) -> ServerProcess {
        Self::start_impl(extra, Some(client_config.to_owned()), "tls")
    }

    fn start_impl(extra: &[&str], client_config: Option<PathBuf>, scheme: &str) -> ServerProcess {
        let port = free_port();
        let endpoint = format!("{scheme}/127.0.0.1:{port}");
        let logdir = tempfile::tempdir().expect("tempdir");
        let log = logdir.path().join("serve.log");
        let child = Command::new(env!("CARGO_BIN_EXE_ecmsim"))
            .args(["serve", "--renderer", "cpu", "--listen", &endpoint, "--scenes"])
            .arg(scene_set())
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("log file"))
            .spawn()
            .expect("spawn ecmsim serve");
        let namespace = extra
            .windows(2)
            .find(|w| w[0] == "--namespace")
            .map_or("default", |w| w[1])
            .to_owned();
        let server = ServerProcess {
            child,
            endpoint,
            log,
            client_config,
            namespace,
            _logdir: logdir,
        };
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Ok(c) = server.try_client()
                && c.ping().is_ok()
            {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "server did not come up:\n{}",
                server.log_text()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        server
    }

    fn try_client(&self) -> Result<Client, ecmsim::client::ClientError> {
        let args = ZenohArgs {
            config: self.client_config.clone(),
            ..ZenohArgs::connect_to(&self.endpoint)
        };
        let mut c = Client::connect(&args, &self.namespace)?;
        c.timeout = Duration::from_secs(20);
        Ok(c)
    }

    /// A new client (own session, own liveliness token).
    pub fn client(&self) -> Client {
        self.try_client().expect("connect")
    }

    /// The server's log so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Resident memory of the server process (kB).
    pub fn rss_kb(&self) -> u64 {
        self.proc_status_kb("VmRSS:")
    }

    /// Peak resident memory of the server process so far (kB).
    pub fn peak_rss_kb(&self) -> u64 {
        self.proc_status_kb("VmHWM:")
    }

    fn proc_status_kb(&self, field: &str) -> u64 {
        let status =
            std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).expect("proc status");
        status
            .lines()
            .find_map(|l| l.strip_prefix(field))
            .and_then(|v| v.split_whitespace().next()?.parse().ok())
            .unwrap_or_else(|| panic!("{field} in /proc/status"))
    }

    /// True while the process runs.
    pub fn alive(&mut self) -> bool {
        self.child.try_wait().expect("try_wait").is_none()
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A running `ecmsim router` on a free loopback port; killed on drop.
pub struct RouterProcess {
    pub child: Child,
    pub endpoint: String,
}

impl RouterProcess {
    /// Starts `ecmsim router` and waits until its port accepts connections.
    pub fn start() -> RouterProcess {
        let port = free_port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let child = Command::new(env!("CARGO_BIN_EXE_ecmsim"))
            .args(["router", "--listen", &endpoint])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn ecmsim router");
        assert!(
            eventually(Duration::from_secs(30), || std::net::TcpStream::connect((
                "127.0.0.1",
                port
            ))
            .is_ok()),
            "router did not come up"
        );
        RouterProcess { child, endpoint }
    }
}

impl Drop for RouterProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Polls `f` until it is true or `timeout` passes.
pub fn eventually(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    f()
}
