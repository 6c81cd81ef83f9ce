//! Replies the server sizes before doing the work, and the corner cases of the spec: the request
//! that once grew the server to 23.7 GB, same-step final frames and scenes, strict required
//! fields, deeper keys, `expert` before `reset`, `demos` counts.

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use common::ServerProcess;
use ecmsim::client::{Client, ClientError};
use protocol::{Autoreset, CreateGroup, DemosReply, DemosRequest, ErrorCode, Reset, StepReply};

fn code(r: Result<impl Sized, ClientError>) -> ErrorCode {
    match r {
        Err(ClientError::Server(e)) => e.code,
        Err(e) => panic!("expected a server error reply, got {e}"),
        Ok(_) => panic!("expected an error reply, got a reply"),
    }
}

fn message(r: Result<impl Sized, ClientError>) -> String {
    match r {
        Err(ClientError::Server(e)) => e.message,
        Err(e) => panic!("expected a server error reply, got {e}"),
        Ok(_) => panic!("expected an error reply, got a reply"),
    }
}

fn group(c: &Client, envs: u64, seed: u64, autoreset: Autoreset) -> u64 {
    c.create(&CreateGroup {
        client_id: c.id().into(),
        num_envs: envs,
        width: Some(16),
        height: Some(8),
        seed,
        autoreset,
        ..Default::default()
    })
    .expect("create")
    .group
}

/// Peak memory of the server under the largest requests the limits allow (kB): the scenes
/// (8 × ~1.9e5 points, ≈ 30 MB) plus at most a budget-sized reply twice over (render buffer and
/// encoded reply) and the process's own ≈ 100 MB.
const PEAK_RSS_BOUND_KB: u64 = 900 * 1024;

#[test]
fn oversized_requests_get_too_large_before_any_work_and_nobody_else_notices() {
    let server = ServerProcess::start(&[]);
    let (c, stepper) = (server.client(), server.client());
    let g = group(&stepper, 4, 1, Autoreset::NextStep);
    stepper
        .reset(&Reset {
            group: g,
            ..Default::default()
        })
        .unwrap();
    let stop = AtomicBool::new(false);
    /// Stops the stepping thread however the checks end (a failed check must not hang the test).
    struct StopOnDrop<'a>(&'a AtomicBool);
    impl Drop for StopOnDrop<'_> {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Relaxed);
        }
    }
    std::thread::scope(|s| {
        let _stop = StopOnDrop(&stop);
        let steps = s.spawn(|| {
            let mut n = 0;
            while !stop.load(Ordering::Relaxed) {
                stepper
                    .step(g, &[0.1f32; 24])
                    .expect("the stepping client is unharmed");
                n += 1;
            }
            n
        });
        // The request of the bug report: 256 demonstrations with 1280×1024 frames (~2.4 GB).
        let p = c
            .demos(&DemosRequest {
                split: Some("train".into()),
                rate: 256,
                count: 256,
                observations: true,
                width: Some(1280),
                height: Some(1024),
                ..Default::default()
            })
            .expect("a page that fits the budget");
        let r: DemosReply<'_> = p.decode().unwrap();
        assert!(
            !r.demos.is_empty() && r.demos.len() < 256,
            "the page ends at the byte budget: {} demos",
            r.demos.len()
        );
        assert!(
            p.len() as u64 <= ecmsim::server::DEFAULT_MAX_REPLY_BYTES,
            "{} bytes",
            p.len()
        );
        // A group whose every step reply would be 587 MB is refused at create, with the numbers.
        let big = CreateGroup {
            client_id: c.id().into(),
            num_envs: 64,
            width: Some(1280),
            height: Some(1024),
            ..Default::default()
        };
        let m = message(c.create(&big));
        assert!(m.contains("560.0 MiB") && m.contains("--max-reply-bytes"), "{m}");
        assert_eq!(code(c.create(&big)), ErrorCode::TooLarge);
        std::thread::sleep(Duration::from_millis(200));
        stop.store(true, Ordering::Relaxed);
        assert!(steps.join().unwrap() > 0);
    });
    let peak = server.peak_rss_kb();
    assert!(peak < PEAK_RSS_BOUND_KB, "peak RSS {peak} kB");

    // One demonstration that alone exceeds a small budget is refused outright.
    let small = ServerProcess::start(&["--max-reply-bytes", "20000000"]);
    let c = small.client();
    let one = DemosRequest {
        split: Some("train".into()),
        count: 1,
        observations: true,
        width: Some(1280),
        height: Some(1024),
        ..Default::default()
    };
    assert_eq!(code(c.demos(&one)), ErrorCode::TooLarge);
    assert!(c.info().unwrap().limits.max_reply_bytes == 20_000_000);
}

/// A request with an explicit `timeout_ms`, sent with the client's own (longer) timeout, so
/// that the server's `deadline_exceeded` reply is read.
fn call_with_deadline<T: serde::Serialize>(
    c: &Client,
    method: &str,
    req: &T,
    timeout_ms: u64,
) -> Result<ecmsim::client::Payload, ClientError> {
    let timed = protocol::WithEnvelope {
        request: req,
        timeout_ms: Some(timeout_ms),
    };
    c.call_raw(method, protocol::encode(&timed))
}

/// A page of about 3 500 frames (RGB only, so that the byte budget does not end it early):
/// 1.5–3 s of rendering on a CPU.
fn long_page() -> DemosRequest {
    DemosRequest {
        split: Some("train".into()),
        rate: 63,
        count: 256,
        observations: true,
        width: Some(160),
        height: Some(128),
        depth: protocol::DepthEncoding::None,
        ..Default::default()
    }
}

#[test]
fn no_work_goes_on_for_a_request_whose_deadline_has_passed() {
    let server = ServerProcess::start(&["--workers", "1"]);
    let c = server.client();
    // Mid-page: the render stops at the first chunk boundary after the deadline.
    let m = message(call_with_deadline(&c, "demos", &long_page(), 50));
    let (done, total) = m
        .split_once(" frames rendered")
        .and_then(|(head, _)| head.rsplit_once(", "))
        .and_then(|(_, frac)| frac.split_once(" of "))
        .map(|(a, b)| (a.parse::<usize>().unwrap(), b.parse::<usize>().unwrap()))
        .unwrap_or_else(|| panic!("no progress in: {m}"));
    assert!(done < total, "{m}");
    assert!(m.contains("timeout_ms = 50"), "{m}");

    // In the queue: with the one worker busy on a page, a step that waits past its deadline is
    // dropped before it begins, and the group has not moved.
    let g = group(&c, 2, 3, Autoreset::NextStep);
    let first = c
        .reset(&Reset {
            group: g,
            ..Default::default()
        })
        .unwrap();
    let pose0 = decode_step(&first).info.pose.to_f64().unwrap();
    std::thread::scope(|s| {
        let busy = s.spawn(|| server.client().demos(&long_page()).map(|p| p.len()));
        std::thread::sleep(Duration::from_millis(200));
        let step = protocol::Step {
            group: g,
            actions: protocol::Tensor::from_f32(&[2, 6], &[1.0; 12]),
        };
        let err = call_with_deadline(&c, "step", &step, 100);
        assert!(
            busy.join().unwrap().is_ok(),
            "the page without a deadline is served"
        );
        assert_eq!(code(err), ErrorCode::DeadlineExceeded);
    });
    let mask = Reset {
        group: g,
        mask: Some(vec![false, false]),
        ..Default::default()
    };
    let now = c.reset(&mask).unwrap();
    let now = decode_step(&now);
    assert_eq!(
        now.info.pose.to_f64().unwrap(),
        pose0,
        "the dropped step moved nothing"
    );
    assert_eq!(now.info.steps.to_i32().unwrap(), vec![0, 0]);
    // A deadline that has not passed changes nothing.
    let step = protocol::Step {
        group: g,
        actions: protocol::Tensor::from_f32(&[2, 6], &[0.5; 12]),
    };
    assert!(call_with_deadline(&c, "step", &step, 60_000).is_ok());
}

fn decode_step(p: &ecmsim::client::Payload) -> StepReply<'_> {
    p.step_reply().expect("a step reply")
}

#[test]
fn same_step_final_frames_and_scenes_describe_the_ended_episodes() {
    let server = ServerProcess::start(&[]);
    let c = server.client();
    let (same, next) = (
        group(&c, 3, 8, Autoreset::SameStep),
        group(&c, 3, 8, Autoreset::NextStep),
    );
    c.reset(&Reset {
        group: next,
        ..Default::default()
    })
    .unwrap();
    let p = c
        .reset(&Reset {
            group: same,
            ..Default::default()
        })
        .unwrap();
    let r: StepReply<'_> = p.step_reply().unwrap();
    assert_eq!(
        r.final_obs.as_ref().unwrap().rgb.as_ref().unwrap().shape,
        vec![0, 8, 16, 3],
        "empty, with the frame size"
    );
    let mut ended_some = false;
    for _ in 0..16 {
        let (a, b) = (c.expert(same).unwrap(), c.expert(next).unwrap());
        assert_eq!(a, b, "twin groups (same seed) move alike");
        let (ps, pn) = (c.step(same, &a).unwrap(), c.step(next, &b).unwrap());
        let (rs, rn): (StepReply<'_>, StepReply<'_>) = (ps.step_reply().unwrap(), pn.step_reply().unwrap());
        let finals = rs.final_envs.as_ref().unwrap().to_u32().unwrap();
        let fo = rs.final_obs.as_ref().unwrap();
        assert_eq!(
            fo.rgb.as_ref().unwrap().shape,
            vec![finals.len() as u64, 8, 16, 3],
            "no stale frames"
        );
        // The ended env's info (scene included) is its ended episode's, as in the twin.
        assert_eq!(rs.info.scene.to_u32().unwrap(), rn.info.scene.to_u32().unwrap());
        assert_eq!(rs.info.pose.to_f64().unwrap(), rn.info.pose.to_f64().unwrap());
        let starts = rs
            .reset_info
            .as_ref()
            .expect("same_step replies carry reset_info");
        assert_eq!(starts.scene.to_u32().unwrap().len(), finals.len());
        if !finals.is_empty() {
            // The twin starts the same next episode one step later (next_step): its info then
            // is what reset_info said at once.
            let b = c.expert(next).unwrap();
            let pn = c.step(next, &b).unwrap();
            let later: StepReply<'_> = pn.step_reply().unwrap();
            let (scene, pose) = (
                later.info.scene.to_u32().unwrap(),
                later.info.pose.to_f64().unwrap(),
            );
            let (err, success) = (
                later.info.position_error_mm.to_f32().unwrap(),
                later.info.success.to_bool().unwrap(),
            );
            let (s_scene, s_pose) = (starts.scene.to_u32().unwrap(), starts.pose.to_f64().unwrap());
            let (s_err, s_success) = (
                starts.position_error_mm.to_f32().unwrap(),
                starts.success.to_bool().unwrap(),
            );
            for (k, &e) in finals.iter().enumerate() {
                let e = e as usize;
                assert_eq!(s_scene[k], scene[e]);
                assert_eq!(s_pose[k * 7..k * 7 + 7], pose[e * 7..e * 7 + 7]);
                assert_eq!((s_err[k], s_success[k]), (err[e], success[e]));
            }
            ended_some = true;
            break;
        }
    }
    assert!(ended_some);
}

#[test]
fn spec_corner_cases_get_the_spec_codes() {
    let server = ServerProcess::start(&[]);
    let c = server.client();
    // Required fields missing: malformed, not a default that fails later.
    assert_eq!(code(c.call_raw("create", vec![0x80])), ErrorCode::Malformed);
    #[derive(serde::Serialize)]
    struct OnlyId<'a> {
        client_id: &'a str,
    }
    assert_eq!(
        code(c.call("create", &OnlyId { client_id: c.id() })),
        ErrorCode::Malformed
    );
    // One encoding: maps keyed by name, nothing positional, nothing after the map.
    let positional = vec![0x92, 0xa4, b'p', b'y', b'-', b'x', 0x01];
    assert_eq!(code(c.call_raw("create", positional)), ErrorCode::Malformed);
    let trailing = [protocol::encode(&protocol::Close { group: 1 }), vec![0xc0]].concat();
    assert_eq!(code(c.call_raw("close", trailing)), ErrorCode::Malformed);
    // A key deeper than a method is no method.
    assert_eq!(code(c.call_raw("step/x", vec![0x80])), ErrorCode::UnknownMethod);
    // The expert acts from a pose: none before the first reset.
    let g = group(&c, 2, 1, Autoreset::NextStep);
    assert_eq!(code(c.expert(g)), ErrorCode::NeedsReset);
    // More demonstrations than one request may ask for: an error, not a silent cut.
    let many = DemosRequest {
        count: 257,
        ..Default::default()
    };
    assert_eq!(code(c.demos(&many)), ErrorCode::LimitExceeded);
}
