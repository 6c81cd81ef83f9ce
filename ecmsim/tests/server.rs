//! The server as a real process on a loopback port, driven through the Rust client.

mod common;

use common::ServerProcess;
use ecmsim::client::{Client, ClientError};
use protocol::{Autoreset, CreateGroup, DType, DepthEncoding, ErrorCode, Reset, StepReply};

fn group(c: &Client, envs: u64, seed: u64, autoreset: Autoreset) -> protocol::GroupCreated {
    c.create(&CreateGroup {
        num_envs: envs,
        split: Some("train".into()),
        width: Some(64),
        height: Some(48),
        seed,
        autoreset,
        ..Default::default()
    })
    .expect("create")
}

fn reset_all(c: &Client, g: u64) -> ecmsim::client::Payload {
    c.reset(&Reset {
        group: g,
        ..Default::default()
    })
    .expect("reset")
}

fn code(r: Result<impl Sized, ClientError>) -> ErrorCode {
    match r {
        Err(ClientError::Server(e)) => e.code,
        Err(e) => panic!("expected a server error reply, got {e}"),
        Ok(_) => panic!("expected an error reply, got a reply"),
    }
}

fn bools(t: &protocol::Tensor<'_>) -> Vec<bool> {
    t.to_bool().expect("bool tensor")
}

#[test]
fn create_reset_step_close() {
    let server = ServerProcess::start(&[]);
    let c = server.client();
    let info = c.info().expect("info");
    assert_eq!(info.scenes.len(), 8);
    assert_eq!(info.splits["train"].len(), 6);
    assert_eq!(info.action.shape, vec![6]);
    let g = group(&c, 4, 1, Autoreset::NextStep);
    assert_eq!((g.num_envs, g.width, g.height, g.scenes.len()), (4, 64, 48, 6));
    assert_eq!(c.info().unwrap().load.envs, 4);

    let p = reset_all(&c, g.group);
    let r = p.step_reply().unwrap();
    assert_eq!(r.obs.rgb.as_ref().unwrap().dtype, DType::Uint8);
    assert_eq!(r.obs.rgb.as_ref().unwrap().shape, vec![4, 48, 64, 3]);
    let depth = r.obs.depth.as_ref().expect("depth on by default");
    assert_eq!(
        (depth.dtype, depth.shape.clone()),
        (DType::Float32, vec![4, 48, 64])
    );
    let d = depth.to_f32().unwrap();
    assert!(
        d.iter().filter(|&&v| v > 0.0).count() > d.len() / 2,
        "the scene is in view"
    );
    assert!(bools(&r.info.reset).iter().all(|&b| b));
    assert_eq!(r.info.pose.shape, vec![4, 7]);

    let p = c.step(g.group, &[0.1f32; 24]).expect("step");
    let r = p.step_reply().unwrap();
    assert!(bools(&r.info.reset).iter().all(|&b| !b));
    assert_eq!(r.info.steps.to_i32().unwrap(), vec![1; 4]);
    assert!(r.reward.to_f32().unwrap().iter().all(|v| v.is_finite()));
    assert!(r.timing.render_ms > 0.0 && r.timing.total_ms >= r.timing.render_ms);

    let expert = c.expert(g.group).expect("expert");
    assert_eq!(expert.len(), 24);
    assert!(expert.iter().all(|v| v.abs() <= 1.0 + 1e-6));

    c.close(g.group).expect("close");
    assert_eq!(code(c.step(g.group, &[0.0; 24])), ErrorCode::UnknownGroup);
    assert_eq!(code(c.close(g.group)), ErrorCode::UnknownGroup);
    assert_eq!(c.info().unwrap().load.groups, 0);
    let log = server.log_text();
    for line in ["client connected", "create 64x48", "close"] {
        assert!(log.contains(line), "log lacks '{line}':\n{log}");
    }
}

/// Follows the expert until every env has finished one episode; returns the final step reply's
/// success flags of each env's first episode.
fn expert_episode(c: &Client, g: u64, envs: usize) -> Vec<bool> {
    let mut success = vec![None; envs];
    for _ in 0..20 {
        let a = c.expert(g).unwrap();
        let p = c.step(g, &a).unwrap();
        let r = p.step_reply().unwrap();
        let (term, trunc, ok) = (bools(&r.terminated), bools(&r.truncated), bools(&r.info.success));
        for e in 0..envs {
            if success[e].is_none() && (term[e] || trunc[e]) {
                success[e] = Some(ok[e] && term[e]);
            }
        }
        if success.iter().all(Option::is_some) {
            break;
        }
    }
    success
        .into_iter()
        .map(|s| s.expect("episode ended within 20 steps"))
        .collect()
}

#[test]
fn expert_succeeds_and_autoreset_modes_behave() {
    let server = ServerProcess::start(&[]);
    let c = server.client();

    // next_step: the step after the end resets that env, reward 0, not done.
    let g = group(&c, 6, 3, Autoreset::NextStep).group;
    reset_all(&c, g);
    assert!(
        expert_episode(&c, g, 6).iter().all(|&s| s),
        "the expert reaches the goal"
    );
    let p = c.step(g, &c.expert(g).unwrap()).unwrap();
    let r = p.step_reply().unwrap();
    let reset = bools(&r.info.reset);
    assert!(reset.iter().any(|&b| b), "finished envs restart on the next step");
    let (steps, reward) = (r.info.steps.to_i32().unwrap(), r.reward.to_f32().unwrap());
    for e in 0..6 {
        if reset[e] {
            assert_eq!((steps[e], reward[e]), (0, 0.0));
            assert!(!bools(&r.terminated)[e] && !bools(&r.truncated)[e]);
        }
    }

    // same_step: the ending step already holds the new episode; the last frame is in final_obs.
    let g = group(&c, 4, 3, Autoreset::SameStep).group;
    reset_all(&c, g);
    let mut seen_final = false;
    for _ in 0..20 {
        let p = c.step(g, &c.expert(g).unwrap()).unwrap();
        let r: StepReply<'_> = p.step_reply().unwrap();
        let ended: Vec<usize> = (0..4)
            .filter(|&e| bools(&r.terminated)[e] || bools(&r.truncated)[e])
            .collect();
        let finals = r.final_envs.as_ref().unwrap().to_u32().unwrap();
        assert_eq!(finals, ended.iter().map(|&e| e as u32).collect::<Vec<_>>());
        let fo = r.final_obs.as_ref().unwrap();
        assert_eq!(fo.rgb.as_ref().unwrap().shape[0], ended.len() as u64);
        for &e in &ended {
            assert!(bools(&r.info.success)[e], "final info is the ending step's");
            assert!(bools(&r.info.reset)[e]);
        }
        if !ended.is_empty() {
            seen_final = true;
            break;
        }
    }
    assert!(seen_final);

    // disabled: stepping a finished env is an error until it is reset.
    let g = group(&c, 2, 3, Autoreset::Disabled).group;
    assert_eq!(code(c.step(g, &[0.0; 12])), ErrorCode::NeedsReset, "never reset");
    reset_all(&c, g);
    let ended = loop {
        let p = c.step(g, &c.expert(g).unwrap()).unwrap();
        let r = p.step_reply().unwrap();
        let (term, trunc) = (bools(&r.terminated), bools(&r.truncated));
        let ended: Vec<bool> = (0..2).map(|e| term[e] || trunc[e]).collect();
        if ended.contains(&true) {
            break ended;
        }
    };
    assert_eq!(code(c.step(g, &[0.0; 12])), ErrorCode::NeedsReset);
    let mask = ended;
    let p = c
        .reset(&Reset {
            group: g,
            mask: Some(mask.clone()),
            ..Default::default()
        })
        .unwrap();
    assert_eq!(bools(&p.step_reply().unwrap().info.reset), mask);
    c.step(g, &[0.0; 12]).expect("steps again after the masked reset");
}

/// Observations and poses of 4 steps from seed 11 with fixed actions.
fn trace(c: &Client, envs: u64) -> Vec<(Vec<u8>, Vec<u8>, Vec<f64>)> {
    let g = group(c, envs, 11, Autoreset::NextStep).group;
    let mut out = Vec::new();
    let p = reset_all(c, g);
    let r = p.step_reply().unwrap();
    out.push((
        r.obs.rgb.as_ref().unwrap().data.to_vec(),
        r.obs.depth.unwrap().data.to_vec(),
        r.info.pose.to_f64().unwrap(),
    ));
    for k in 0..4 {
        let a: Vec<f32> = (0..envs * 6)
            .map(|i| ((i * 7 + k) % 11) as f32 / 5.5 - 1.0)
            .collect();
        let p = c.step(g, &a).unwrap();
        let r = p.step_reply().unwrap();
        out.push((
            r.obs.rgb.as_ref().unwrap().data.to_vec(),
            r.obs.depth.unwrap().data.to_vec(),
            r.info.pose.to_f64().unwrap(),
        ));
    }
    c.close(g).unwrap();
    out
}

#[test]
fn seeds_are_deterministic_across_concurrent_clients() {
    let server = ServerProcess::start(&[]);
    let solo = trace(&server.client(), 5);
    // Reseeding an existing group restarts the same episodes.
    let c = server.client();
    let g = group(&c, 5, 99, Autoreset::NextStep).group;
    let p = c
        .reset(&Reset {
            group: g,
            seed: Some(11),
            ..Default::default()
        })
        .unwrap();
    assert_eq!(p.step_reply().unwrap().info.pose.to_f64().unwrap(), solo[0].2);
    // Different seed, different starts.
    let other = group(&c, 5, 12, Autoreset::NextStep).group;
    let p = reset_all(&c, other);
    assert_ne!(p.step_reply().unwrap().info.pose.to_f64().unwrap(), solo[0].2);

    // Four clients at once (one of them with a big noisy group) get exactly the solo results.
    std::thread::scope(|s| {
        let noisy = s.spawn(|| {
            let c = server.client();
            let g = group(&c, 48, 5, Autoreset::NextStep).group;
            reset_all(&c, g);
            for _ in 0..10 {
                c.step(g, &vec![0.7; 48 * 6]).unwrap();
            }
        });
        let runs: Vec<_> = (0..3).map(|_| s.spawn(|| trace(&server.client(), 5))).collect();
        for r in runs {
            assert!(
                r.join().unwrap() == solo,
                "a concurrent run differs from the solo run"
            );
        }
        noisy.join().unwrap();
    });
}

#[test]
fn depth_encodings_and_scene_choice() {
    let server = ServerProcess::start(&[]);
    let c = server.client();
    let make = |depth| {
        c.create(&CreateGroup {
            num_envs: 2,
            scenes: Some(vec!["scene-006".into(), "scene-007".into()]),
            width: Some(40),
            height: Some(32),
            depth,
            seed: 4,
            ..Default::default()
        })
        .unwrap()
    };
    let (f, u, n) = (
        make(Some(DepthEncoding::Float32)),
        make(Some(DepthEncoding::Uint16)),
        make(Some(DepthEncoding::None)),
    );
    assert_eq!(u.depth_u16_scale_mm, 1.0 / 64.0);
    let pf = reset_all(&c, f.group);
    let pu = reset_all(&c, u.group);
    let pn = reset_all(&c, n.group);
    let df = pf.step_reply().unwrap().obs.depth.unwrap().to_f32().unwrap();
    let du = pu.step_reply().unwrap().obs.depth.unwrap().to_u16().unwrap();
    assert!(pn.step_reply().unwrap().obs.depth.is_none());
    for (a, b) in df.iter().zip(&du) {
        assert!(
            (a - f32::from(*b) / 64.0).abs() <= 0.5 / 64.0 + 1e-4,
            "{a} vs {b}"
        );
    }
    // Explicit scenes per reset env.
    let p = c
        .reset(&Reset {
            group: f.group,
            mask: Some(vec![false, true]),
            scenes: Some(vec!["scene-007".into()]),
            ..Default::default()
        })
        .unwrap();
    let r = p.step_reply().unwrap();
    assert_eq!(r.info.scene.to_u32().unwrap()[1], 1);
    assert_eq!(bools(&r.info.reset), vec![false, true]);
}

#[test]
fn demonstrations_are_served() {
    let server = ServerProcess::start(&[]);
    let c = server.client();
    let p = c
        .demos(&protocol::DemosRequest {
            split: Some("test".into()),
            rate: 3,
            seed: 5,
            start: 2,
            count: 4,
            observations: true,
            width: Some(32),
            height: Some(24),
            ..Default::default()
        })
        .unwrap();
    let r: protocol::DemosReply<'_> = p.decode().unwrap();
    assert_eq!((r.total, r.start, r.demos.len()), (8, 2, 4));
    assert_eq!((r.demos[0].scene.as_str(), r.demos[0].path), ("scene-006", 2));
    assert_eq!((r.demos[2].scene.as_str(), r.demos[2].path), ("scene-007", 0));
    let states: u64 = r.demos.iter().map(|d| d.poses.shape[0]).sum();
    for d in &r.demos {
        assert_eq!(d.poses.shape[0], d.actions.shape[0] + 1);
        assert!(d.actions.to_f32().unwrap().iter().all(|v| v.abs() <= 1.0 + 1e-6));
    }
    assert_eq!(
        r.obs.as_ref().unwrap().rgb.as_ref().unwrap().shape,
        vec![states, 24, 32, 3]
    );
    // Past the end: an empty page, not an error.
    let p = c
        .demos(&protocol::DemosRequest {
            split: Some("test".into()),
            rate: 3,
            start: 100,
            count: 4,
            ..Default::default()
        })
        .unwrap();
    assert!(p.decode::<protocol::DemosReply<'_>>().unwrap().demos.is_empty());
}

#[test]
fn sigterm_and_sigint_shut_down_cleanly() {
    for signal in ["-TERM", "-INT"] {
        let mut server = ServerProcess::start(&[]);
        let c = server.client();
        let g = group(&c, 2, 1, Autoreset::NextStep).group;
        reset_all(&c, g);
        let pid = server.child.id().to_string();
        assert!(
            std::process::Command::new("kill")
                .args([signal, &pid])
                .status()
                .unwrap()
                .success()
        );
        let t = std::time::Instant::now();
        let status = loop {
            if let Some(s) = server.child.try_wait().unwrap() {
                break s;
            }
            assert!(t.elapsed().as_secs() < 10, "no exit 10 s after {signal}");
            std::thread::sleep(std::time::Duration::from_millis(50));
        };
        assert!(status.success(), "exit status after {signal}: {status}");
        assert!(server.log_text().contains("shutting down"));
        assert!(!server.alive());
    }
}

#[test]
fn auto_is_resolved_once_and_cpu_groups_get_their_own_renderers() {
    use ecmsim::render::RendererKind;
    use ecmsim::server::Catalog;
    let load = || ecmsim::scene::SceneSet::load(common::scene_set()).expect("scene set");
    let auto = Catalog::new(load(), RendererKind::Auto).expect("catalog");
    assert_ne!(
        auto.kind(),
        RendererKind::Auto,
        "auto is resolved at construction"
    );
    // Without a real GPU (lavapipe is refused by auto) it is the CPU backend, one renderer per
    // group, so that groups render at the same time rather than in turn.
    if auto.kind() == RendererKind::Cpu {
        assert!(!auto.shares_renderers());
        let (a, b) = (auto.renderer(16, 8).unwrap(), auto.renderer(16, 8).unwrap());
        assert!(a.name().starts_with("cpu") && b.name().starts_with("cpu"));
    } else {
        assert!(auto.shares_renderers(), "GPU renderers are shared per size");
    }
    assert!(
        !Catalog::new(load(), RendererKind::Cpu)
            .unwrap()
            .shares_renderers()
    );
    assert!(
        Catalog::new(load(), RendererKind::Wgpu)
            .unwrap()
            .shares_renderers()
    );
}

#[test]
fn the_catalog_renders_at_its_level_of_detail() {
    use ecmsim::render::{Detail, RendererKind};
    use ecmsim::server::Catalog;
    let load = || ecmsim::scene::SceneSet::load(common::scene_set()).expect("scene set");
    let exact = Catalog::new(load(), RendererKind::Cpu).unwrap();
    assert!(!exact.renderer(16, 8).unwrap().name().contains("lod"));
    let lod = Catalog::new(load(), RendererKind::Cpu)
        .unwrap()
        .with_detail(Detail::Lod);
    assert!(lod.renderer(16, 8).unwrap().name().contains("lod"));
}

/// The state observation mode: the goal relative to the camera, no images, and the same episodes
/// as an image group of the same size and seed.
#[test]
fn state_groups_observe_the_goal_and_run_the_image_groups_episodes() {
    let server = ServerProcess::start(&[]);
    let c = server.client();
    let make = |observation| {
        c.create(&CreateGroup {
            num_envs: 3,
            split: Some("train".into()),
            width: Some(64),
            height: Some(48),
            seed: 9,
            autoreset: Autoreset::SameStep,
            observation,
            ..Default::default()
        })
        .expect("create")
    };
    let (state, images) = (
        make(protocol::ObservationKind::State),
        make(protocol::ObservationKind::Images),
    );
    assert_eq!(state.observation, protocol::ObservationKind::State);
    assert_eq!(state.depth, DepthEncoding::None);
    let (mut ps, mut pi) = (reset_all(&c, state.group), reset_all(&c, images.group));
    let mut ended = 0;
    for step in 0..40 {
        let action = {
            let (rs, ri) = (ps.step_reply().unwrap(), pi.step_reply().unwrap());
            assert!(rs.obs.rgb.is_none() && rs.obs.depth.is_none());
            assert!(ri.obs.state.is_none() && ri.obs.rgb.is_some());
            let s = rs.obs.state.as_ref().expect("state").to_f32().unwrap();
            assert_eq!(rs.obs.state.as_ref().unwrap().shape, vec![3, 6]);
            // The same episodes: poses, rewards and ends to the bit.
            assert_eq!(rs.info.pose.data, ri.info.pose.data, "step {step}");
            assert_eq!(rs.reward.data, ri.reward.data);
            assert_eq!(rs.terminated.data, ri.terminated.data);
            // The state is the motion to the goal: its translation's norm is the position error
            // (of the env's obs, so not where same-step autoreset started a new episode).
            let errors = rs.info.position_error_mm.to_f32().unwrap();
            let reset = bools(&rs.info.reset);
            for e in (0..3).filter(|&e| !reset[e] || step == 0) {
                let norm = s[6 * e..6 * e + 3].iter().map(|v| v * v).sum::<f32>().sqrt();
                assert!(
                    (norm - errors[e]).abs() < 1e-3 * errors[e].max(1.0),
                    "{norm} vs {}",
                    errors[e]
                );
            }
            if let Some(fe) = &rs.final_envs {
                let k = fe.to_u32().unwrap().len();
                ended += k;
                let fo = rs.final_obs.as_ref().unwrap();
                assert_eq!(fo.state.as_ref().unwrap().shape, vec![k as u64, 6]);
                assert!(fo.rgb.is_none());
            }
            // The state alone drives a policy: its motion, divided by the limits and clipped.
            s.chunks(6)
                .flat_map(|m| {
                    let lim = [
                        1.5,
                        1.5,
                        1.5,
                        3f32.to_radians(),
                        3f32.to_radians(),
                        3f32.to_radians(),
                    ];
                    (0..6)
                        .map(move |i| (m[i] / lim[i]).clamp(-1.0, 1.0))
                        .collect::<Vec<_>>()
                })
                .collect::<Vec<f32>>()
        };
        (ps, pi) = (
            c.step(state.group, &action).unwrap(),
            c.step(images.group, &action).unwrap(),
        );
    }
    assert!(ended > 0, "episodes ended and restarted");
    // A state group takes no depth encoding: it sends no images.
    let r = c.create(&CreateGroup {
        num_envs: 1,
        observation: protocol::ObservationKind::State,
        depth: Some(DepthEncoding::Uint16),
        ..Default::default()
    });
    match r {
        Err(ClientError::Server(e)) => {
            assert_eq!(e.code, ErrorCode::BadRequest);
            assert!(
                e.message.contains("a state group sends no images"),
                "{}",
                e.message
            );
        }
        other => panic!("expected bad_request, got {:?}", other.map(|g| g.group)),
    }
}
