//! Demonstration files: written in shards, read back with the safetensors crate alone, and
//! consistent with the renderer and the action maths.

use std::sync::Arc;

use ecmsim::demos::{DemoConfig, DemoIndex, DepthStorage, FORMAT, write_demos};
use ecmsim::generate::{GenerateConfig, generate_scene};
use ecmsim::pose::{ActionLimits, apply_action, pose_from_tum, position_error, rotation_error};
use ecmsim::render::{CpuRenderer, Renderer, RgbdBatch, View};
use ecmsim::scene::Scene;
use safetensors::SafeTensors;

fn scene(i: usize) -> Scene {
    generate_scene(&GenerateConfig::default(), i).into_scene(format!("scene-{i:03}"))
}

fn f64s(b: &[u8]) -> Vec<f64> {
    b.chunks(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}
fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}
fn i64s(b: &[u8]) -> Vec<i64> {
    b.chunks(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

#[test]
fn shards_round_trip_and_agree_with_renderer_and_actions() {
    let scenes = [scene(3), scene(4)];
    let refs: Vec<&Scene> = scenes.iter().collect();
    let mut r = CpuRenderer::new(64, 48);
    let slots: Vec<usize> = scenes
        .iter()
        .map(|s| r.add_scene(Arc::new(s.cloud.clone())).unwrap())
        .collect();
    let mut cfg = DemoConfig {
        seed: 9,
        shard_transitions: 15,
        render_batch: 7,
        ..DemoConfig::default()
    };
    cfg.spta.rate = 2;
    let dir = tempfile::tempdir().unwrap();
    let index = write_demos(&refs, &[3, 4], &slots, &mut r, &cfg, dir.path(), || {}).unwrap();
    let on_disk: DemoIndex =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("index.json")).unwrap()).unwrap();
    assert_eq!(on_disk, index);
    assert_eq!(index.format, FORMAT);
    assert_eq!(index.demonstrations, 2 * 3);
    assert!(index.shards.len() >= 2, "small shards: {:?}", index.shards);
    assert_eq!(
        index.shards.iter().map(|s| s.transitions).sum::<usize>(),
        index.transitions
    );

    let limits = ActionLimits::default();
    let mut dones = 0;
    let mut out = RgbdBatch::default();
    for shard in &index.shards {
        let bytes = std::fs::read(dir.path().join(&shard.file)).unwrap();
        let t = SafeTensors::deserialize(&bytes).unwrap();
        let get = |name: &str| t.tensor(name).unwrap();
        assert_eq!(get("rgb").shape(), &[shard.states, 48, 64, 3]);
        assert_eq!(get("depth").shape(), &[shard.states, 48, 64]);
        let poses = f64s(get("state_pose").data());
        let (obs, next) = (i64s(get("obs").data()), i64s(get("next_obs").data()));
        let actions = f32s(get("action").data());
        let scene_ids: Vec<i32> = get("scene")
            .data()
            .chunks(4)
            .map(|c| i32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        dones += get("done").data().iter().filter(|&&d| d == 1).count();
        let pose = |i: i64| {
            let p = &poses[i as usize * 7..i as usize * 7 + 7];
            pose_from_tum([p[0], p[1], p[2]], [p[3], p[4], p[5], p[6]], 1e-6).unwrap()
        };
        for k in 0..obs.len() {
            let a: [f64; 6] = std::array::from_fn(|j| actions[k * 6 + j] as f64);
            assert!(a.iter().all(|v| v.abs() <= 1.0 + 1e-6), "{a:?}");
            let moved = apply_action(&pose(obs[k]), &a, &limits);
            // Actions are stored as f32: replay agrees to well under a micrometre.
            assert!(position_error(&moved, &pose(next[k])) < 1e-3);
            assert!(rotation_error(&moved, &pose(next[k])) < 1e-5);
        }
        // The stored image of a state is the renderer's image of its pose.
        let i = obs[obs.len() / 2];
        let s = &scenes[scene_ids[obs.len() / 2] as usize];
        let v = View {
            scene: slots[scene_ids[obs.len() / 2] as usize],
            world_from_camera: pose(i),
            intrinsics: s.meta.intrinsics.scaled_to(64, 48),
            near: 1.0,
            far: 250.0,
        };
        r.render(&[v], &mut out).unwrap();
        let px = 64 * 48 * 3;
        assert_eq!(
            &get("rgb").data()[i as usize * px..(i as usize + 1) * px],
            out.rgb_frame(0)
        );
    }
    assert_eq!(dones, index.demonstrations, "one done per demonstration");
}

#[test]
fn half_precision_depth_is_half_the_size_and_close() {
    let scenes = [scene(5)];
    let refs: Vec<&Scene> = scenes.iter().collect();
    let mut r = CpuRenderer::new(64, 48);
    let slots = vec![r.add_scene(Arc::new(scenes[0].cloud.clone())).unwrap()];
    let mut cfg = DemoConfig {
        depth: DepthStorage::F16,
        ..DemoConfig::default()
    };
    cfg.spta.rate = 1;
    let dir = tempfile::tempdir().unwrap();
    let index = write_demos(&refs, &[5], &slots, &mut r, &cfg, dir.path(), || {}).unwrap();
    assert_eq!(index.depth, DepthStorage::F16);
    let bytes = std::fs::read(dir.path().join(&index.shards[0].file)).unwrap();
    let t = SafeTensors::deserialize(&bytes).unwrap();
    let depth = t.tensor("depth").unwrap();
    assert_eq!(depth.dtype(), safetensors::Dtype::F16);
    let poses = f64s(t.tensor("state_pose").unwrap().data());
    let pose = pose_from_tum(
        [poses[0], poses[1], poses[2]],
        [poses[3], poses[4], poses[5], poses[6]],
        1e-6,
    )
    .unwrap();
    let v = View {
        scene: 0,
        world_from_camera: pose,
        intrinsics: scenes[0].meta.intrinsics.scaled_to(64, 48),
        near: 1.0,
        far: 250.0,
    };
    let mut out = RgbdBatch::default();
    r.render(&[v], &mut out).unwrap();
    for (k, &exact) in out.depth_frame(0).iter().enumerate() {
        let b = &depth.data()[2 * k..2 * k + 2];
        let stored = half::f16::from_le_bytes([b[0], b[1]]).to_f32();
        assert!(
            (stored - exact).abs() <= exact * 1e-3,
            "pixel {k}: {stored} vs {exact}"
        );
    }
}
