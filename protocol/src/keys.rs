//! Zenoh key expressions.

/// Root of every key.
pub const ROOT: &str = "ecmsim";

/// Default namespace (one per server or server pool).
pub const DEFAULT_NAMESPACE: &str = "default";

/// The methods, each a key `ecmsim/<namespace>/<method>`.
pub const METHODS: [&str; 8] = [
    "info", "ping", "create", "reset", "step", "expert", "close", "demos",
];

/// `ecmsim/<namespace>/<method>`.
pub fn method(namespace: &str, method: &str) -> String {
    format!("{ROOT}/{namespace}/{method}")
}

/// What the server's queryable serves: `ecmsim/<namespace>/**` (keys deeper than a method get
/// `unknown_method` rather than silence).
pub fn all_methods(namespace: &str) -> String {
    format!("{ROOT}/{namespace}/**")
}

/// A client's liveliness token: `ecmsim/<namespace>/client/<client_id>`.
pub fn client_token(namespace: &str, client_id: &str) -> String {
    format!("{ROOT}/{namespace}/client/{client_id}")
}

/// What the server watches: `ecmsim/<namespace>/client/*`.
pub fn all_client_tokens(namespace: &str) -> String {
    format!("{ROOT}/{namespace}/client/*")
}

/// A server's liveliness token: `ecmsim/<namespace>/server/<server_id>`. It lives as long as the
/// server serves; what the server offers is in its `info` (splits, their digests, capacity).
pub fn server_token(namespace: &str, server_id: &str) -> String {
    format!("{ROOT}/{namespace}/server/{server_id}")
}

/// Every server's token, in every namespace: `ecmsim/*/server/*` (`ecmsim servers`).
pub const ALL_SERVER_TOKENS: &str = "ecmsim/*/server/*";

/// `(namespace, server_id)` of a server token's key.
pub fn parse_server_token(key: &str) -> Option<(&str, &str)> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let (ns, rest) = rest.split_once('/')?;
    let id = rest.strip_prefix("server/")?;
    (valid_chunk(ns) && valid_chunk(id)).then_some((ns, id))
}

/// Checks that a namespace or client id is one non-empty key chunk of `[A-Za-z0-9_.-]`.
pub fn valid_chunk(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 128
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}
