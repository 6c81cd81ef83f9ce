//! Criterion benchmarks of the CPU renderer: the splat and resolve stages of one frame, and whole
//! batches of 64 frames (one scene, and mixed scenes). Scenes are generated in memory.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ecmsim::bench::{add_scenes, sample_views};
use ecmsim::generate::{GenerateConfig, generate_scene};
use ecmsim::points::PointCloud;
use ecmsim::render::cpu::{resolve, splat, zbuf_len};
use ecmsim::render::{CpuRenderer, EMPTY_KEY, Renderer, RgbdBatch, ViewParams};
use ecmsim::scene::Scene;

fn scenes(n: usize) -> Vec<Scene> {
    let cfg = GenerateConfig::default();
    (0..n)
        .map(|i| {
            let g = generate_scene(&cfg, i);
            Scene {
                name: format!("bench-{i}"),
                dir: Default::default(),
                cloud: PointCloud::new(&g.points.positions, &g.points.colors),
                meta: g.meta,
                trajectory: g.trajectory,
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let set = scenes(4);
    let refs: Vec<&Scene> = set.iter().collect();
    let (w, h) = (160u32, 128u32);

    let view = sample_views(&refs[..1], &[0], 1, w, h, 7)[0];
    let params = ViewParams::new(&view);
    let cloud = &set[0].cloud;
    let mut zbuf = vec![EMPTY_KEY; zbuf_len(w, h)];
    let mut group = c.benchmark_group("frame");
    group.throughput(Throughput::Elements(cloud.len() as u64));
    group.bench_function("splat", |b| {
        b.iter(|| splat(cloud, black_box(&params), &mut zbuf))
    });
    let (mut rgb, mut depth) = (vec![0u8; (w * h * 3) as usize], vec![0f32; (w * h) as usize]);
    group.bench_function("resolve", |b| {
        b.iter(|| {
            resolve(
                cloud,
                black_box(&zbuf),
                w as usize,
                h as usize,
                &mut rgb,
                &mut depth,
            )
        })
    });
    group.finish();

    let mut renderer = CpuRenderer::new(w, h);
    let slots = add_scenes(&mut renderer, &refs).expect("cpu renderer accepts scenes");
    let mut out = RgbdBatch::default();
    let mut group = c.benchmark_group("batch64");
    group.throughput(Throughput::Elements(64));
    group.sample_size(20);
    let one = sample_views(&refs[..1], &slots[..1], 64, w, h, 1);
    group.bench_function("one_scene", |b| {
        b.iter(|| renderer.render(black_box(&one), &mut out).unwrap())
    });
    let mixed = sample_views(&refs, &slots, 64, w, h, 2);
    group.bench_function("mixed_scenes", |b| {
        b.iter(|| renderer.render(black_box(&mixed), &mut out).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
