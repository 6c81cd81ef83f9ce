use ecmsim::camera::Intrinsics;
use ecmsim::points::PointCloud;
use ecmsim::pose::look_at;
use ecmsim::render::{CpuRenderer, GpuRenderer, Renderer, RgbdBatch, View};
use nalgebra::Vector3;
use std::sync::Arc;
use std::time::Instant;

fn main() {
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
    let mut gpu = GpuRenderer::new(160, 128, false).unwrap();
    println!("{} chunk {}", gpu.name(), gpu.chunk_frames());
    gpu.add_scene(cloud.clone()).unwrap();
    let mut cpu = CpuRenderer::new(160, 128);
    cpu.add_scene(cloud).unwrap();
    let mut out = RgbdBatch::default();
    for (name, rd) in [
        ("gpu", &mut gpu as &mut dyn Renderer),
        ("cpu", &mut cpu as &mut dyn Renderer),
    ] {
        rd.render(&views, &mut out).unwrap();
        let mut t: Vec<f64> = (0..9)
            .map(|_| {
                let s = Instant::now();
                rd.render(&views, &mut out).unwrap();
                s.elapsed().as_secs_f64()
            })
            .collect();
        t.sort_by(|a, b| a.partial_cmp(b).unwrap());
        println!(
            "{name}: median {:.1} ms/batch = {:.0} frames/s (min {:.1} max {:.1} ms)",
            t[4] * 1e3,
            64.0 / t[4],
            t[0] * 1e3,
            t[8] * 1e3
        );
    }
}
