//! Subcommands that talk Zenoh: `serve`, `router` and `bench step`.

pub mod bench_step;
pub mod router;
pub mod serve;
