//! The wgpu backend: the CPU backend's splat + fill rule as compute shaders (`splat.wgsl`).
//!
//! Each scene is uploaded once as its own storage buffer of 16-byte points (position, colour).
//! A batch is cut into chunks that fit the device's buffer limits; within a chunk the views are
//! grouped by scene so that each group is one dispatch with that scene's bind group. Per chunk the
//! CPU only writes the view constants, records the dispatches (clear; depth splat and index
//! splat, or one 64-bit key splat where the adapter has 64-bit atomics; resolve) and a copy, and
//! reads back 8 bytes a pixel. At [`Detail::Lod`] it also writes each view's chunk strides
//! (`render::lod`, the CPU backend's), which the splat passes read to skip the points a frame
//! does not need.

use std::fmt;
use std::sync::{Arc, Mutex, mpsc};

use rayon::prelude::*;
use wgpu::util::DeviceExt;

use super::lod::{self, Detail};
use super::{FILL_RATIO, RenderError, Renderer, RgbdBatch, View, ViewParams, check_views};
use crate::points::{CHUNK, PointCloud, unpack_rgb};

const SHADER: &str = include_str!("splat.wgsl");

/// Start of the part of `splat.wgsl` that needs 64-bit atomics.
const INT64_MARKER: &str = "\n// INT64:";

/// Adapter features the single-pass (64-bit key) splat needs.
const INT64_FEATURES: wgpu::Features =
    wgpu::Features::SHADER_INT64.union(wgpu::Features::SHADER_INT64_ATOMIC_MIN_MAX);

/// Workgroup sizes fixed in `splat.wgsl`.
const SPLAT_GROUP: u32 = 256;
const TILE: u32 = 16;

/// Cap on any one per-chunk buffer, whatever the device allows: three of them (z-buffer, output,
/// staging) live at once, and chunks this large already amortise the per-submit cost.
const MAX_CHUNK_BYTES: u64 = 128 << 20;

/// Bytes a pixel in the output (rgb, depth); the two z-buffer planes take as much together.
const PIXEL_BYTES: u64 = 8;

/// Points each splat thread aims to handle: enough to amortise loading its view, which dominates
/// on software adapters, while still leaving a large batch ample parallelism.
const POINTS_PER_THREAD: u32 = 16;

/// Fewest splat workgroups per dispatch worth having before points per thread are raised, so
/// small batches still fill a real GPU.
const MIN_SPLAT_GROUPS: u32 = 1024;

/// How to open a [`GpuRenderer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GpuOptions {
    /// Refuse software adapters (device type `Cpu`, e.g. lavapipe) with
    /// [`RenderError::NoAdapter`].
    pub real_gpu_only: bool,
    /// Splat whole 64-bit keys in one pass where the adapter has 64-bit atomic min; otherwise,
    /// or when false, use two 32-bit passes. Both give the same images.
    pub int64_atomics: bool,
    /// Every point, or each chunk thinned to its footprint (`render::lod`).
    pub detail: Detail,
}

impl Default for GpuOptions {
    fn default() -> Self {
        Self {
            real_gpu_only: false,
            int64_atomics: true,
            detail: Detail::Exact,
        }
    }
}

/// One view as the shader reads it: the shared constants plus the image slot it renders into.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuView {
    params: ViewParams,
    frame: u32,
    /// First of this view's chunk strides in the strides buffer (LOD only).
    stride_base: u32,
    pad: [u32; 2],
}

/// The run of views sharing one scene, bound with a dynamic offset per dispatch.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuBatch {
    view_base: u32,
    view_count: u32,
    point_count: u32,
    pad: u32,
}

/// A scene resident on the device.
struct Scene {
    /// The host copy, shared with the catalog: its chunks give the per-view strides.
    cloud: Arc<PointCloud>,
    bind_group: wgpu::BindGroup,
}

/// Per-chunk buffers, sized for the largest chunk seen so far.
struct FrameBuffers {
    frames: usize,
    groups: usize,
    /// Capacity of `strides`, in u32.
    stride_words: usize,
    views: wgpu::Buffer,
    strides: wgpu::Buffer,
    batches: wgpu::Buffer,
    output: wgpu::Buffer,
    staging: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
}

/// Renders with wgpu compute shaders; images match [`super::CpuRenderer`] pixel for pixel except
/// where the device's division or fused multiply-add rounds a projection differently.
pub struct GpuRenderer {
    width: u32,
    height: u32,
    name: String,
    device: wgpu::Device,
    queue: wgpu::Queue,
    frame_layout: wgpu::BindGroupLayout,
    scene_layout: wgpu::BindGroupLayout,
    clear: wgpu::ComputePipeline,
    /// One pass with 64-bit keys, or depth then index with 32-bit ones.
    splat: Vec<wgpu::ComputePipeline>,
    packed_keys: bool,
    detail: Detail,
    resolve: wgpu::ComputePipeline,
    scenes: Vec<Scene>,
    buffers: Option<FrameBuffers>,
    /// Most frames whose per-pixel buffers fit the device limits.
    chunk_frames: usize,
    /// Byte stride of [`GpuBatch`] entries (the dynamic-offset alignment).
    batch_stride: u64,
    max_groups: u32,
    max_binding: u64,
    /// Set by the device-lost callback and by errors that escaped every error scope; both are
    /// reported by the next call instead of wgpu's default panic.
    failure: Arc<Mutex<Option<String>>>,
}

impl fmt::Debug for GpuRenderer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("GpuRenderer")
            .field("name", &self.name)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("scenes", &self.scenes.len())
            .field("chunk_frames", &self.chunk_frames)
            .field("packed_keys", &self.packed_keys)
            .finish_non_exhaustive()
    }
}

fn gpu_err(e: impl fmt::Display) -> RenderError {
    RenderError::Gpu(e.to_string())
}

/// Captures every validation, out-of-memory and internal error raised by `f` on this thread.
fn scoped<T>(device: &wgpu::Device, f: impl FnOnce() -> Result<T, RenderError>) -> Result<T, RenderError> {
    let internal = device.push_error_scope(wgpu::ErrorFilter::Internal);
    let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let result = f();
    // Popped in reverse order of pushing, as wgpu requires; all three even when `f` failed.
    let errors = [
        pollster::block_on(validation.pop()),
        pollster::block_on(oom.pop()),
        pollster::block_on(internal.pop()),
    ];
    match errors.into_iter().flatten().next() {
        Some(e) => Err(gpu_err(e)),
        None => result,
    }
}

/// The shader, without its 64-bit section unless `int64` (it would not compile without it).
fn shader_source(int64: bool) -> &'static str {
    match SHADER.split_once(INT64_MARKER) {
        Some((base, _)) if !int64 => base,
        _ => SHADER,
    }
}

fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl GpuRenderer {
    /// Opens the high-performance adapter (backends from `WGPU_BACKEND` and the other `WGPU_*`
    /// variables) and builds the pipelines for `width`×`height` images. With `real_gpu_only`,
    /// software adapters such as lavapipe are refused with [`RenderError::NoAdapter`].
    pub fn new(width: u32, height: u32, real_gpu_only: bool) -> Result<Self, RenderError> {
        Self::with_detail(width, height, real_gpu_only, Detail::Exact)
    }

    /// [`GpuRenderer::new`] at a level of detail.
    pub fn with_detail(
        width: u32,
        height: u32,
        real_gpu_only: bool,
        detail: Detail,
    ) -> Result<Self, RenderError> {
        Self::with_options(
            width,
            height,
            GpuOptions {
                real_gpu_only,
                detail,
                ..GpuOptions::default()
            },
        )
    }

    /// [`GpuRenderer::new`] with every option spelled out.
    pub fn with_options(width: u32, height: u32, options: GpuOptions) -> Result<Self, RenderError> {
        let real_gpu_only = options.real_gpu_only;
        if width == 0 || height == 0 {
            return Err(RenderError::Gpu(format!(
                "image size {width}x{height} must be positive"
            )));
        }
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|e| RenderError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        if real_gpu_only && info.device_type == wgpu::DeviceType::Cpu {
            return Err(RenderError::NoAdapter(format!(
                "only a software adapter was found: {} ({:?}, {})",
                info.name, info.backend, info.driver_info
            )));
        }
        // The adapter's own limits rather than the WebGPU defaults: larger storage bindings mean
        // larger scenes and fewer chunks.
        let limits = adapter.limits();
        let packed_keys = options.int64_atomics && adapter.features().contains(INT64_FEATURES);
        let features = if packed_keys {
            INT64_FEATURES
        } else {
            wgpu::Features::empty()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("ecmsim"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| RenderError::NoAdapter(format!("{}: {e}", info.name)))?;

        let failure = Arc::new(Mutex::new(None::<String>));
        let sink = failure.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut slot) = sink.lock() {
                slot.get_or_insert_with(|| e.to_string());
            }
        }));
        let sink = failure.clone();
        device.set_device_lost_callback(move |reason, message| {
            if let Ok(mut slot) = sink.lock() {
                slot.get_or_insert_with(|| format!("device lost ({reason:?}): {message}"));
            }
        });

        let max_binding = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        let (zw, zh) = super::zbuf_size(width, height);
        // The z-buffer (with its guard band) is the largest per-frame buffer.
        let px_bytes = zw as u64 * zh as u64 * PIXEL_BYTES;
        let chunk_frames = (max_binding.min(MAX_CHUNK_BYTES) / px_bytes)
            .min(limits.max_compute_workgroups_per_dimension as u64)
            .min(u32::MAX as u64 / (zw as u64 * zh as u64 * 2)) as usize;
        if chunk_frames == 0 {
            return Err(RenderError::Gpu(format!(
                "a {width}x{height} frame needs {px_bytes} bytes, more than one buffer may hold"
            )));
        }
        let tiles = [zw.div_ceil(TILE), zh.div_ceil(TILE)];
        if tiles
            .iter()
            .any(|&t| t > limits.max_compute_workgroups_per_dimension)
        {
            return Err(RenderError::Gpu(format!(
                "{width}x{height} exceeds the device's workgroup grid"
            )));
        }

        let built = scoped(&device, || {
            let frame_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some("ecmsim frame"),
                entries: &[
                    storage_entry(0, true),
                    wgpu::BindGroupLayoutEntry {
                        binding: 1,
                        visibility: wgpu::ShaderStages::COMPUTE,
                        ty: wgpu::BindingType::Buffer {
                            ty: wgpu::BufferBindingType::Uniform,
                            has_dynamic_offset: true,
                            min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<GpuBatch>() as u64),
                        },
                        count: None,
                    },
                    storage_entry(2, false),
                    storage_entry(3, false),
                    storage_entry(4, false),
                    storage_entry(5, true),
                ],
            });
            let scene_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some("ecmsim scene"),
                entries: &[storage_entry(0, true)],
            });
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some("splat.wgsl"),
                source: wgpu::ShaderSource::Wgsl(shader_source(packed_keys).into()),
            });
            let clear_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("ecmsim clear"),
                bind_group_layouts: &[Some(&frame_layout)],
                immediate_size: 0,
            });
            let scene_pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("ecmsim splat"),
                bind_group_layouts: &[Some(&frame_layout), Some(&scene_layout)],
                immediate_size: 0,
            });
            let constants = [
                ("image_width", width as f64),
                ("image_height", height as f64),
                ("zbuf_width", zw as f64),
                ("zbuf_height", zh as f64),
                ("guard", super::GUARD as f64),
                ("fill_ratio", FILL_RATIO as f64),
                ("packed_keys", if packed_keys { 1.0 } else { 0.0 }),
                ("lod", if options.detail == Detail::Lod { 1.0 } else { 0.0 }),
                ("chunk_points", CHUNK as f64),
            ];
            let pipeline = |layout: &wgpu::PipelineLayout, entry: &str| {
                device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(entry),
                    layout: Some(layout),
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants: &constants,
                        ..Default::default()
                    },
                    cache: None,
                })
            };
            Ok((
                pipeline(&clear_layout, "clear"),
                if packed_keys {
                    vec![pipeline(&scene_pipeline_layout, "splat_key")]
                } else {
                    vec![
                        pipeline(&scene_pipeline_layout, "splat_depth"),
                        pipeline(&scene_pipeline_layout, "splat_index"),
                    ]
                },
                pipeline(&scene_pipeline_layout, "resolve"),
                frame_layout,
                scene_layout,
            ))
        })?;
        let (clear, splat, resolve, frame_layout, scene_layout) = built;

        let align = limits.min_uniform_buffer_offset_alignment.max(1) as u64;
        let batch_stride = (std::mem::size_of::<GpuBatch>() as u64).div_ceil(align) * align;
        Ok(Self {
            width,
            height,
            name: format!(
                "wgpu ({}, {:?}{})",
                info.name,
                info.backend,
                if options.detail == Detail::Lod {
                    ", lod"
                } else {
                    ""
                }
            ),
            device,
            queue,
            frame_layout,
            scene_layout,
            clear,
            splat,
            packed_keys,
            detail: options.detail,
            resolve,
            scenes: Vec::new(),
            buffers: None,
            chunk_frames,
            batch_stride,
            max_groups: limits.max_compute_workgroups_per_dimension,
            max_binding,
            failure,
        })
    }

    /// True when splatting uses 64-bit atomics (one pass) rather than two 32-bit passes.
    pub fn uses_int64_atomics(&self) -> bool {
        self.packed_keys
    }

    /// Most frames rendered per submission; larger batches are split into chunks of this size.
    pub fn chunk_frames(&self) -> usize {
        self.chunk_frames
    }

    fn check_failure(&self) -> Result<(), RenderError> {
        match self.failure.lock() {
            Ok(slot) => slot.as_ref().map_or(Ok(()), |m| Err(RenderError::Gpu(m.clone()))),
            Err(_) => Err(RenderError::Gpu("error state poisoned".into())),
        }
    }

    /// Makes sure the per-chunk buffers hold `frames` frames, `groups` scene runs and
    /// `stride_words` chunk strides.
    fn ensure_buffers(&mut self, frames: usize, groups: usize, stride_words: usize) {
        if let Some(b) = &self.buffers
            && b.frames >= frames
            && b.groups >= groups
            && b.stride_words >= stride_words
        {
            return;
        }
        let old = self
            .buffers
            .as_ref()
            .map_or((0, 0, 0), |b| (b.frames, b.groups, b.stride_words));
        let frames = frames.max(old.0);
        let groups = groups.max(old.1);
        // At least one word: a binding cannot be empty (exact renders read none).
        let stride_words = stride_words.max(old.2).max(1);
        let px_bytes = self.width as u64 * self.height as u64 * PIXEL_BYTES * frames as u64;
        let (zw, zh) = super::zbuf_size(self.width, self.height);
        let zbuf_bytes = zw as u64 * zh as u64 * PIXEL_BYTES * frames as u64;
        let buffer = |label: &str, size: u64, usage: wgpu::BufferUsages| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        use wgpu::BufferUsages as U;
        let views = buffer(
            "ecmsim views",
            (frames * std::mem::size_of::<GpuView>()) as u64,
            U::STORAGE | U::COPY_DST,
        );
        let strides = buffer(
            "ecmsim chunk strides",
            (stride_words * 4) as u64,
            U::STORAGE | U::COPY_DST,
        );
        let batches = buffer(
            "ecmsim batches",
            groups as u64 * self.batch_stride,
            U::UNIFORM | U::COPY_DST,
        );
        // Packed keys fill binding 2 alone; binding 4 then only needs to exist.
        let (depth_bytes, index_bytes) = if self.packed_keys {
            (zbuf_bytes, 16)
        } else {
            (zbuf_bytes / 2, zbuf_bytes / 2)
        };
        let depth = buffer("ecmsim zbuf keys", depth_bytes, U::STORAGE);
        let index = buffer("ecmsim zbuf index", index_bytes, U::STORAGE);
        let output = buffer("ecmsim output", px_bytes, U::STORAGE | U::COPY_SRC);
        let staging = buffer("ecmsim staging", px_bytes, U::MAP_READ | U::COPY_DST);
        let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("ecmsim frame"),
            layout: &self.frame_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: views.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &batches,
                        offset: 0,
                        size: wgpu::BufferSize::new(std::mem::size_of::<GpuBatch>() as u64),
                    }),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: depth.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: output.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: index.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 5,
                    resource: strides.as_entire_binding(),
                },
            ],
        });
        self.buffers = Some(FrameBuffers {
            frames,
            groups,
            stride_words,
            views,
            strides,
            batches,
            output,
            staging,
            bind_group,
        });
    }

    /// Renders `views` (at most `chunk_frames`) into frames `0..views.len()` of `rgb`/`depth`.
    fn render_chunk(&mut self, views: &[View], rgb: &mut [u8], depth: &mut [f32]) -> Result<(), RenderError> {
        // Sorted by scene so each scene's views are one contiguous run and one dispatch.
        let mut order: Vec<usize> = (0..views.len()).collect();
        order.sort_by_key(|&i| views[i].scene);
        let mut stride_base = 0usize;
        let gpu_views: Vec<GpuView> = order
            .iter()
            .map(|&i| {
                let base = stride_base;
                if self.detail == Detail::Lod {
                    stride_base += self.scenes[views[i].scene].cloud.chunks().len();
                }
                GpuView {
                    params: ViewParams::new(&views[i]),
                    frame: i as u32,
                    stride_base: base as u32,
                    pad: [0; 2],
                }
            })
            .collect();
        // The CPU backend's strides, view by view (a few hundred chunks each).
        let strides: Vec<u32> = if self.detail == Detail::Lod {
            let per_view: Vec<Vec<u32>> = gpu_views
                .par_iter()
                .zip(order.par_iter())
                .map(|(g, &i)| {
                    let scene = &self.scenes[views[i].scene];
                    let mut out = Vec::new();
                    lod::strides(&g.params, &scene.cloud, Detail::Lod, &mut out);
                    out
                })
                .collect();
            per_view.concat()
        } else {
            Vec::new()
        };
        let mut runs: Vec<(usize, GpuBatch)> = Vec::new();
        for (k, &i) in order.iter().enumerate() {
            let scene = views[i].scene;
            match runs.last_mut() {
                Some((s, b)) if *s == scene => b.view_count += 1,
                _ => runs.push((
                    scene,
                    GpuBatch {
                        view_base: k as u32,
                        view_count: 1,
                        point_count: self.scenes[scene].cloud.len() as u32,
                        pad: 0,
                    },
                )),
            }
        }
        self.ensure_buffers(views.len(), runs.len(), strides.len());
        let Some(buf) = &self.buffers else {
            return Err(RenderError::Gpu("frame buffers missing".into()));
        };

        self.queue
            .write_buffer(&buf.views, 0, bytemuck::cast_slice(&gpu_views));
        if !strides.is_empty() {
            self.queue
                .write_buffer(&buf.strides, 0, bytemuck::cast_slice(&strides));
        }
        let mut batch_bytes = vec![0u8; runs.len() * self.batch_stride as usize];
        for (k, (_, b)) in runs.iter().enumerate() {
            let at = k * self.batch_stride as usize;
            batch_bytes[at..at + std::mem::size_of::<GpuBatch>()].copy_from_slice(bytemuck::bytes_of(b));
        }
        self.queue.write_buffer(&buf.batches, 0, &batch_bytes);

        let frames = views.len() as u32;
        let tiles = (self.width.div_ceil(TILE), self.height.div_ceil(TILE));
        let (zw, zh) = super::zbuf_size(self.width, self.height);
        let zbuf_tiles = (zw.div_ceil(TILE), zh.div_ceil(TILE));
        let offset = |k: usize| (k as u64 * self.batch_stride) as u32;
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("ecmsim render"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("ecmsim splat"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.clear);
            pass.set_bind_group(0, &buf.bind_group, &[0]);
            pass.dispatch_workgroups(zbuf_tiles.0, zbuf_tiles.1, frames);
            // wgpu orders dispatches in a pass with barriers on the storage buffers, so the clear
            // lands first and every depth splat finishes before the index splats compare with it.
            for pipeline in &self.splat {
                pass.set_pipeline(pipeline);
                for (k, (scene, b)) in runs.iter().enumerate() {
                    if b.point_count == 0 {
                        continue;
                    }
                    let groups = splat_groups(b.point_count, b.view_count, self.max_groups);
                    pass.set_bind_group(0, &buf.bind_group, &[offset(k)]);
                    pass.set_bind_group(1, &self.scenes[*scene].bind_group, &[]);
                    pass.dispatch_workgroups(groups, b.view_count, 1);
                }
            }
            pass.set_pipeline(&self.resolve);
            for (k, (scene, b)) in runs.iter().enumerate() {
                pass.set_bind_group(0, &buf.bind_group, &[offset(k)]);
                pass.set_bind_group(1, &self.scenes[*scene].bind_group, &[]);
                pass.dispatch_workgroups(tiles.0, tiles.1, b.view_count);
            }
        }
        let bytes = self.width as u64 * self.height as u64 * PIXEL_BYTES * frames as u64;
        encoder.copy_buffer_to_buffer(&buf.output, 0, &buf.staging, 0, bytes);
        self.queue.submit([encoder.finish()]);

        let slice = buf.staging.slice(..bytes);
        let (tx, rx) = mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(gpu_err)?;
        rx.try_recv()
            .map_err(|_| RenderError::Gpu("staging buffer was not mapped".into()))?
            .map_err(gpu_err)?;
        let px = self.width as usize * self.height as usize;
        let read = slice.get_mapped_range().map_err(gpu_err).map(|data| {
            data.par_chunks(px * PIXEL_BYTES as usize)
                .zip(rgb.par_chunks_mut(px * 3))
                .zip(depth.par_chunks_mut(px))
                .for_each(|((src, rgb), depth)| unpack_frame(src, rgb, depth));
        });
        // Unmapped even after a failed read, so the next chunk can map the buffer again.
        buf.staging.unmap();
        read
    }
}

/// Workgroups along x for a splat over `points` points and `views` views.
fn splat_groups(points: u32, views: u32, max_groups: u32) -> u32 {
    let one_point_each = points.div_ceil(SPLAT_GROUP);
    let amortised = points.div_ceil(SPLAT_GROUP * POINTS_PER_THREAD);
    let to_fill = MIN_SPLAT_GROUPS.div_ceil(views.max(1));
    amortised.max(to_fill.min(one_point_each)).clamp(1, max_groups)
}

/// Splits one frame of (packed rgb, depth bits) pixels into the output layout.
fn unpack_frame(src: &[u8], rgb: &mut [u8], depth: &mut [f32]) {
    for ((s, c), d) in src
        .chunks_exact(PIXEL_BYTES as usize)
        .zip(rgb.chunks_exact_mut(3))
        .zip(depth.iter_mut())
    {
        let word = |k: usize| u32::from_ne_bytes([s[k], s[k + 1], s[k + 2], s[k + 3]]);
        c.copy_from_slice(&unpack_rgb(word(0)));
        *d = f32::from_bits(word(4));
    }
}

impl Renderer for GpuRenderer {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn add_scene(&mut self, cloud: Arc<PointCloud>) -> Result<usize, RenderError> {
        self.check_failure()?;
        let n = cloud.len();
        let bytes = n as u64 * 16;
        if n >= u32::MAX as usize || bytes > self.max_binding {
            return Err(RenderError::Gpu(format!(
                "a scene of {n} points needs {bytes} bytes; the device binds at most {}",
                self.max_binding
            )));
        }
        // Empty scenes still need a non-empty binding; `point_count` keeps the shader off it.
        let mut data: Vec<[u32; 4]> = Vec::with_capacity(n.max(1));
        data.extend(
            cloud
                .xs()
                .iter()
                .zip(cloud.ys())
                .zip(cloud.zs())
                .zip(cloud.colors())
                .map(|(((x, y), z), c)| [x.to_bits(), y.to_bits(), z.to_bits(), *c]),
        );
        if data.is_empty() {
            data.push([0; 4]);
        }
        let scene = scoped(&self.device, || {
            let buffer = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("ecmsim points"),
                contents: bytemuck::cast_slice(&data),
                usage: wgpu::BufferUsages::STORAGE,
            });
            let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("ecmsim scene"),
                layout: &self.scene_layout,
                entries: &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: buffer.as_entire_binding(),
                }],
            });
            Ok(Scene {
                cloud: cloud.clone(),
                bind_group,
            })
        })?;
        self.scenes.push(scene);
        Ok(self.scenes.len() - 1)
    }

    fn render(&mut self, views: &[View], out: &mut RgbdBatch) -> Result<(), RenderError> {
        check_views(views, self.scenes.len(), (self.width, self.height))?;
        self.check_failure()?;
        out.reset(self.width, self.height, views.len());
        let px = self.width as usize * self.height as usize;
        let device = self.device.clone();
        let chunk = self.chunk_frames;
        for (k, views) in views.chunks(chunk).enumerate() {
            let first = k * chunk;
            let last = first + views.len();
            let rgb = &mut out.rgb[first * px * 3..last * px * 3];
            let depth = &mut out.depth[first * px..last * px];
            scoped(&device, || self.render_chunk(views, rgb, depth))?;
        }
        self.check_failure()
    }
}
