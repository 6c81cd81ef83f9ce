//! Batched RGB-D rendering of point clouds: a rayon CPU backend and a wgpu compute backend that
//! produce the same images.
//!
//! # Splat footprint rule
//! 1. **Splat**: every point inside the view frustum (near ≤ z ≤ far) lands on exactly one pixel,
//!    `(⌊u + ½⌋, ⌊v + ½⌋)` for its projection `(u, v)` (OpenCV: pixel centres at integers), of a
//!    z-buffer that extends [`GUARD`] pixel beyond the image on every side. Each
//!    pixel keeps the nearest point; equal depths go to the lower point index, so the result does
//!    not depend on thread scheduling. The key `depth_bits << 32 | index` orders both at once.
//! 2. **Fill**: a pixel then shows the nearest point of its 3×3 neighbourhood if it is empty or
//!    if its own point is more than [`FILL_RATIO`] times farther than that neighbour (it sees a far
//!    surface through a gap in a near one). Otherwise it keeps its own point. A pixel that is
//!    still empty (nothing in its 3×3 window) shows the nearest point of its 5×5 window.
//!
//! So a point covers its own pixel, the 8 around it wherever nothing at least 1/20 nearer is
//! there, and the ring beyond those where nothing else is at all: gaps up to 4 px between points
//! close (the image border included, thanks to the guard band); silhouettes grow by one pixel
//! over farther surfaces and by two against empty background.
//! Depth is the chosen point's camera z (mm); 0 = empty.

pub mod cpu;
pub mod gpu;
pub mod lod;
pub mod parity;
mod view;

use std::sync::Arc;

pub use cpu::CpuRenderer;
pub use gpu::GpuOptions;
pub use gpu::GpuRenderer;
pub use lod::Detail;
pub use view::{Frustum, View, ViewParams};

use crate::points::PointCloud;

/// A pixel whose own point is farther than this multiple of its nearest 3×3 neighbour's depth
/// shows the neighbour instead (see the module docs).
pub const FILL_RATIO: f32 = 1.05;

/// Key of an empty pixel in the z-buffer.
pub const EMPTY_KEY: u64 = u64::MAX;

/// Width of the z-buffer's guard band (px): points up to two pixels outside the image are
/// splatted too, so the fill rule treats border pixels like any other.
pub const GUARD: u32 = 2;

/// Z-buffer size (width, height) for a `width`×`height` image: the image plus the guard band.
pub fn zbuf_size(width: u32, height: u32) -> (u32, u32) {
    (width + 2 * GUARD, height + 2 * GUARD)
}

/// Output of one batched render: `frames` images of `height`×`width`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RgbdBatch {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Number of frames.
    pub frames: usize,
    /// RGB, `frames × height × width × 3`, row-major, C order.
    pub rgb: Vec<u8>,
    /// Depth along the camera z axis (mm, 0 = no point), `frames × height × width`.
    pub depth: Vec<f32>,
}

impl RgbdBatch {
    /// Resizes the buffers for `frames` images (keeps allocations when they fit).
    pub fn reset(&mut self, width: u32, height: u32, frames: usize) {
        let px = width as usize * height as usize * frames;
        self.width = width;
        self.height = height;
        self.frames = frames;
        self.rgb.resize(px * 3, 0);
        self.depth.resize(px, 0.0);
    }

    /// Pixels per frame.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// RGB of frame `i`.
    pub fn rgb_frame(&self, i: usize) -> &[u8] {
        let n = self.pixels() * 3;
        &self.rgb[i * n..(i + 1) * n]
    }

    /// Depth of frame `i`.
    pub fn depth_frame(&self, i: usize) -> &[f32] {
        let n = self.pixels();
        &self.depth[i * n..(i + 1) * n]
    }
}

/// Which backend to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RendererKind {
    /// A real GPU adapter if there is one, else the CPU backend.
    Auto,
    /// rayon on the CPU.
    Cpu,
    /// wgpu compute shaders (any adapter, including software ones such as lavapipe).
    Wgpu,
}

/// Why a render could not be done.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A view names a scene slot that was never added.
    #[error("view {view} names scene slot {slot}, but only {count} scenes were added")]
    UnknownScene {
        /// Index of the view in the batch.
        view: usize,
        /// The slot it named.
        slot: usize,
        /// Scenes added so far.
        count: usize,
    },
    /// A view's pose or clipping planes are not finite or not ordered.
    #[error("view {view}: {message}")]
    BadView {
        /// Index of the view in the batch.
        view: usize,
        /// What is wrong.
        message: String,
    },
    /// No wgpu adapter could be found or opened.
    #[error("no usable wgpu adapter: {0}")]
    NoAdapter(String),
    /// The GPU reported an error.
    #[error("wgpu: {0}")]
    Gpu(String),
}

/// A check run on each rendered frame: its index in the batch and its depth
/// ([`Renderer::render_inspect`]).
pub type Inspect<'a> = dyn Fn(usize, &[f32]) + Sync + 'a;

/// A batched RGB-D renderer over a set of scenes uploaded once.
pub trait Renderer: Send {
    /// Backend name for logs and benchmarks (`cpu`, or `wgpu (<adapter>)`).
    fn name(&self) -> String;

    /// Output size (width, height).
    fn size(&self) -> (u32, u32);

    /// Makes a cloud renderable and returns its slot (slots count up from 0).
    fn add_scene(&mut self, cloud: Arc<PointCloud>) -> Result<usize, RenderError>;

    /// Renders one frame per view into `out` (resized to fit). Each view's intrinsics must be
    /// of the renderer's size.
    fn render(&mut self, views: &[View], out: &mut RgbdBatch) -> Result<(), RenderError>;

    /// [`Renderer::render`], then `inspect(k, depth)` on every frame `k` (in parallel, in no
    /// particular order). The CPU backend calls it on the thread that drew the frame, as soon as
    /// it is drawn, while the frame is still in that core's cache. The default renders the
    /// batch and then inspects it.
    fn render_inspect(
        &mut self,
        views: &[View],
        out: &mut RgbdBatch,
        inspect: &Inspect<'_>,
    ) -> Result<(), RenderError> {
        use rayon::prelude::*;
        self.render(views, out)?;
        let px = out.pixels().max(1);
        out.depth
            .par_chunks(px)
            .enumerate()
            .for_each(|(k, d)| inspect(k, d));
        Ok(())
    }
}

/// Creates a renderer of the given kind for `width`×`height` images that draws every point.
///
/// `Auto` takes a wgpu adapter only if it is a real GPU (not a CPU/software adapter), and logs
/// its choice.
pub fn create(kind: RendererKind, width: u32, height: u32) -> Result<Box<dyn Renderer>, RenderError> {
    create_with_detail(kind, width, height, Detail::Exact)
}

/// [`create`] at a level of detail (`render::lod`).
pub fn create_with_detail(
    kind: RendererKind,
    width: u32,
    height: u32,
    detail: Detail,
) -> Result<Box<dyn Renderer>, RenderError> {
    match kind {
        RendererKind::Cpu => Ok(Box::new(CpuRenderer::with_detail(width, height, detail))),
        RendererKind::Wgpu => Ok(Box::new(GpuRenderer::with_detail(width, height, false, detail)?)),
        RendererKind::Auto => match GpuRenderer::with_detail(width, height, true, detail) {
            Ok(gpu) => {
                tracing::info!("renderer auto: using {}", gpu.name());
                Ok(Box::new(gpu))
            }
            Err(e) => {
                tracing::info!("renderer auto: using cpu ({e})");
                Ok(Box::new(CpuRenderer::with_detail(width, height, detail)))
            }
        },
    }
}

/// The concrete backend `kind` stands for on this machine, decided once: `Auto` is `Wgpu` when
/// a real GPU adapter opens (the adapter `create(Wgpu, ..)` then opens too), else `Cpu`.
pub fn resolve(kind: RendererKind) -> RendererKind {
    match kind {
        RendererKind::Auto => match GpuRenderer::new(8, 8, true) {
            Ok(gpu) => {
                tracing::info!("renderer auto: using {}", gpu.name());
                RendererKind::Wgpu
            }
            Err(e) => {
                tracing::info!("renderer auto: using cpu ({e})");
                RendererKind::Cpu
            }
        },
        other => other,
    }
}

/// Validates views against the number of scenes; shared by the backends.
pub(crate) fn check_views(views: &[View], scenes: usize, size: (u32, u32)) -> Result<(), RenderError> {
    for (i, v) in views.iter().enumerate() {
        if (v.intrinsics.width, v.intrinsics.height) != size {
            return Err(RenderError::BadView {
                view: i,
                message: format!(
                    "intrinsics are {}x{}, the renderer draws {}x{} (scale them with Intrinsics::scaled_to)",
                    v.intrinsics.width, v.intrinsics.height, size.0, size.1
                ),
            });
        }
        if v.scene >= scenes {
            return Err(RenderError::UnknownScene {
                view: i,
                slot: v.scene,
                count: scenes,
            });
        }
        v.check()
            .map_err(|message| RenderError::BadView { view: i, message })?;
    }
    Ok(())
}
