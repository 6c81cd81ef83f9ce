//! Criterion benchmarks of the CPU renderer: the splat and resolve stages of one frame, and whole
//! batches of 64 frames (one scene, and mixed scenes). Scenes are generated in memory.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ecmsim::bench::{add_scenes, sample_views};
use ecmsim::generate::{GenerateConfig, generate_scene};
use ecmsim::render::cpu::{resolve, splat, zbuf_len};
use ecmsim::render::{CpuRenderer, EMPTY_KEY, Renderer, RgbdBatch, ViewParams};
use ecmsim::scene::Scene;

fn scenes(n: usize) -> Vec<Scene> {
    let cfg = GenerateConfig::default();
    (0..n)
        .map(|i| generate_scene(&cfg, i).into_scene(format!("bench-{i}")))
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
    let mut shown = Vec::new();
    group.bench_function("resolve", |b| {
        b.iter(|| {
            resolve(
                cloud,
                black_box(&zbuf),
                w as usize,
                h as usize,
                &mut shown,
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

/// An env step (actions, render, errors, out-of-scene checks, reward) against the render alone,
/// for 64 envs over 4 scenes: the step must cost at most a few percent more.
fn bench_episode(c: &mut Criterion) {
    use ecmsim::episode::{EnvBatch, EnvReset, EpisodeConfig, Task};
    use std::sync::Arc;
    use std::time::{Duration, Instant};
    let set = scenes(4);
    let cfg = EpisodeConfig::default();
    let (w, h) = (160u32, 128u32);
    let make = || {
        let mut r = CpuRenderer::new(w, h);
        let slots: Vec<usize> = set
            .iter()
            .map(|s| r.add_scene(Arc::new(s.cloud.clone())).unwrap())
            .collect();
        let tasks: Vec<Arc<Task>> = set
            .iter()
            .map(|s| Arc::new(Task::new(s, &cfg).unwrap()))
            .collect();
        let env_tasks: Vec<usize> = (0..64).map(|i| i % 4).collect();
        EnvBatch::new(Box::new(r), tasks, slots, &env_tasks, cfg).unwrap()
    };
    let mut group = c.benchmark_group("episode64");
    group.throughput(Throughput::Elements(64));
    group.sample_size(20);
    let mut envs = make();
    envs.reset(&(0..64).map(|i| EnvReset::new(i, i as u64)).collect::<Vec<_>>())
        .unwrap();
    // The same poses the envs are at, rendered directly.
    let mut renderer = CpuRenderer::new(w, h);
    for s in &set {
        renderer.add_scene(Arc::new(s.cloud.clone())).unwrap();
    }
    // The renderers hold the same scenes in the same slots, so the envs' views fit both.
    let views = envs.views(&(0..envs.len()).collect::<Vec<_>>());
    let mut out = RgbdBatch::default();
    group.bench_function("render_only", |b| {
        b.iter(|| renderer.render(black_box(&views), &mut out).unwrap())
    });
    group.bench_function("env_step", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for i in 0..iters {
                // Small moves keep the envs alive; finished episodes restart outside the clock.
                let done: Vec<EnvReset> = envs
                    .envs()
                    .iter()
                    .enumerate()
                    .filter(|(_, e)| e.done)
                    .map(|(k, _)| EnvReset::new(k, i))
                    .collect();
                if !done.is_empty() {
                    envs.reset(&done).unwrap();
                }
                let actions = vec![[0.05, -0.05, 0.0, 0.02, 0.0, -0.02]; 64];
                let t = Instant::now();
                black_box(envs.step(&actions).unwrap());
                total += t.elapsed();
            }
            total
        })
    });
    group.finish();
}

criterion_group!(benches, bench, bench_episode);
criterion_main!(benches);
