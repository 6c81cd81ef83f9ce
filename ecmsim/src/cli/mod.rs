//! One module per subcommand: its arguments (a `clap::Args` struct) and the function that runs
//! it; `main.rs` only parses and dispatches.

pub mod bench_episode;
pub mod bench_reconstruct;
pub mod bench_render;
pub mod bench_step;
pub mod demos;
pub mod expert;
pub mod plot_trajectories;
pub mod reconstruct;
pub mod render;
pub mod router;
pub mod scenes;
pub mod serve;
pub mod servers;
