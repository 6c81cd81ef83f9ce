//! The live servers behind an endpoint: each server's liveliness token
//! (`ecmsim/<namespace>/server/<server_id>`) says it is there, and its `info` says what it offers
//! (splits and their digests, renderer, capacity). `ecmsim servers` prints them; pools use them.

use std::collections::BTreeSet;
use std::time::Duration;

use protocol::{Info, PROTOCOL_VERSION, keys};
use zenoh::Wait;
use zenoh::query::QueryTarget;

use crate::client::ClientError;

/// One live server.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LiveServer {
    /// Its namespace.
    pub namespace: String,
    /// Its id (`info.server_id`).
    pub server_id: String,
    /// Envs it can still host: `limits.max_envs_total − load.envs`.
    pub free_envs: u32,
    /// Its full `info`.
    pub info: Info,
}

/// The servers whose tokens the session sees, each with its `info`, sorted by namespace and id.
/// A server whose token is there but whose `info` does not come back within `timeout` (it is
/// shutting down, or speaks another protocol version) is left out.
pub fn discover(session: &zenoh::Session, timeout: Duration) -> Result<Vec<LiveServer>, ClientError> {
    let transport = |e: zenoh::Error| ClientError::Transport(e.to_string());
    let tokens = session
        .liveliness()
        .get(keys::ALL_SERVER_TOKENS)
        .timeout(timeout)
        .wait()
        .map_err(transport)?;
    let mut live: BTreeSet<(String, String)> = BTreeSet::new();
    while let Ok(reply) = tokens.recv() {
        if let Ok(sample) = reply.into_result()
            && let Some((ns, id)) = keys::parse_server_token(sample.key_expr().as_str())
        {
            live.insert((ns.to_owned(), id.to_owned()));
        }
    }
    let namespaces: BTreeSet<&String> = live.iter().map(|(ns, _)| ns).collect();
    let mut out = Vec::new();
    for ns in namespaces {
        // Every server of the namespace answers (several may share one by mistake).
        let replies = session
            .get(keys::method(ns, "info"))
            .target(QueryTarget::All)
            .timeout(timeout)
            .wait()
            .map_err(transport)?;
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.into_result() else { continue };
            let Ok(info) = protocol::decode::<Info>(&sample.payload().to_bytes()) else {
                continue;
            };
            if info.protocol_version != PROTOCOL_VERSION
                || !live.contains(&(ns.clone(), info.server_id.clone()))
                || out.iter().any(|s: &LiveServer| s.server_id == info.server_id)
            {
                continue;
            }
            out.push(LiveServer {
                namespace: ns.clone(),
                server_id: info.server_id.clone(),
                free_envs: info.limits.max_envs_total.saturating_sub(info.load.envs),
                info,
            });
        }
    }
    out.sort_by(|a, b| (&a.namespace, &a.server_id).cmp(&(&b.namespace, &b.server_id)));
    Ok(out)
}
