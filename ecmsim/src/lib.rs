//! ECMSim: a laparoscope simulator over surgical scenes reconstructed as coloured point clouds.
//!
//! Layout (one line per module in ARCHITECTURE.md): [`pose`] and [`camera`] hold the shared maths,
//! [`points`] the resident cloud, [`scene`] and [`trajectory`] the on-disk formats, [`generate`]
//! the synthetic benchmark, [`render`] the batched RGB-D renderers, [`picture`] PNG output,
//! [`server`] the Zenoh server, [`client`] its Rust client, [`net`] the shared Zenoh settings.

pub mod augment;
pub mod bench;
pub mod camera;
pub mod client;
pub mod demos;
pub mod discovery;
pub mod episode;
pub mod evaluate;
pub mod generate;
pub mod metrics;
pub mod net;
pub mod picture;
pub mod points;
pub mod pose;
pub mod reconstruct;
pub mod render;
pub mod rgbd;
pub mod scene;
pub mod server;
pub mod stats;
pub mod trajectory;
pub mod view_goal;
