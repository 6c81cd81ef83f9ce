//! Error replies and local decoding errors.

use serde::{Deserialize, Serialize};

/// What went wrong, as a stable snake_case code on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The payload is not MessagePack, or a field is missing or of the wrong type.
    Malformed,
    /// Well-formed but invalid: a wrong tensor shape or dtype, an out-of-range value.
    BadRequest,
    /// An action component is NaN or infinite (nothing moved).
    NonFiniteAction,
    /// No such group (never created, closed, or freed by its lease).
    UnknownGroup,
    /// No such scene name.
    UnknownScene,
    /// No such split.
    UnknownSplit,
    /// No such method key.
    UnknownMethod,
    /// The request payload exceeds `limits.max_request_bytes`.
    TooLarge,
    /// Envs per group or per server would exceed the limits.
    LimitExceeded,
    /// A step on an env whose episode has ended, with autoreset disabled (or never reset).
    NeedsReset,
    /// The client's protocol version is not the server's.
    VersionMismatch,
    /// The request's `timeout_ms` passed before its work was done; the rest was dropped.
    DeadlineExceeded,
    /// A server-side failure (rendering); the group is still usable.
    Internal,
    /// The `create` request's observation arena cannot be used (another host's file, a wrong
    /// size, a file gone, a state group): create the group without one.
    ArenaUnavailable,
}

/// An error reply: sent with Zenoh's `reply_err`, payload a map `{code, message}`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[error("{code:?}: {message}")]
pub struct ErrorReply {
    /// Machine-readable code.
    pub code: ErrorCode,
    /// Human-readable detail.
    pub message: String,
}

impl ErrorReply {
    /// An error reply.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }
}

/// Local failures of encoding and decoding.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// Not a valid message of the expected type.
    #[error("malformed message: {0}")]
    Decode(#[from] rmp_serde::decode::Error),
    /// Maps and arrays nested deeper than [`crate::MAX_NESTING`].
    #[error(
        "malformed message: nesting deeper than {} levels of maps and arrays",
        crate::MAX_NESTING
    )]
    TooDeep,
    /// A tensor's dtype, shape or byte count is inconsistent.
    #[error("bad tensor: {0}")]
    BadTensor(String),
}
