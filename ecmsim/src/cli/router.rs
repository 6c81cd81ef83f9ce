//! `ecmsim router`: a Zenoh router. Servers and clients on different machines meet through it
//! (each connects to the router; no multicast needed); docker-compose.yml runs one.

use std::sync::mpsc;

use anyhow::{Context, Result};
use zenoh::Wait;

use ecmsim::net::{Mode, ZenohArgs};

/// Arguments of `ecmsim router`.
#[derive(Debug, clap::Args)]
pub struct RouterArgs {
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Routes until SIGINT or SIGTERM.
pub fn router(args: &RouterArgs) -> Result<()> {
    let session = args
        .zenoh
        .open(Mode::Router)
        .map_err(anyhow::Error::msg)
        .context("opening the zenoh router")?;
    let (tx, rx) = mpsc::channel();
    ctrlc::set_handler(move || {
        let _ = tx.send(());
    })
    .context("installing the signal handler")?;
    for l in session.info().locators().wait() {
        tracing::info!("router listening on {l}");
    }
    let _ = rx.recv();
    tracing::info!("router shutting down");
    session
        .close()
        .wait()
        .map_err(|e| anyhow::anyhow!("closing zenoh: {e}"))
}
