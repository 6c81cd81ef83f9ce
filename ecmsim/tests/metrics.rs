//! The metrics against the committed, hand-computed test vectors (shared with Python).

use ecmsim::metrics::{EpisodeRecord, Metrics, metrics, summarize};
use ecmsim::stats::MeanStd;
use serde::Deserialize;

#[derive(Deserialize)]
struct Scene {
    episodes: Vec<EpisodeRecord>,
    expected: Metrics,
}

#[derive(Deserialize)]
struct Summary {
    success_rate: (f64, f64),
    action_efficiency: (f64, f64),
    steps: (f64, f64),
    scenes: usize,
}

#[derive(Deserialize)]
struct MeanStdJson {
    mean: f64,
    std: f64,
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

#[test]
fn metrics_match_the_committed_vectors() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/metrics_vectors.json"
    ))
    .unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let scenes: Vec<Scene> = serde_json::from_value(doc["scenes"].clone()).unwrap();
    let mut per_scene = Vec::new();
    for (i, s) in scenes.iter().enumerate() {
        let m = metrics(&s.episodes);
        assert_eq!(m.episodes, s.expected.episodes, "scene {i}");
        assert!(close(m.success_rate, s.expected.success_rate), "scene {i}: {m:?}");
        assert!(close(m.steps, s.expected.steps), "scene {i}: {m:?}");
        match (m.action_efficiency, s.expected.action_efficiency) {
            (Some(a), Some(b)) => assert!(close(a, b), "scene {i}: {a} vs {b}"),
            (a, b) => assert_eq!(a, b, "scene {i}"),
        }
        per_scene.push(m);
    }
    let get = |k: &str| -> (f64, f64) {
        let v: MeanStdJson = serde_json::from_value(doc["summary"][k].clone()).unwrap();
        (v.mean, v.std)
    };
    let want = Summary {
        success_rate: get("success_rate"),
        action_efficiency: get("action_efficiency"),
        steps: get("steps"),
        scenes: doc["summary"]["scenes"].as_u64().unwrap() as usize,
    };
    let got = summarize(&per_scene);
    let check = |g: MeanStd, w: (f64, f64), name: &str| {
        assert!(close(g.mean, w.0) && close(g.std, w.1), "{name}: {g:?} vs {w:?}");
    };
    check(got.success_rate, want.success_rate, "success_rate");
    check(got.action_efficiency, want.action_efficiency, "action_efficiency");
    check(got.steps, want.steps, "steps");
    assert_eq!(got.scenes, want.scenes);
}
