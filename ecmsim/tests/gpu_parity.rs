//! The wgpu backend against the CPU backend on procedural scenes with occlusion.
//!
//! The GPU tests need a wgpu adapter; lavapipe (Mesa's Vulkan on the CPU) is enough. Without one
//! they fail, unless `ECMSIM_SKIP_GPU_TESTS=1` asks to skip them.

use std::sync::Arc;

use ecmsim::camera::Intrinsics;
use ecmsim::points::PointCloud;
use ecmsim::pose::look_at;
use ecmsim::render::gpu::GpuOptions;
use ecmsim::render::{CpuRenderer, Detail, GpuRenderer, RenderError, Renderer, RgbdBatch, View, ViewParams};
use nalgebra::Vector3;

const SHADER: &str = include_str!("../src/render/splat.wgsl");

/// Where the shader's 64-bit section starts (`gpu.rs` cuts the source there).
const INT64_MARKER: &str = "\n// INT64:";

/// splitmix64: a fixed-seed generator without extra dependencies.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    fn color(&mut self) -> [u8; 3] {
        let v = self.next_u64();
        [v as u8, (v >> 8) as u8, (v >> 16) as u8]
    }
}

/// A wavy height field over `[-half, half]²` sampled on a jittered `n`×`n` grid.
fn surface(rng: &mut Rng, n: usize, half: f32, pos: &mut Vec<[f32; 3]>, col: &mut Vec<[u8; 3]>) {
    let step = 2.0 * half / n as f32;
    for i in 0..n {
        for j in 0..n {
            let x = -half + (i as f32 + rng.range(0.1, 0.9)) * step;
            let y = -half + (j as f32 + rng.range(0.1, 0.9)) * step;
            let z = 6.0 * (x / 9.0).sin() * (y / 13.0).cos() + 2.0 * (0.05 * x * y).sin();
            pos.push([x, y, z]);
            col.push(rng.color());
        }
    }
}

/// Random points on the surface of an axis-aligned box.
fn boxed(
    rng: &mut Rng,
    lo: [f32; 3],
    hi: [f32; 3],
    count: usize,
    pos: &mut Vec<[f32; 3]>,
    col: &mut Vec<[u8; 3]>,
) {
    for _ in 0..count {
        let mut p: [f32; 3] = std::array::from_fn(|k| rng.range(lo[k], hi[k]));
        let axis = (rng.next_u64() % 3) as usize;
        p[axis] = if rng.unit() < 0.5 { lo[axis] } else { hi[axis] };
        pos.push(p);
        col.push(rng.color());
    }
}

/// Random points on a capped cylinder with axis along z.
fn cylinder(
    rng: &mut Rng,
    centre: [f32; 2],
    radius: f32,
    z: [f32; 2],
    count: usize,
    pos: &mut Vec<[f32; 3]>,
    col: &mut Vec<[u8; 3]>,
) {
    for _ in 0..count {
        let a = rng.range(0.0, std::f32::consts::TAU);
        let (r, h) = if rng.unit() < 0.2 {
            (radius * rng.unit().sqrt(), z[1])
        } else {
            (radius, rng.range(z[0], z[1]))
        };
        pos.push([centre[0] + r * a.cos(), centre[1] + r * a.sin(), h]);
        col.push(rng.color());
    }
}

/// Three scenes: surface + box, surface + cylinder, and a small sparse cloud.
fn scenes() -> Vec<Arc<PointCloud>> {
    let mut rng = Rng(0x5eed_1234);
    let mut out = Vec::new();
    let (mut pos, mut col) = (Vec::new(), Vec::new());
    surface(&mut rng, 300, 80.0, &mut pos, &mut col);
    boxed(
        &mut rng,
        [-15.0, -20.0, 10.0],
        [20.0, 15.0, 40.0],
        30_000,
        &mut pos,
        &mut col,
    );
    out.push(Arc::new(PointCloud::new(&pos, &col)));

    let (mut pos, mut col) = (Vec::new(), Vec::new());
    surface(&mut rng, 250, 60.0, &mut pos, &mut col);
    cylinder(
        &mut rng,
        [10.0, -5.0],
        12.0,
        [0.0, 45.0],
        40_000,
        &mut pos,
        &mut col,
    );
    out.push(Arc::new(PointCloud::new(&pos, &col)));

    let (mut pos, mut col) = (Vec::new(), Vec::new());
    boxed(
        &mut rng,
        [-30.0, -30.0, -5.0],
        [30.0, 30.0, 25.0],
        3_000,
        &mut pos,
        &mut col,
    );
    out.push(Arc::new(PointCloud::new(&pos, &col)));
    out
}

fn intrinsics(width: u32, height: u32) -> Intrinsics {
    Intrinsics {
        fx: 125.0,
        fy: 125.0,
        cx: 79.5,
        cy: 63.5,
        width: 160,
        height: 128,
    }
    .scaled_to(width, height)
}

/// Views of `scene` from eyes spread over a cap above the scenes, some close enough that points
/// are sparser than pixels (so the fill rule does real work) and some clipped by near/far.
fn views(scene: usize, count: usize, k: Intrinsics, salt: u64) -> Vec<View> {
    let mut rng = Rng(0xcafe ^ salt ^ (scene as u64) << 32);
    (0..count)
        .map(|i| {
            let dist = [150.0, 90.0, 45.0, 220.0][i % 4] * rng.range(0.9, 1.1) as f64;
            let az = rng.range(0.0, std::f32::consts::TAU) as f64;
            let el = rng.range(0.5, 1.4) as f64;
            let eye = Vector3::new(
                dist * el.cos() * az.cos(),
                dist * el.cos() * az.sin(),
                dist * el.sin(),
            );
            let target = Vector3::new(rng.range(-20.0, 20.0) as f64, rng.range(-20.0, 20.0) as f64, 0.0);
            View {
                scene,
                world_from_camera: look_at(&eye, &target, &Vector3::z()),
                intrinsics: k,
                near: if i % 8 == 3 { 60.0 } else { 1.0 },
                far: 300.0,
            }
        })
        .collect()
}

/// `Some(renderer)`, `None` when skipping is allowed, or a panic naming what went wrong.
/// With `int64`, the adapter's 64-bit atomics are used where it has them.
fn gpu(width: u32, height: u32, int64: bool) -> Option<GpuRenderer> {
    gpu_at(width, height, int64, Detail::Exact)
}

fn gpu_at(width: u32, height: u32, int64: bool, detail: Detail) -> Option<GpuRenderer> {
    let options = GpuOptions {
        real_gpu_only: false,
        int64_atomics: int64,
        detail,
    };
    match GpuRenderer::with_options(width, height, options) {
        Ok(r) => {
            let keys = if r.uses_int64_atomics() {
                "64-bit"
            } else {
                "32-bit"
            };
            eprintln!("gpu_parity: using {} with {keys} keys", r.name());
            Some(r)
        }
        Err(e) if std::env::var("ECMSIM_SKIP_GPU_TESTS").as_deref() == Ok("1") => {
            eprintln!("gpu_parity: skipped (ECMSIM_SKIP_GPU_TESTS=1): {e}");
            None
        }
        Err(e) => panic!(
            "no wgpu adapter for the GPU parity tests ({e}); install a Vulkan driver such as \
             Mesa lavapipe (mesa-vulkan-drivers), or set ECMSIM_SKIP_GPU_TESTS=1 to skip"
        ),
    }
}

#[derive(Debug, Default)]
struct Parity {
    frames: usize,
    worst_coverage_diff: usize,
    shared: usize,
    rgb_mismatch: usize,
    worst_rel_depth: f32,
}

/// Compares two batches frame by frame and asserts the parity bounds.
fn compare(cpu: &RgbdBatch, gpu: &RgbdBatch, what: &str) -> Parity {
    assert_eq!(
        (cpu.width, cpu.height, cpu.frames),
        (gpu.width, gpu.height, gpu.frames),
        "{what}: shape"
    );
    assert_eq!(cpu.rgb.len(), gpu.rgb.len(), "{what}: rgb length");
    assert_eq!(cpu.depth.len(), gpu.depth.len(), "{what}: depth length");
    let mut p = Parity {
        frames: cpu.frames,
        ..Default::default()
    };
    for f in 0..cpu.frames {
        let (cd, gd) = (cpu.depth_frame(f), gpu.depth_frame(f));
        let (cc, gc) = (cpu.rgb_frame(f), gpu.rgb_frame(f));
        let covered = |d: &[f32]| d.iter().filter(|&&v| v > 0.0).count();
        let (nc, ng) = (covered(cd), covered(gd));
        let diff = nc.abs_diff(ng);
        assert!(
            diff <= 3 || diff as f64 <= 1e-3 * cd.len() as f64,
            "{what} frame {f}: coverage cpu {nc} vs gpu {ng}"
        );
        assert!(
            nc > 0,
            "{what} frame {f}: nothing in view, the test pose is useless"
        );
        p.worst_coverage_diff = p.worst_coverage_diff.max(diff);
        let (mut shared, mut mismatch) = (0, 0);
        for i in 0..cd.len() {
            if cd[i] > 0.0 && gd[i] > 0.0 {
                shared += 1;
                if cc[3 * i..3 * i + 3] != gc[3 * i..3 * i + 3] {
                    mismatch += 1;
                }
                let rel = (cd[i] - gd[i]).abs() / cd[i];
                assert!(
                    rel <= 1e-4,
                    "{what} frame {f} pixel {i}: depth cpu {} vs gpu {}",
                    cd[i],
                    gd[i]
                );
                p.worst_rel_depth = p.worst_rel_depth.max(rel);
            }
        }
        assert!(
            mismatch as f64 <= 1e-3 * shared as f64,
            "{what} frame {f}: {mismatch} of {shared} shared pixels differ in colour"
        );
        p.shared += shared;
        p.rgb_mismatch += mismatch;
    }
    eprintln!("gpu_parity {what}: {p:?}");
    p
}

fn render_both(cpu: &mut CpuRenderer, gpu: &mut GpuRenderer, views: &[View], what: &str) -> Parity {
    let keys = if gpu.uses_int64_atomics() { "u64" } else { "u32" };
    let what = &format!("{what} [{keys} keys]");
    let (mut a, mut b) = (RgbdBatch::default(), RgbdBatch::default());
    cpu.render(views, &mut a).expect("cpu render");
    gpu.render(views, &mut b)
        .unwrap_or_else(|e| panic!("{what}: gpu render failed: {e}"));
    compare(&a, &b, what)
}

fn both(width: u32, height: u32, int64: bool) -> Option<(CpuRenderer, GpuRenderer)> {
    both_at(width, height, int64, Detail::Exact)
}

fn both_at(width: u32, height: u32, int64: bool, detail: Detail) -> Option<(CpuRenderer, GpuRenderer)> {
    let mut gpu = gpu_at(width, height, int64, detail)?;
    let mut cpu = CpuRenderer::with_detail(width, height, detail);
    for (slot, s) in scenes().into_iter().enumerate() {
        assert_eq!(cpu.add_scene(s.clone()).unwrap(), slot);
        assert_eq!(gpu.add_scene(s).unwrap(), slot);
    }
    Some((cpu, gpu))
}

/// Parses and validates WGSL with naga, as wgpu would.
fn validate(source: &str, caps: naga::valid::Capabilities) -> naga::Module {
    let module =
        naga::front::wgsl::parse_str(source).unwrap_or_else(|e| panic!("{}", e.emit_to_string(source)));
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps)
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}", e.emit_to_string(source)));
    module
}

#[test]
fn shader_parses_and_validates() {
    use naga::valid::Capabilities;
    // Adapters without 64-bit atomics get the part before the marker, with no capabilities.
    let (base, _) = SHADER
        .split_once(INT64_MARKER)
        .expect("INT64 marker in splat.wgsl");
    let module = validate(base, Capabilities::empty());
    let full = validate(
        SHADER,
        Capabilities::SHADER_INT64 | Capabilities::SHADER_INT64_ATOMIC_MIN_MAX,
    );
    assert!(full.entry_points.iter().any(|e| e.name == "splat_key"));
    let entries: Vec<&str> = module.entry_points.iter().map(|e| e.name.as_str()).collect();
    for name in ["clear", "splat_depth", "splat_index", "resolve"] {
        assert!(entries.contains(&name), "missing entry point {name}");
    }
    // The shader reads the renderer's structs as raw bytes, so their sizes must agree.
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).expect("layout");
    let size = |name: &str| {
        let (handle, _) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("no struct {name}"));
        layouter[handle].size as usize
    };
    assert_eq!(size("Projection"), std::mem::size_of::<ViewParams>());
    assert_eq!(size("View"), std::mem::size_of::<ViewParams>() + 16);
    assert_eq!(size("Batch"), 16);
    assert_eq!(size("Point"), 16);
}

#[test]
fn gpu_matches_cpu() {
    for int64 in [false, true] {
        matches_cpu(int64);
    }
}

fn matches_cpu(int64: bool) {
    let Some((mut cpu, mut gpu)) = both(160, 128, int64) else {
        return;
    };
    let k = intrinsics(160, 128);
    for scene in 0..3 {
        render_both(
            &mut cpu,
            &mut gpu,
            &views(scene, 8, k, 1),
            &format!("scene {scene}"),
        );
    }
    // Mixed scenes, interleaved, so the per-scene runs are not in batch order.
    let mut mixed = Vec::new();
    for (a, (b, c)) in views(1, 6, k, 2)
        .into_iter()
        .zip(views(0, 6, k, 3).into_iter().zip(views(2, 6, k, 4)))
    {
        mixed.extend([a, b, c]);
    }
    let p = render_both(&mut cpu, &mut gpu, &mixed, "mixed");
    assert_eq!(p.frames, 18);
    // Smaller again: reused buffers must not leak frames of the larger batch.
    render_both(&mut cpu, &mut gpu, &mixed[5..7], "mixed subset");
    let mut empty = RgbdBatch::default();
    gpu.render(&[], &mut empty).unwrap();
    assert_eq!(empty.frames, 0);
}

#[test]
fn gpu_matches_cpu_at_lod() {
    // Both backends thin each chunk by the same strides (`render::lod`), so they draw the same
    // points and stay in parity; mixed scenes check the per-view stride offsets.
    for int64 in [false, true] {
        let Some((mut cpu, mut gpu)) = both_at(160, 128, int64, Detail::Lod) else {
            return;
        };
        assert!(gpu.name().contains("lod"), "{}", gpu.name());
        let k = intrinsics(160, 128);
        let mut mixed = Vec::new();
        for (a, (b, c)) in views(2, 5, k, 8)
            .into_iter()
            .zip(views(0, 5, k, 9).into_iter().zip(views(1, 5, k, 10)))
        {
            mixed.extend([a, b, c]);
        }
        render_both(&mut cpu, &mut gpu, &mixed, "lod mixed");
    }
}

#[test]
fn gpu_matches_cpu_across_chunks() {
    // Large frames make the chunk small, so a modest batch spans several submissions.
    let (w, h) = (1024, 768);
    for int64 in [false, true] {
        let Some((mut cpu, mut gpu)) = both(w, h, int64) else {
            return;
        };
        let frames = gpu.chunk_frames() + 3;
        assert!(
            frames < 200,
            "chunk of {} frames: this test expects small chunks",
            frames - 3
        );
        let k = intrinsics(w, h);
        let mut all = Vec::new();
        let per = [
            views(0, frames, k, 5),
            views(1, frames, k, 6),
            views(2, frames, k, 7),
        ];
        for i in 0..frames {
            all.push(per[i % 3][i]);
        }
        render_both(&mut cpu, &mut gpu, &all, "chunks");
    }
}

#[test]
fn empty_scene_renders_empty() {
    let Some(mut gpu) = gpu(160, 128, true) else {
        return;
    };
    let slot = gpu.add_scene(Arc::new(PointCloud::new(&[], &[]))).unwrap();
    let mut out = RgbdBatch::default();
    gpu.render(&views(slot, 2, intrinsics(160, 128), 8), &mut out)
        .unwrap();
    assert!(out.depth.iter().all(|&d| d == 0.0));
    assert!(out.rgb.iter().all(|&c| c == 0));
}

#[test]
fn unknown_scene_is_an_error() {
    let Some(mut gpu) = gpu(160, 128, true) else {
        return;
    };
    let k = intrinsics(160, 128);
    let mut out = RgbdBatch::default();
    let err = gpu.render(&views(0, 1, k, 9), &mut out).unwrap_err();
    assert!(
        matches!(
            err,
            RenderError::UnknownScene {
                view: 0,
                slot: 0,
                count: 0
            }
        ),
        "{err}"
    );
    gpu.add_scene(scenes().swap_remove(2)).unwrap();
    let mut batch = views(0, 3, k, 10);
    batch[2].scene = 7;
    let err = gpu.render(&batch, &mut out).unwrap_err();
    assert!(
        matches!(
            err,
            RenderError::UnknownScene {
                view: 2,
                slot: 7,
                count: 1
            }
        ),
        "{err}"
    );
}

#[test]
fn real_gpu_only_refuses_software_adapters() {
    let Some(any) = gpu(160, 128, true) else {
        return;
    };
    let software = ["llvmpipe", "lavapipe", "swiftshader"]
        .iter()
        .any(|s| any.name().to_lowercase().contains(s));
    match GpuRenderer::new(160, 128, true) {
        Err(RenderError::NoAdapter(message)) => {
            assert!(software, "{} refused as software: {message}", any.name());
            assert!(message.contains("software"), "{message}");
        }
        Err(e) => panic!("unexpected error: {e}"),
        Ok(r) => assert!(!software, "{} accepted as a real GPU", r.name()),
    }
}
