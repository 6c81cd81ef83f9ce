//! Queries in, replies out; large replies are encoded straight into shared memory.

use std::time::Instant;

use protocol::ErrorCode;
use serde::Serialize;
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::query::Query;
use zenoh::shm::{GarbageCollect, PosixShmProviderBackend, ShmProvider, ShmProviderBuilder};

use super::{Encoder, Server};

/// Replies at least this large go through shared memory (smaller ones are not worth a chunk).
const SHM_MIN_BYTES: usize = 64 << 10;

/// Encodes replies as Zenoh payloads: large ones into a shared-memory chunk (sent as a
/// descriptor to same-host peers, copied onto the network for others), small ones into a `Vec`.
pub struct ZenohEncoder {
    shm: Option<ShmProvider<PosixShmProviderBackend>>,
}

impl ZenohEncoder {
    /// An encoder with a shared-memory pool of `pool_bytes` (None, or a pool that cannot be
    /// made, e.g. without /dev/shm: plain buffers only).
    pub fn new(pool_bytes: Option<usize>) -> ZenohEncoder {
        let shm = pool_bytes.and_then(|bytes| match ShmProviderBuilder::default_backend(bytes).wait() {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::warn!("no shared-memory pool ({e}); replies go through the network stack");
                None
            }
        });
        ZenohEncoder { shm }
    }
}

/// A writer that only counts.
struct Count(usize);

impl std::io::Write for Count {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0 += buf.len();
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Encoder for ZenohEncoder {
    type Out = ZBytes;

    fn encode<T: Serialize>(&self, msg: &T) -> ZBytes {
        if let Some(shm) = &self.shm {
            let mut count = Count(0);
            protocol::encode_into(msg, &mut count).expect("counting never fails");
            if count.0 >= SHM_MIN_BYTES
                && let Ok(mut chunk) = shm.alloc(count.0).with_policy::<GarbageCollect>().wait()
            {
                let mut out: &mut [u8] = &mut chunk;
                protocol::encode_into(msg, &mut out).expect("the chunk has the counted size");
                return chunk.into();
            }
        }
        protocol::encode(msg).into()
    }
}

/// Answers one query: the method is the key's rest after `ecmsim/<namespace>/` (a rest of more
/// than one chunk is no method: `unknown_method`); the reply is the encoded result or an error
/// reply `{code, message}`; `arrived` is when the query reached this server. A failed send (the client left) is only logged.
pub fn answer_query(server: &Server, query: &Query, arrived: Instant, enc: &ZenohEncoder) {
    let key = query.key_expr().as_str();
    let prefix = protocol::keys::method(&server.config.namespace, "");
    let method = key.strip_prefix(prefix.as_str()).unwrap_or(key);
    let payload = query.payload().map(|p| p.to_bytes()).unwrap_or_default();
    let sent = match server.answer(method, &payload, arrived, enc) {
        Ok(bytes) => query.reply(query.key_expr().clone(), bytes).wait(),
        Err(err) => {
            if err.code == ErrorCode::Internal {
                tracing::warn!("{method}: {}", err.message);
            } else if err.code == ErrorCode::DeadlineExceeded {
                tracing::info!("{method}: deadline_exceeded: {}", err.message);
            } else {
                tracing::debug!("{method}: {:?} {}", err.code, err.message);
            }
            query.reply_err(protocol::encode(&err)).wait()
        }
    };
    if let Err(e) = sent {
        tracing::debug!("reply to {method} not sent: {e}");
    }
}
