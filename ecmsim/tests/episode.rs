//! Episodes: the expert policy reaches the goal from random starts in every benchmark scene,
//! and a rendered batch terminates, truncates, leaves the scene and rejects bad actions as
//! documented.

use std::sync::Arc;

use ecmsim::augment::spta;
use ecmsim::episode::{EnvBatch, EnvReset, EpisodeConfig, EpisodeError, StepInfo, Task, expert_action};
use ecmsim::generate::{GenerateConfig, generate_scene};
use ecmsim::points::PointCloud;
use ecmsim::pose::{apply_action, position_error, rotation_error};
use ecmsim::render::{CpuRenderer, Renderer};
use ecmsim::scene::Scene;
use rayon::prelude::*;

fn scene(i: usize) -> Scene {
    generate_scene(&GenerateConfig::default(), i).into_scene(format!("scene-{i:03}"))
}

#[test]
fn expert_policy_succeeds_from_100_random_starts_in_every_benchmark_scene() {
    let cfg = EpisodeConfig::default();
    let failures: Vec<String> = (0..GenerateConfig::default().count)
        .into_par_iter()
        .flat_map_iter(|i| {
            let g = generate_scene(&GenerateConfig::default(), i);
            let s = Scene {
                name: format!("scene-{i:03}"),
                dir: Default::default(),
                cloud: PointCloud::default(),
                meta: g.meta,
                trajectory: g.trajectory,
            };
            let task = Task::new(&s, &cfg).unwrap();
            let goal = *task.goal();
            (0..100u64).filter_map(move |seed| {
                let start = spta(&task.expert.waypoints, &cfg.limits, &cfg.start, seed)
                    .unwrap()
                    .start;
                let mut pose = start;
                for _ in 0..cfg.max_steps {
                    let a = expert_action(&task, &pose, &cfg);
                    assert!(a.iter().all(|v| v.abs() <= 1.0 && v.is_finite()), "{a:?}");
                    pose = apply_action(&pose, &a, &cfg.limits);
                    let (dp, dr) = (position_error(&pose, &goal), rotation_error(&pose, &goal));
                    if dp < cfg.success_position_mm && dr < cfg.success_rotation_rad {
                        return None;
                    }
                }
                Some(format!(
                    "scene {i} seed {seed}: Δp {:.2} mm Δr {:.2}°",
                    position_error(&pose, &goal),
                    rotation_error(&pose, &goal).to_degrees()
                ))
            })
        })
        .collect();
    assert!(
        failures.is_empty(),
        "{} failures, e.g. {:?}",
        failures.len(),
        &failures[..failures.len().min(5)]
    );
}

fn batch(scenes: &[Scene], env_tasks: &[usize], cfg: EpisodeConfig) -> EnvBatch {
    let mut r = CpuRenderer::new(160, 128);
    let tasks: Vec<Arc<Task>> = scenes
        .iter()
        .map(|s| Arc::new(Task::new(s, &cfg).unwrap()))
        .collect();
    let slots = scenes
        .iter()
        .map(|s| r.add_scene(Arc::new(s.cloud.clone())).unwrap())
        .collect();
    EnvBatch::new(Box::new(r), tasks, slots, env_tasks, cfg).unwrap()
}

#[test]
fn rendered_batch_follows_the_episode_rules() {
    let scenes = [scene(0), scene(1)];
    let mut b = batch(&scenes, &[0, 1, 0], EpisodeConfig::default());
    assert!(matches!(
        b.step(&[[0.0; 6]; 3]),
        Err(EpisodeError::NeedsReset {
            why: "never reset",
            ..
        })
    ));

    // Reset is deterministic per seed and independent of the other envs.
    b.reset(&[EnvReset::new(0, 5), EnvReset::new(1, 6), EnvReset::new(2, 5)])
        .unwrap();
    assert_eq!(b.envs()[0].start, b.envs()[2].start);
    assert_eq!(b.observation().rgb_frame(0), b.observation().rgb_frame(2));
    assert_ne!(b.envs()[0].start, b.envs()[1].start);
    let before = b.envs().to_vec();

    // A NaN anywhere rejects the whole step; nothing moves.
    let mut bad = [[0.0; 6]; 3];
    bad[1][4] = f64::NAN;
    let e = b.step(&bad).unwrap_err();
    assert!(
        matches!(
            e,
            EpisodeError::NonFiniteAction {
                env: 1,
                component: 4,
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(b.envs(), &before[..]);
    assert!(matches!(
        b.step(&[[0.0; 6]; 2]),
        Err(EpisodeError::WrongActionCount { expected: 3, got: 2 })
    ));

    // Out-of-range actions are clipped and flagged.
    let infos = b
        .step(&[[2.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0; 6], [0.0; 6]])
        .unwrap();
    assert!(infos[0].clipped && !infos[1].clipped);
    let moved = (b.envs()[0].pose.translation.vector - before[0].pose.translation.vector).norm();
    assert!((moved - 1.5).abs() < 1e-9, "clipped to one full step: {moved}");

    // The expert policy terminates with success; zero actions truncate at 16 steps.
    b.reset(&[EnvReset::new(0, 1), EnvReset::new(1, 2), EnvReset::new(2, 3)])
        .unwrap();
    let mut done = [false; 3];
    let mut last = Vec::new();
    for _ in 0..16 {
        let expert = b.expert_actions();
        let (active, actions): (Vec<usize>, Vec<[f64; 6]>) = (0..3)
            .filter(|&i| !done[i])
            .map(|i| if i == 2 { (i, [0.0; 6]) } else { (i, expert[i]) })
            .unzip();
        if active.is_empty() {
            break;
        }
        for (k, info) in b.step_envs(&active, &actions).unwrap().into_iter().enumerate() {
            done[active[k]] = info.terminated || info.truncated;
            last.push((active[k], info));
        }
    }
    let final_of = |env: usize| last.iter().rev().find(|(e, _)| *e == env).unwrap().1;
    for env in [0, 1] {
        let info = final_of(env);
        assert!(
            info.terminated && info.success && !info.truncated,
            "env {env}: {info:?}"
        );
        assert!(info.reward > 5.0, "success bonus: {info:?}");
    }
    let idle = final_of(2);
    assert!(idle.truncated && !idle.terminated && idle.steps == 16, "{idle:?}");
    assert!(matches!(
        b.step_envs(&[0], &[[0.0; 6]]),
        Err(EpisodeError::NeedsReset {
            why: "episode ended",
            ..
        })
    ));
}

/// Drives env 0 straight forward and env 1 straight back until both episodes end (or `steps`
/// steps pass), returning how each ended.
fn drive_apart(b: &mut EnvBatch, steps: usize) -> [Option<StepInfo>; 2] {
    let (forward, backward) = ([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0, 0.0, 0.0]);
    b.reset(&[EnvReset::new(0, 0), EnvReset::new(1, 0)]).unwrap();
    let mut ended = [None, None];
    for _ in 0..steps {
        let active: Vec<usize> = (0..2).filter(|&i| ended[i].is_none()).collect();
        if active.is_empty() {
            break;
        }
        let actions: Vec<[f64; 6]> = active
            .iter()
            .map(|&i| if i == 0 { forward } else { backward })
            .collect();
        for (k, info) in b.step_envs(&active, &actions).unwrap().into_iter().enumerate() {
            if info.terminated || info.truncated {
                ended[active[k]] = Some(info);
            }
        }
    }
    ended
}

#[test]
fn driving_into_the_tissue_or_away_ends_the_episode_with_a_flag() {
    let scenes = [scene(2)];
    let mut b = batch(&scenes, &[0, 0], EpisodeConfig::default());
    // 16 steps × 1.5 mm forward from ≥ 30 mm clearance reaches the tissue only with a longer
    // budget; with the default limit the forward env truncates or collides, never passes through.
    let f = drive_apart(&mut b, 60)[0].unwrap();
    assert!(f.truncated || f.out_of_scene.is_some(), "{f:?}");
    let cfg = EpisodeConfig {
        max_steps: 100,
        ..EpisodeConfig::default()
    };
    let mut b = batch(&scenes, &[0, 0], cfg);
    let ended = drive_apart(&mut b, 100);
    let into = ended[0].expect("forward env ended");
    assert_eq!(
        into.out_of_scene,
        Some(ecmsim::episode::OutOfScene::Collision),
        "{into:?}"
    );
    assert!(into.terminated && !into.success && into.reward < 0.0);
    let away = ended[1].expect("backward env ended");
    assert_eq!(
        away.out_of_scene,
        Some(ecmsim::episode::OutOfScene::Lost),
        "{away:?}"
    );
}
