//! Bad input, fuzzing, leases and memory of a real server process.

mod common;

use std::time::{Duration, Instant};

use common::{ServerProcess, eventually};
use ecmsim::client::{Client, ClientError};
use ecmsim::net::{Mode, ZenohArgs};
use protocol::{CreateGroup, DType, ErrorCode, ErrorReply, Reset, Step, Tensor};
use rand::{Rng, SeedableRng};
use zenoh::Wait;

fn code(r: Result<impl Sized, ClientError>) -> ErrorCode {
    match r {
        Err(ClientError::Server(e)) => e.code,
        Err(e) => panic!("expected a server error reply, got {e}"),
        Ok(_) => panic!("expected an error reply, got a reply"),
    }
}

fn small_group(c: &Client, envs: u64) -> u64 {
    let g = c
        .create(&CreateGroup {
            num_envs: envs,
            split: Some("train".into()),
            width: Some(32),
            height: Some(24),
            seed: 1,
            ..Default::default()
        })
        .expect("create")
        .group;
    c.reset(&Reset {
        group: g,
        ..Default::default()
    })
    .expect("reset");
    g
}

/// The error code of a one-env `create` that `f` changes.
fn create_code(c: &Client, f: &dyn Fn(&mut CreateGroup)) -> ErrorCode {
    let mut req = CreateGroup {
        num_envs: 1,
        ..Default::default()
    };
    f(&mut req);
    code(c.create(&req))
}

fn poses(c: &Client, g: u64) -> Vec<f64> {
    // A reset whose mask is all false moves nothing and reports every env's state.
    let p = c
        .reset(&Reset {
            group: g,
            mask: Some(vec![false; 2]),
            ..Default::default()
        })
        .unwrap();
    p.step_reply().unwrap().info.pose.to_f64().unwrap()
}

#[test]
fn every_bad_input_gets_a_typed_error() {
    let server = ServerProcess::start(&["--max-request-bytes", "65536", "--max-envs-per-group", "32"]);
    let c = server.client();
    let g = small_group(&c, 2);
    let before = poses(&c, g);

    assert_eq!(
        code(c.call_raw("step", vec![0xc1, 0xff, 0x00])),
        ErrorCode::Malformed
    );
    assert_eq!(
        code(c.call_raw("step", b"not msgpack at all".to_vec())),
        ErrorCode::Malformed
    );
    #[derive(serde::Serialize)]
    struct WrongType {
        group: &'static str,
    }
    assert_eq!(
        code(c.call("close", &WrongType { group: "abc" })),
        ErrorCode::Malformed
    );
    assert_eq!(
        code(c.call("step", &protocol::Close { group: g })),
        ErrorCode::Malformed,
        "no actions"
    );

    assert_eq!(code(c.step(g, &[0.0; 10])), ErrorCode::BadRequest, "2x5 actions");
    assert_eq!(
        code(c.step(g, &[0.0; 18])),
        ErrorCode::BadRequest,
        "3x6 actions for 2 envs"
    );
    let bad_bytes = Step {
        group: g,
        actions: Tensor::from_bytes(DType::Float32, &[2, 6], vec![0u8; 47]),
    };
    assert_eq!(
        code(c.call("step", &bad_bytes)),
        ErrorCode::BadRequest,
        "47 bytes for 12 floats"
    );
    let ints = Step {
        group: g,
        actions: Tensor::from_i32(&[2, 6], &[0; 12]),
    };
    assert_eq!(code(c.call("step", &ints)), ErrorCode::BadRequest, "int actions");
    let mut nan = [0.0f32; 12];
    nan[7] = f32::NAN;
    assert_eq!(code(c.step(g, &nan)), ErrorCode::NonFiniteAction);
    nan[7] = f32::INFINITY;
    assert_eq!(code(c.step(g, &nan)), ErrorCode::NonFiniteAction);
    assert_eq!(poses(&c, g), before, "rejected steps moved nothing");

    assert_eq!(code(c.step(12345, &[0.0; 12])), ErrorCode::UnknownGroup);
    assert_eq!(code(c.expert(12345)), ErrorCode::UnknownGroup);
    let create = |f: &dyn Fn(&mut CreateGroup)| create_code(&c, f);
    assert_eq!(
        create(&|r| r.scenes = Some(vec!["nope".into()])),
        ErrorCode::UnknownScene
    );
    assert_eq!(
        create(&|r| r.scenes = Some(vec!["../../../etc/passwd".into()])),
        ErrorCode::UnknownScene
    );
    assert_eq!(
        create(&|r| r.split = Some("validation".into())),
        ErrorCode::UnknownSplit
    );
    assert_eq!(create(&|r| r.num_envs = 33), ErrorCode::LimitExceeded);
    assert_eq!(create(&|r| r.num_envs = 0), ErrorCode::BadRequest);
    assert_eq!(create(&|r| r.width = Some(100_000)), ErrorCode::BadRequest);
    assert_eq!(create(&|r| r.success_mm = Some(f64::NAN)), ErrorCode::BadRequest);
    assert_eq!(create(&|r| r.max_steps = Some(0)), ErrorCode::BadRequest);
    let raw_create = |client_id: &str| {
        code(c.call(
            "create",
            &CreateGroup {
                client_id: client_id.into(),
                num_envs: 1,
                ..Default::default()
            },
        ))
    };
    assert_eq!(
        raw_create("a/b"),
        ErrorCode::BadRequest,
        "client ids are one key chunk"
    );
    assert_eq!(code(c.call_raw("step", vec![0x90; 70_000])), ErrorCode::TooLarge);
    assert_eq!(code(c.call_raw("shutdown", Vec::new())), ErrorCode::UnknownMethod);
    assert_eq!(
        code(c.reset(&Reset {
            group: g,
            mask: Some(vec![true]),
            ..Default::default()
        })),
        ErrorCode::BadRequest,
        "mask of the wrong length"
    );

    c.close(g).unwrap();
    assert_eq!(
        code(c.step(g, &[0.0; 12])),
        ErrorCode::UnknownGroup,
        "step after close"
    );
    // And the server still serves.
    let g = small_group(&c, 2);
    c.step(g, &[0.1; 12]).expect("a good step after all that");
}

/// A request map of `fields` (already encoded values) whose last field is `levels` of maps,
/// arrays or both around a 0, built without recursion.
fn deep_request(fields: &[(&str, Vec<u8>)], deep_field: &str, levels: usize, kind: &str) -> Vec<u8> {
    let key = |v: &mut Vec<u8>, k: &str| {
        v.push(0xa0 | k.len() as u8);
        v.extend_from_slice(k.as_bytes());
    };
    let mut v = vec![0x80 | (fields.len() + 1) as u8];
    for (k, value) in fields {
        key(&mut v, k);
        v.extend_from_slice(value);
    }
    key(&mut v, deep_field);
    for level in 0..levels {
        let map = kind == "maps" || (kind == "mixed" && level % 2 == 0);
        v.extend_from_slice(if map { &[0x81, 0xa1, b'k'][..] } else { &[0x91][..] });
    }
    v.push(0x00);
    v
}

#[test]
fn deep_nesting_is_malformed_through_every_method_and_harms_no_one() {
    let server = ServerProcess::start(&[]);
    let c = server.client();
    let g = small_group(&c, 2);
    let before = poses(&c, g);
    let id = [&[0xa0 | c.id().len() as u8][..], c.id().as_bytes()].concat();
    let group = [&[0xcf][..], &g.to_be_bytes()].concat();
    let create = [("client_id", id), ("num_envs", vec![0x01])];
    let step = [("group", group)];
    let demos = [
        ("rate", vec![0x00]),
        ("seed", vec![0x00]),
        ("start", vec![0x00]),
        ("count", vec![0x01]),
    ];
    let methods = [
        ("create", &create[..], "scenes"),
        ("step", &step[..], "actions"),
        ("demos", &demos[..], "split"),
    ];
    for (method, fields, field) in methods {
        for kind in ["maps", "arrays", "mixed"] {
            for levels in [1_000, 10_000, 100_000, 1_000_000] {
                match c.call_raw(method, deep_request(fields, field, levels, kind)) {
                    Err(ClientError::Server(e)) => assert!(
                        e.code == ErrorCode::Malformed && e.message.contains("nesting deeper than 64"),
                        "{method} {kind} {levels}: {e}"
                    ),
                    other => panic!("{method} {kind} {levels}: {:?}", other.map(|p| p.bytes().len())),
                }
            }
        }
    }
    // Nothing moved, and the server still serves.
    assert_eq!(poses(&c, g), before);
    c.step(g, &[0.1; 12]).expect("a good step after all that");
    let mut server = server;
    assert!(server.alive());
}

#[test]
fn positional_tensors_and_integers_at_any_value_get_the_spec_codes() {
    let server = ServerProcess::start(&[]);
    let c = server.client();
    let g = small_group(&c, 2);
    // {"group": g, "actions": ["float32", [2, 6], bin(48)]}: a tensor by position.
    let mut step = vec![0x82, 0xa5];
    step.extend_from_slice(b"group");
    step.push(0xcf);
    step.extend_from_slice(&g.to_be_bytes());
    step.extend_from_slice(&[0xa7, b'a', b'c', b't', b'i', b'o', b'n', b's', 0x93, 0xa7]);
    step.extend_from_slice(b"float32");
    step.extend_from_slice(&[0x92, 0x02, 0x06, 0xc4, 48]);
    step.extend_from_slice(&[0; 48]);
    let e = match c.call_raw("step", step) {
        Err(ClientError::Server(e)) => e,
        other => panic!(
            "a positional tensor was accepted: {:?}",
            other.map(|p| p.bytes().len())
        ),
    };
    assert_eq!(e.code, ErrorCode::Malformed, "{e}");
    assert!(e.message.contains("tensor as a map"), "{e}");

    let demos = |start: u64, count: u64| {
        c.demos(&protocol::DemosRequest {
            split: Some("test".into()),
            start,
            count,
            ..Default::default()
        })
    };
    assert_eq!(code(demos(0, u64::MAX)), ErrorCode::LimitExceeded);
    assert_eq!(code(demos(0, u64::from(u32::MAX) + 1)), ErrorCode::LimitExceeded);
    for start in [u64::from(u32::MAX) + 1, u64::MAX] {
        let page = demos(start, 1).expect("a page past the end");
        let r: protocol::DemosReply<'_> = page.decode().unwrap();
        assert!(
            r.demos.is_empty() && r.start == start && r.total == 2,
            "{start}: {r:?}"
        );
    }
    let create = |f: &dyn Fn(&mut CreateGroup)| create_code(&c, f);
    assert_eq!(create(&|r| r.num_envs = u64::MAX), ErrorCode::LimitExceeded);
    assert_eq!(create(&|r| r.width = Some(u64::MAX)), ErrorCode::BadRequest);
    assert_eq!(create(&|r| r.max_steps = Some(u64::MAX)), ErrorCode::BadRequest);
    c.step(g, &[0.1; 12]).expect("the group still steps");
}

/// Random bytes, mutated valid requests and valid requests with random field values.
fn fuzz_payload(rng: &mut impl Rng, valid: &[Vec<u8>]) -> Vec<u8> {
    match rng.random_range(0..4) {
        0 => (0..rng.random_range(0..200)).map(|_| rng.random()).collect(),
        1 | 2 => {
            let mut m = valid[rng.random_range(0..valid.len())].clone();
            for _ in 0..rng.random_range(1..6) {
                match rng.random_range(0..3) {
                    0 if !m.is_empty() => {
                        let i = rng.random_range(0..m.len());
                        m[i] = rng.random();
                    }
                    1 if !m.is_empty() => {
                        m.truncate(rng.random_range(0..m.len()));
                    }
                    _ => {
                        let i = rng.random_range(0..=m.len());
                        m.insert(i, rng.random());
                    }
                }
            }
            m
        }
        _ => valid[rng.random_range(0..valid.len())].clone(),
    }
}

#[test]
fn fuzzed_messages_never_harm_the_server_or_other_clients() {
    let server = ServerProcess::start(&["--max-envs-total", "64"]);
    let fuzzer = server.client();
    let victim = server.client();
    let g = small_group(&fuzzer, 2);
    let vg = small_group(&victim, 3);
    let valid = vec![
        protocol::encode(&Step {
            group: g,
            actions: Tensor::from_f32(&[2, 6], &[0.2; 12]),
        }),
        protocol::encode(&Reset {
            group: g,
            mask: Some(vec![true, false]),
            seed: Some(3),
            scenes: None,
            episodes: None,
        }),
        protocol::encode(&CreateGroup {
            client_id: fuzzer.id().into(),
            num_envs: 1,
            width: Some(16),
            height: Some(16),
            ..Default::default()
        }),
        protocol::encode(&protocol::ExpertRequest { group: g }),
        protocol::encode(&protocol::DemosRequest {
            split: Some("test".into()),
            count: 1,
            ..Default::default()
        }),
    ];
    let methods = [
        "step", "reset", "create", "expert", "demos", "info", "close", "ping", "bogus",
    ];
    let mut rng = rand_pcg::Pcg64::seed_from_u64(42);
    let (mut ok, mut errors) = (0usize, 0usize);
    let stop = std::sync::atomic::AtomicBool::new(false);
    std::thread::scope(|s| {
        // The victim keeps stepping throughout and must never see an error.
        let v = s.spawn(|| {
            let mut steps = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let a = victim.expert(vg).expect("victim expert");
                let p = victim.step(vg, &a).expect("victim step");
                p.step_reply().expect("victim reply decodes");
                steps += 1;
            }
            steps
        });
        let t = Instant::now();
        for i in 0..10_000 {
            let method = methods[rng.random_range(0..methods.len())];
            let payload = fuzz_payload(&mut rng, &valid);
            match fuzzer.call_raw(method, payload) {
                Ok(reply) => {
                    assert!(!reply.is_empty(), "empty reply to {method}");
                    let v: rmpv_free::Value = rmpv_free::decode(reply.bytes());
                    assert!(v.is_map, "reply {i} to {method} is not a map");
                    ok += 1;
                }
                Err(ClientError::Server(ErrorReply { message, .. })) => {
                    assert!(!message.is_empty());
                    errors += 1;
                }
                Err(e) => panic!("message {i} to {method}: not a well-formed reply: {e}"),
            }
            // Groups the fuzzer creates are closed now and then, so the env limit is exercised too.
            if i % 500 == 0 {
                let _ = fuzzer.call(
                    "close",
                    &protocol::Close {
                        group: g + 1 + (i as u64 % 40),
                    },
                );
            }
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let steps = v.join().unwrap();
        assert!(steps > 0);
        eprintln!(
            "fuzz: 10000 messages in {:.1} s: {ok} ok, {errors} error replies; victim stepped {steps} times",
            t.elapsed().as_secs_f64()
        );
    });
    assert!(errors > 5000 && ok > 100, "{ok} ok, {errors} errors");
    let mut server = server;
    assert!(server.alive());
    fuzzer.ping().expect("still answering");
}

/// Minimal MessagePack inspection for the fuzz test: is the top value a map?
mod rmpv_free {
    pub struct Value {
        pub is_map: bool,
    }
    pub fn decode(b: &[u8]) -> Value {
        let first = b.first().copied().unwrap_or(0);
        Value {
            is_map: (0x80..=0x8f).contains(&first) || first == 0xde || first == 0xdf,
        }
    }
}

#[test]
fn a_killed_client_loses_its_groups() {
    let server = ServerProcess::start(&[]);
    // A client process that creates a group and is then killed without closing it.
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "lease_child", "--ignored", "--nocapture"])
        .env("ECMSIM_LEASE_CHILD", &server.endpoint)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let observer = server.client();
    assert!(
        eventually(Duration::from_secs(30), || observer.info().unwrap().load.groups
            == 1),
        "the child's group appears"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        eventually(Duration::from_secs(15), || observer.info().unwrap().load.groups
            == 0),
        "the killed client's group is freed"
    );
    assert!(server.log_text().contains("client gone"));
}

/// Run by `a_killed_client_loses_its_groups` as a separate process.
#[test]
#[ignore = "helper process of a_killed_client_loses_its_groups"]
fn lease_child() {
    let Ok(endpoint) = std::env::var("ECMSIM_LEASE_CHILD") else {
        return;
    };
    let c = Client::connect(&ZenohArgs::connect_to(&endpoint), "default").unwrap();
    small_group(&c, 2);
    std::thread::sleep(Duration::from_secs(600));
}

#[test]
fn idle_groups_without_liveliness_expire() {
    let server = ServerProcess::start(&["--lease-s", "1"]);
    // A bare Zenoh session, no liveliness token: only the idle lease can free its group.
    let session = ZenohArgs::connect_to(&server.endpoint)
        .open(Mode::Client)
        .unwrap();
    let req = protocol::encode(&CreateGroup {
        client_id: "bare-client".into(),
        num_envs: 1,
        width: Some(16),
        height: Some(16),
        ..Default::default()
    });
    let reply = session
        .get("ecmsim/default/create")
        .payload(req)
        .wait()
        .unwrap()
        .recv()
        .unwrap();
    let bytes = reply.result().unwrap().payload().to_bytes().into_owned();
    let created: protocol::GroupCreated = protocol::decode(&bytes).unwrap();
    let observer = server.client();
    assert_eq!(observer.info().unwrap().load.groups, 1);
    // Requests keep it alive...
    for _ in 0..6 {
        std::thread::sleep(Duration::from_millis(300));
        let r = session
            .get("ecmsim/default/reset")
            .payload(protocol::encode(&Reset {
                group: created.group,
                ..Default::default()
            }))
            .wait()
            .unwrap()
            .recv()
            .unwrap();
        assert!(r.result().is_ok(), "still alive while used");
    }
    // ...and idleness frees it, while the observer's own (live) group stays.
    let mine = small_group(&observer, 1);
    assert!(eventually(Duration::from_secs(10), || observer
        .info()
        .unwrap()
        .load
        .groups
        == 1));
    std::thread::sleep(Duration::from_millis(1500));
    observer
        .step(mine, &[0.0; 6])
        .expect("a live client's idle group is kept");
    assert!(server.log_text().contains("lease expired"));
}

#[test]
fn memory_stays_flat_over_create_close_cycles_and_abandoned_clients() {
    let server = ServerProcess::start(&[]);
    let c = server.client();
    let cycle = |n: usize| {
        for _ in 0..n {
            let g = small_group(&c, 4);
            c.step(g, &[0.1; 24]).unwrap();
            c.close(g).unwrap();
        }
    };
    cycle(100);
    let warm = server.rss_kb();
    cycle(1000);
    let after_cycles = server.rss_kb();
    for _ in 0..20 {
        let gone = server.client();
        small_group(&gone, 4);
        drop(gone);
    }
    assert!(eventually(Duration::from_secs(20), || c
        .info()
        .unwrap()
        .load
        .groups
        == 0));
    let after_abandoned = server.rss_kb();
    eprintln!(
        "server RSS: {warm} kB after 100 cycles, {after_cycles} after 1100, {after_abandoned} after 20 abandoned clients"
    );
    assert!(
        after_cycles < warm + 16 * 1024,
        "grew from {warm} to {after_cycles} kB"
    );
    assert!(
        after_abandoned < warm + 24 * 1024,
        "grew from {warm} to {after_abandoned} kB"
    );
}
