//! Queries in, replies out.

use protocol::ErrorCode;
use zenoh::Wait;
use zenoh::query::Query;

use super::Server;

/// Answers one query: the method is the key's last chunk; the reply is the encoded result or an
/// error reply `{code, message}`. A failed send (the client left) is only logged.
pub fn answer_query(server: &Server, query: &Query) {
    let key = query.key_expr().as_str();
    let method = key.rsplit('/').next().unwrap_or_default();
    let payload = query.payload().map(|p| p.to_bytes()).unwrap_or_default();
    let sent = match server.answer(method, &payload) {
        Ok(bytes) => query.reply(query.key_expr().clone(), bytes).wait(),
        Err(err) => {
            if err.code == ErrorCode::Internal {
                tracing::warn!("{method}: {}", err.message);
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
