//! Subcommands that talk Zenoh: `serve` and `bench step`.

pub mod bench_step;
pub mod serve;
