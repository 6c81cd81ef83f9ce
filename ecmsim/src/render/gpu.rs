//! The wgpu backend (placeholder until the compute pipeline lands).

use std::sync::Arc;

use super::{RenderError, Renderer, RgbdBatch, View};
use crate::points::PointCloud;

/// Renders with wgpu compute shaders.
#[derive(Debug)]
pub struct GpuRenderer {
    width: u32,
    height: u32,
}

impl GpuRenderer {
    /// Opens an adapter; with `real_gpu_only`, software adapters are refused.
    pub fn new(width: u32, height: u32, real_gpu_only: bool) -> Result<Self, RenderError> {
        let _ = (width, height, real_gpu_only);
        Err(RenderError::NoAdapter("wgpu backend not built yet".into()))
    }
}

impl Renderer for GpuRenderer {
    fn name(&self) -> String {
        "wgpu".into()
    }
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }
    fn add_scene(&mut self, _cloud: Arc<PointCloud>) -> Result<usize, RenderError> {
        unimplemented!()
    }
    fn render(&mut self, _views: &[View], _out: &mut RgbdBatch) -> Result<(), RenderError> {
        unimplemented!()
    }
}
