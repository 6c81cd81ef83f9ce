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

/// Checks that a namespace or client id is one non-empty key chunk of `[A-Za-z0-9_.-]`.
pub fn valid_chunk(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 128
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}
