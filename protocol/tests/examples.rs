//! The worked examples of PROTOCOL.md are generated from the real encoder and checked here, so
//! the document cannot drift from the code. `UPDATE_PROTOCOL_MD=1 cargo test -p ecmsim-protocol`
//! rewrites them.

use std::collections::BTreeMap;
use std::fmt::Write;

use ecmsim_protocol::*;

fn examples() -> Vec<(&'static str, Vec<u8>)> {
    let env_info = EnvInfo {
        success: Tensor::from_bool(&[false]),
        position_error_mm: Tensor::from_f32(&[1], &[7.5]),
        rotation_error_deg: Tensor::from_f32(&[1], &[4.0]),
        steps: Tensor::from_i32(&[1], &[1]),
        clipped: Tensor::from_bool(&[false]),
        out_of_scene: Tensor::from_bytes(DType::Uint8, &[1], vec![0]),
        scene: Tensor::from_u32(&[1], &[0]),
        pose: Tensor::from_f64(&[1, 7], &[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0]),
        reset: Tensor::from_bool(&[false]),
    };
    vec![
        ("info-request", Vec::new()),
        (
            "info-reply",
            encode(&Info {
                protocol_version: PROTOCOL_VERSION,
                server_version: "0.1.0".into(),
                server_id: "1f2e3d4c5b6a7988".into(),
                namespace: "default".into(),
                renderer: "cpu (2 threads)".into(),
                scenes: vec![SceneInfo {
                    name: "scene-000".into(),
                    split: "train".into(),
                    points: 190000,
                    expert_steps: 9,
                }],
                splits: BTreeMap::from([("train".into(), vec!["scene-000".into()])]),
                split_digests: BTreeMap::from([("train".into(), "8c1f0e6b2a9d4c37".into())]),
                action: ActionSpec {
                    shape: vec![6],
                    low: -1.0,
                    high: 1.0,
                    translation_mm: 1.5,
                    rotation_deg: 3.0,
                },
                observation: ObservationSpec {
                    width: 160,
                    height: 128,
                    max_pixels: 1310720,
                    depth_u16_scale_mm: DEPTH_U16_SCALE_MM,
                },
                episode: EpisodeLimits {
                    max_steps: 16,
                    success_mm: 2.0,
                    success_deg: 5.0,
                },
                limits: Limits {
                    max_envs_per_group: 1024,
                    max_envs_total: 4096,
                    max_request_bytes: 4194304,
                    max_reply_bytes: 268435456,
                    max_demos_per_request: 256,
                    lease_s: 60.0,
                },
                load: Load { groups: 0, envs: 0 },
            }),
        ),
        (
            "create-request",
            encode(&CreateGroup {
                client_id: "py-4f1c".into(),
                num_envs: 1,
                split: Some("train".into()),
                // The smallest image a server accepts (8..=4096 px a side).
                width: Some(8),
                height: Some(8),
                seed: 7,
                ..Default::default()
            }),
        ),
        (
            "create-reply",
            encode(&GroupCreated {
                group: 5234199773127,
                num_envs: 1,
                scenes: vec!["scene-000".into()],
                width: 8,
                height: 8,
                depth: DepthEncoding::Float32,
                depth_u16_scale_mm: DEPTH_U16_SCALE_MM,
                episode: EpisodeLimits {
                    max_steps: 16,
                    success_mm: 2.0,
                    success_deg: 5.0,
                },
                autoreset: Autoreset::NextStep,
                observation: ObservationKind::Images,
                env_offset: 0,
                arena: false,
                intrinsics: vec![CameraIntrinsics {
                    fx: 6.25,
                    fy: 7.8125,
                    cx: 3.5,
                    cy: 3.5,
                }],
            }),
        ),
        (
            "reset-request",
            encode(&Reset {
                group: 5234199773127,
                mask: Some(vec![true]),
                seed: Some(7),
                scenes: None,
                episodes: None,
            }),
        ),
        (
            "step-request",
            encode(&Step {
                group: 5234199773127,
                actions: Tensor::from_f32(&[1, 6], &[0.5, 0.0, -1.0, 0.0, 0.25, 0.0]),
            }),
        ),
        (
            "step-reply",
            encode(&StepReply {
                obs: Obs {
                    rgb: Some(Tensor::from_bytes(
                        DType::Uint8,
                        &[1, 8, 8, 3],
                        (0..192).collect::<Vec<u8>>(),
                    )),
                    depth: Some(Tensor::from_f32(&[1, 8, 8], &example_depth())),
                    state: None,
                },
                reward: Tensor::from_f32(&[1], &[0.125]),
                terminated: Tensor::from_bool(&[false]),
                truncated: Tensor::from_bool(&[false]),
                info: env_info,
                final_envs: None,
                final_obs: None,
                reset_info: None,
                arena_slot: None,
                timing: Timing {
                    render_ms: 0.5,
                    total_ms: 0.75,
                },
            }),
        ),
        ("expert-request", encode(&ExpertRequest { group: 5234199773127 })),
        (
            "expert-reply",
            encode(&ExpertReply {
                actions: Tensor::from_f32(&[1, 6], &[1.0, -0.5, 0.0, 0.0, 0.0, 0.125]),
            }),
        ),
        (
            "demos-request",
            encode(&DemosRequest {
                split: Some("train".into()),
                rate: 32,
                seed: 0,
                start: 0,
                count: 1,
                ..Default::default()
            }),
        ),
        (
            "demos-reply",
            encode(&DemosReply {
                total: 33,
                start: 0,
                demos: vec![DemoRecord {
                    scene: "scene-000".into(),
                    path: 0,
                    poses: Tensor::from_f64(
                        &[2, 7],
                        &[
                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
                        ],
                    ),
                    actions: Tensor::from_f32(&[1, 6], &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
                }],
                obs: None,
            }),
        ),
        ("close-request", encode(&Close { group: 5234199773127 })),
        ("close-reply", encode(&Closed { group: 5234199773127 })),
        (
            "ping-reply",
            encode(&Pong {
                server_id: "1f2e3d4c5b6a7988".into(),
            }),
        ),
        (
            "error-reply",
            encode(&ErrorReply::new(
                ErrorCode::NonFiniteAction,
                "env 0: action component 2 is NaN (actions must be finite)",
            )),
        ),
    ]
}

/// `xxd`-style dump.
fn hex(bytes: &[u8]) -> String {
    if bytes.is_empty() {
        return "(empty payload)\n".into();
    }
    let mut out = String::new();
    for (i, row) in bytes.chunks(16).enumerate() {
        let hex: Vec<String> = row.iter().map(|b| format!("{b:02x}")).collect();
        let ascii: String = row
            .iter()
            .map(|&b| if (0x20..0x7f).contains(&b) { b as char } else { '.' })
            .collect();
        writeln!(out, "{:08x}: {:<47}  {ascii}", i * 16, hex.join(" ")).unwrap();
    }
    out
}

/// The step reply's 8×8 depth: 40 mm rising by 0.5 mm a pixel, one empty pixel (0).
fn example_depth() -> Vec<f32> {
    (0..64)
        .map(|i| if i == 2 { 0.0 } else { 40.0 + 0.5 * i as f32 })
        .collect()
}

/// The longest binary the decoded view shows in full; longer ones show their first 16 bytes and
/// `…` (the hex dump has every byte).
const SHOWN_BIN_BYTES: usize = 64;

/// The decoded value, JSON-like; binary shown as `bin(n) <hex>`.
fn show(v: &rmpv::Value, indent: usize, out: &mut String) {
    let pad = "  ".repeat(indent + 1);
    match v {
        rmpv::Value::Map(m) if m.iter().all(|(_, v)| !v.is_map() && !v.is_array() || is_flat(v)) => {
            // Small flat maps (tensors) on one line.
            let mut line = String::new();
            for (i, (k, v)) in m.iter().enumerate() {
                if i > 0 {
                    line.push_str(", ");
                }
                write!(line, "{}: ", k.as_str().unwrap_or("?")).unwrap();
                show(v, indent + 1, &mut line);
            }
            if line.len() <= 90 {
                write!(out, "{{{line}}}").unwrap();
            } else {
                show_map(m, indent, out);
            }
        }
        rmpv::Value::Map(m) => show_map(m, indent, out),
        rmpv::Value::Array(a) if a.iter().all(|x| !x.is_map()) => {
            let mut items = String::new();
            for (i, x) in a.iter().enumerate() {
                if i > 0 {
                    items.push_str(", ");
                }
                show(x, indent, &mut items);
            }
            write!(out, "[{items}]").unwrap();
        }
        rmpv::Value::Array(a) => {
            out.push_str("[\n");
            for x in a {
                out.push_str(&pad);
                show(x, indent + 1, out);
                out.push_str(",\n");
            }
            write!(out, "{}]", "  ".repeat(indent)).unwrap();
        }
        rmpv::Value::Binary(b) => {
            let h: String = b
                .iter()
                .take(if b.len() > SHOWN_BIN_BYTES { 16 } else { b.len() })
                .map(|x| format!("{x:02x}"))
                .collect();
            let more = if b.len() > SHOWN_BIN_BYTES { "…" } else { "" };
            write!(out, "bin({}) {h}{more}", b.len()).unwrap();
        }
        rmpv::Value::String(s) => write!(out, "{:?}", s.as_str().unwrap_or("")).unwrap(),
        other => write!(out, "{other}").unwrap(),
    }
}

fn is_flat(v: &rmpv::Value) -> bool {
    v.as_array()
        .is_some_and(|a| a.iter().all(|x| !x.is_map() && !x.is_array()))
}

fn show_map(m: &[(rmpv::Value, rmpv::Value)], indent: usize, out: &mut String) {
    let pad = "  ".repeat(indent + 1);
    out.push_str("{\n");
    for (k, v) in m {
        write!(out, "{pad}{}: ", k.as_str().unwrap_or("?")).unwrap();
        show(v, indent + 1, out);
        out.push_str(",\n");
    }
    write!(out, "{}}}", "  ".repeat(indent)).unwrap();
}

fn block(name: &str, bytes: &[u8]) -> String {
    let mut text = String::new();
    if !bytes.is_empty() {
        let v = rmpv::decode::read_value(&mut &bytes[..]).expect("valid msgpack");
        show(&v, 0, &mut text);
        text.push('\n');
    }
    format!(
        "<!-- example: {name} -->\n```text\n{text}```\n\n```text\n{}```\n<!-- end -->",
        hex(bytes)
    )
}

#[test]
fn protocol_md_examples_match_the_encoder() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/PROTOCOL.md");
    let mut doc = std::fs::read_to_string(path).expect("PROTOCOL.md");
    let update = std::env::var_os("UPDATE_PROTOCOL_MD").is_some();
    let mut stale = Vec::new();
    for (name, bytes) in examples() {
        let marker = format!("<!-- example: {name} -->");
        let start = doc
            .find(&marker)
            .unwrap_or_else(|| panic!("PROTOCOL.md lacks {marker}"));
        let end = start + doc[start..].find("<!-- end -->").expect("end marker") + "<!-- end -->".len();
        let want = block(name, &bytes);
        if doc[start..end] != want {
            stale.push(name);
            doc.replace_range(start..end, &want);
        }
        // Every example decodes back as what it claims to be.
        if !bytes.is_empty() {
            assert!(decode::<rmpv_check::AnyMap>(&bytes).is_ok(), "{name} is a map");
        }
    }
    if update {
        std::fs::write(path, doc).unwrap();
    } else {
        assert!(
            stale.is_empty(),
            "PROTOCOL.md examples are stale: {stale:?} (rerun with UPDATE_PROTOCOL_MD=1)"
        );
    }
}

#[test]
fn examples_round_trip() {
    let ex: BTreeMap<_, _> = examples().into_iter().collect();
    let step: StepReply<'_> = decode(&ex["step-reply"]).unwrap();
    assert_eq!(step.obs.depth.unwrap().to_f32().unwrap(), example_depth());
    assert_eq!(step.info.pose.to_f64().unwrap()[6], 1.0);
    let req: Step<'_> = decode(&ex["step-request"]).unwrap();
    assert_eq!(req.actions.to_f64_lossless().unwrap()[2], -1.0);
    let err: ErrorReply = decode(&ex["error-reply"]).unwrap();
    assert_eq!(err.code, ErrorCode::NonFiniteAction);
    let info: InfoRequest = decode(&ex["info-request"]).unwrap();
    assert_eq!(info, InfoRequest {});
    // Unknown fields are ignored, absent optional fields take defaults.
    let extra = rmp_serde_like_map(&[("group", 3), ("future_field", 9)]);
    let close: Close = decode(&extra).unwrap();
    assert_eq!(close.group, 3);
    let reset: Reset = decode(&rmp_serde_like_map(&[("group", 3)])).unwrap();
    assert_eq!((reset.mask, reset.seed), (None, None));
}

#[test]
fn nil_means_absent_for_every_optional_field() {
    use rmpv::Value;
    let map = |fields: &[(&str, Value)]| {
        let v = Value::Map(fields.iter().map(|(k, v)| (Value::from(*k), v.clone())).collect());
        let mut out = Vec::new();
        rmpv::encode::write_value(&mut out, &v).unwrap();
        out
    };
    let nil_fields = [
        "scenes",
        "split",
        "width",
        "height",
        "depth",
        "max_steps",
        "success_mm",
        "success_deg",
        "seed",
        "autoreset",
    ];
    let mut create = vec![("client_id", Value::from("py-1")), ("num_envs", Value::from(2))];
    create.extend(nil_fields.iter().map(|k| (*k, Value::Nil)));
    let c: CreateGroup = decode(&map(&create)).unwrap();
    assert_eq!(
        c,
        CreateGroup {
            client_id: "py-1".into(),
            num_envs: 2,
            ..CreateGroup::default()
        }
    );
    let demos: DemosRequest = decode(&map(&[("rate", Value::from(1)), ("depth", Value::Nil)])).unwrap();
    assert_eq!(demos.depth, DepthEncoding::default());
    let reset: Reset = decode(&map(&[
        ("group", Value::from(3)),
        ("mask", Value::Nil),
        ("seed", Value::Nil),
    ]))
    .unwrap();
    assert_eq!((reset.mask, reset.seed), (None, None));
}

#[test]
fn envelope_fields_ride_in_the_request_map() {
    let close = Close { group: 3 };
    let timed = encode(&WithEnvelope {
        request: &close,
        timeout_ms: Some(250),
    });
    // One flat map: the request's fields and the envelope's, not a nested one.
    let mut flat = rmp_serde_like_map(&[("group", 3)]);
    flat[0] = 0x82;
    flat.push(0xaa);
    flat.extend_from_slice(b"timeout_ms");
    flat.extend_from_slice(&[0xcc, 250]);
    assert_eq!(timed, flat);
    let env: Envelope = decode(&timed).unwrap();
    assert_eq!(env.timeout_ms, Some(250));
    assert_eq!(decode::<Close>(&timed).unwrap(), close);
    // Without a timeout the bytes are the plain request's.
    let plain = encode(&WithEnvelope {
        request: &close,
        timeout_ms: None,
    });
    assert_eq!(plain, encode(&close));
    assert_eq!(decode::<Envelope>(&plain).unwrap(), Envelope::default());
    assert_eq!(decode::<Envelope>(&[]).unwrap(), Envelope::default());
}

/// A map of string → small positive int, hand-encoded (fixmap, fixstr, positive fixint).
fn rmp_serde_like_map(fields: &[(&str, u8)]) -> Vec<u8> {
    let mut out = vec![0x80 | fields.len() as u8];
    for (k, v) in fields {
        out.push(0xa0 | k.len() as u8);
        out.extend_from_slice(k.as_bytes());
        out.push(*v);
    }
    out
}

mod rmpv_check {
    /// Accepts any map.
    #[derive(serde::Deserialize)]
    pub struct AnyMap {}
}
