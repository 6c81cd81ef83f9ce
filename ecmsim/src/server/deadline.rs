//! Request deadlines: a request's `timeout_ms`, counted from the query's arrival at this
//! server (so time spent queued for a worker counts). Work is checked against it before it
//! starts and between the render chunks of a `demos` page; past it, the rest is dropped and the
//! reply is `deadline_exceeded` (which a client that gave up never reads).

use std::time::{Duration, Instant};

use protocol::{ErrorCode, ErrorReply};

/// When a request stops being worth answering.
#[derive(Debug, Clone, Copy)]
pub struct Deadline {
    arrived: Instant,
    timeout: Option<Duration>,
}

impl Deadline {
    /// A request that arrived at `arrived` with the envelope's `timeout_ms` (None: never).
    pub fn new(arrived: Instant, timeout_ms: Option<u64>) -> Deadline {
        Deadline {
            arrived,
            timeout: timeout_ms.map(Duration::from_millis),
        }
    }

    /// Whether the deadline has passed.
    pub fn passed(&self) -> bool {
        self.timeout.is_some_and(|t| self.arrived.elapsed() >= t)
    }

    /// `deadline_exceeded` once the deadline has passed; `progress` says how far the work got.
    pub fn check(&self, progress: impl FnOnce() -> String) -> Result<(), ErrorReply> {
        match self.timeout {
            Some(t) if self.passed() => Err(ErrorReply::new(
                ErrorCode::DeadlineExceeded,
                format!(
                    "timeout_ms = {} passed {} ms after the request arrived, {}; the rest was dropped",
                    t.as_millis(),
                    self.arrived.elapsed().as_millis(),
                    progress()
                ),
            )),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_deadline_passes_once_its_timeout_has_elapsed() {
        let long_ago = Instant::now() - Duration::from_millis(50);
        assert!(Deadline::new(long_ago, Some(10)).passed());
        assert!(!Deadline::new(long_ago, Some(60_000)).passed());
        assert!(!Deadline::new(long_ago, None).passed());
        let err = Deadline::new(long_ago, Some(0))
            .check(|| "before any work".into())
            .unwrap_err();
        assert_eq!(err.code, ErrorCode::DeadlineExceeded);
        assert!(err.message.contains("timeout_ms = 0") && err.message.contains("before any work"));
        assert!(Deadline::new(long_ago, None).check(|| unreachable!()).is_ok());
    }
}
