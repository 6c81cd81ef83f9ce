use ecmsim::camera::Intrinsics;
use ecmsim::points::PointCloud;
use ecmsim::pose::look_at;
use ecmsim::render::{CpuRenderer, GpuRenderer, Renderer, RgbdBatch, View};
use nalgebra::Vector3;
use std::sync::Arc;
use std::time::Instant;

fn main() {
    if std::env::var("FEATURES").is_ok() {
        let inst = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let a = pollster::block_on(inst.request_adapter(&Default::default())).unwrap();
        println!("{:?}\n{:?}", a.features(), a.limits());
        return;
    }
    let mut s = 12345u64;
    let mut r = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    let (mut pos, mut col) = (Vec::new(), Vec::new());
    for i in 0..400 {
        for j in 0..400 {
            let x = -80.0 + (i as f32 + r()) * 0.4;
            let y = -80.0 + (j as f32 + r()) * 0.4;
            pos.push([x, y, 6.0 * (x / 9.0).sin() * (y / 13.0).cos()]);
            col.push([(r() * 255.0) as u8, (r() * 255.0) as u8, (r() * 255.0) as u8]);
        }
    }
    for _ in 0..40000 {
        pos.push([r() * 30.0 - 15.0, r() * 30.0 - 15.0, 10.0 + r() * 30.0]);
        col.push([200, 10, 10]);
    }
    println!("points {}", pos.len());
    let cloud = Arc::new(PointCloud::new(&pos, &col));
    let k = Intrinsics {
        fx: 125.0,
        fy: 125.0,
        cx: 79.5,
        cy: 63.5,
        width: 160,
        height: 128,
    };
    let views: Vec<View> = (0..64)
        .map(|i| {
            let a = i as f64 * 0.1;
            View {
                scene: 0,
                world_from_camera: look_at(
                    &Vector3::new(120.0 * a.cos(), 120.0 * a.sin(), 100.0),
                    &Vector3::zeros(),
                    &Vector3::z(),
                ),
                intrinsics: k,
                near: 1.0,
                far: 300.0,
            }
        })
        .collect();
    let mut g32 = GpuRenderer::with_options(
        160,
        128,
        ecmsim::render::gpu::GpuOptions {
            real_gpu_only: false,
            int64_atomics: false,
        },
    )
    .unwrap();
    let mut g64 = GpuRenderer::new(160, 128, false).unwrap();
    println!(
        "{} chunk {} int64 {}",
        g64.name(),
        g64.chunk_frames(),
        g64.uses_int64_atomics()
    );
    g32.add_scene(cloud.clone()).unwrap();
    g64.add_scene(cloud.clone()).unwrap();
    let mut cpu = CpuRenderer::new(160, 128);
    cpu.add_scene(cloud).unwrap();
    let mut out = RgbdBatch::default();
    let mut rs: Vec<(&str, &mut dyn Renderer, Vec<f64>)> = vec![
        ("gpu u32", &mut g32, vec![]),
        ("gpu u64", &mut g64, vec![]),
        ("cpu", &mut cpu, vec![]),
    ];
    for (_, r, _) in rs.iter_mut() {
        r.render(&views, &mut out).unwrap();
    }
    let rounds: usize = std::env::var("ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(9);
    for _ in 0..rounds {
        for (_, r, t) in rs.iter_mut() {
            let s = Instant::now();
            r.render(&views, &mut out).unwrap();
            t.push(s.elapsed().as_secs_f64());
        }
    }
    for (name, _, t) in rs.iter_mut() {
        t.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let m = t[t.len() / 2];
        println!(
            "{name}: median {:.1} ms/batch64 = {:.0} frames/s (min {:.1} ms = {:.0} f/s, max {:.1})",
            m * 1e3,
            64.0 / m,
            t[0] * 1e3,
            64.0 / t[0],
            t[t.len() - 1] * 1e3
        );
    }
}
