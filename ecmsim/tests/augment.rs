//! Expert preprocessing and SPTA: the Savitzky–Golay filter against scipy, orientation smoothing
//! free of sign flips, equally spaced waypoints, actions that replay the path, and augmented
//! demonstrations that start at their sampled pose and end near the expert's.

use std::sync::OnceLock;

use ecmsim::augment::{
    ACTION_TOLERANCE, AugmentError, Demonstration, PreprocessConfig, SptaConfig, augment, combined_distance,
    demonstrations, expert_actions, expert_demonstration, log_rotation, resample, rotation_angle,
    rotation_scale_mm_per_rad, savgol_linear, smooth, spta, table_steps,
};
use ecmsim::generate::{GenerateConfig, generate_scene};
use ecmsim::pose::{ActionLimits, Pose, apply_action, position_error};
use ecmsim::stats::MeanStd;
use ecmsim::trajectory::Trajectory;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

const SCENES: usize = 10;

/// Raw trajectories of the first scenes of the default benchmark (generated once per binary).
fn scenes() -> &'static [Trajectory] {
    static CACHE: OnceLock<Vec<Trajectory>> = OnceLock::new();
    CACHE.get_or_init(|| {
        (0..SCENES)
            .map(|i| {
                generate_scene(&GenerateConfig::default(), i)
                    .into_scene("s")
                    .trajectory
            })
            .collect()
    })
}

fn same_pose(a: &Pose, b: &Pose, tol: f64) -> bool {
    position_error(a, b) <= tol && rotation_angle(&a.rotation, &b.rotation) <= tol
}

fn trajectory(poses: Vec<Pose>) -> Trajectory {
    Trajectory {
        timestamps: (0..poses.len()).map(|i| i as f64 / 30.0).collect(),
        poses,
    }
}

#[derive(serde::Deserialize)]
struct Reference {
    cases: Vec<Case>,
}

#[derive(serde::Deserialize)]
struct Case {
    name: String,
    request_window: usize,
    x: Vec<f64>,
    y: Vec<f64>,
}

#[test]
fn savgol_matches_scipy() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/augment/savgol_reference.json"
    );
    let reference: Reference = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert!(reference.cases.len() >= 18);
    for case in &reference.cases {
        let ours = savgol_linear(&case.x, case.request_window).unwrap();
        assert_eq!(ours.len(), case.y.len());
        for (i, (a, b)) in ours.iter().zip(&case.y).enumerate() {
            assert!(
                (a - b).abs() < 1e-9,
                "{} window {} sample {i}: {a} vs scipy {b}",
                case.name,
                case.request_window
            );
        }
    }
}

#[test]
fn orientation_smoothing_ignores_quaternion_signs() {
    for (i, raw) in scenes().iter().enumerate() {
        let mut flipped = raw.clone();
        for (k, p) in flipped.poses.iter_mut().enumerate() {
            if k % 2 == 1 || k % 7 == 3 {
                p.rotation = UnitQuaternion::new_unchecked(-p.rotation.into_inner());
            }
        }
        let (a, b) = (smooth(raw, 5).unwrap(), smooth(&flipped, 5).unwrap());
        assert_eq!(a.timestamps, raw.timestamps);
        for (p, q) in a.poses.iter().zip(&b.poses) {
            assert!(same_pose(p, q, 1e-12), "scene {i}");
        }
    }
}

#[test]
fn constant_rotation_survives_smoothing() {
    let rotation = UnitQuaternion::from_euler_angles(2.9, -0.4, 1.7);
    let poses: Vec<Pose> = (0..12)
        .map(|k| {
            let wobble = 0.05 * ((k * 5 % 3) as f64 - 1.0);
            // Half the quaternions with the other sign: the same rotation.
            let q = if k % 2 == 0 {
                rotation
            } else {
                UnitQuaternion::new_unchecked(-rotation.into_inner())
            };
            Isometry3::from_parts(Translation3::new(0.5 * k as f64, wobble, 40.0), q)
        })
        .collect();
    for window in [3, 5, 7, 15] {
        let smoothed = smooth(&trajectory(poses.clone()), window).unwrap();
        for p in &smoothed.poses {
            assert!(rotation_angle(&p.rotation, &rotation) < 1e-12, "window {window}");
        }
    }
}

#[test]
fn smoothing_removes_tremor() {
    let roughness = |t: &Trajectory| -> (f64, f64) {
        let p: Vec<Vector3<f64>> = t.poses.iter().map(|p| p.translation.vector).collect();
        let translation = p.windows(3).map(|w| (w[0] - 2.0 * w[1] + w[2]).norm()).sum();
        // Changes of angular velocity: tremor makes them large, smooth turning small.
        let velocity: Vec<Vector3<f64>> = t
            .poses
            .windows(2)
            .map(|w| log_rotation(&(w[0].rotation.inverse() * w[1].rotation)))
            .collect();
        let rotation = velocity.windows(2).map(|v| (v[1] - v[0]).norm()).sum();
        (translation, rotation)
    };
    for (i, raw) in scenes().iter().enumerate() {
        let (rt, rr) = roughness(raw);
        let (st, sr) = roughness(&smooth(raw, 5).unwrap());
        assert!(
            st < 0.8 * rt && sr < 0.8 * rr,
            "scene {i}: {st} vs {rt}, {sr} vs {rr}"
        );
        let two = trajectory(raw.poses[..2].to_vec());
        assert_eq!(smooth(&two, 5).unwrap(), two);
    }
}

#[test]
fn waypoints_are_equally_spaced_and_keep_the_endpoint() {
    let limits = ActionLimits::default();
    let rho = rotation_scale_mm_per_rad(&limits);
    for d in [0.5, 1.0, 1.5] {
        for (i, raw) in scenes().iter().enumerate() {
            let smoothed = smooth(raw, 5).unwrap();
            let w = resample(&smoothed.poses, d, rho, &limits).unwrap();
            assert!(w.len() >= 3, "scene {i}: {} waypoints", w.len());
            assert_eq!(w[0], smoothed.poses[0]);
            assert_eq!(
                w.last(),
                smoothed.poses.last(),
                "the endpoint is the smoothed endpoint"
            );
            let steps: Vec<f64> = w
                .windows(2)
                .map(|p| combined_distance(&p[0], &p[1], rho))
                .collect();
            let (last, equal) = steps.split_last().unwrap();
            for (j, s) in equal.iter().enumerate() {
                assert!((s - d).abs() < 1e-6, "scene {i} d {d} step {j}: {s}");
            }
            assert!(
                *last > 0.5 * d - 1e-9 && *last < 1.5 * d,
                "scene {i} d {d}: last {last}"
            );
        }
    }
}

#[test]
fn bad_preprocessing_parameters_are_rejected() {
    let raw = &scenes()[0];
    for d_fixed_mm in [1.6, 0.0, -0.5, f64::NAN] {
        let cfg = PreprocessConfig {
            d_fixed_mm,
            ..Default::default()
        };
        assert!(
            matches!(
                expert_demonstration(raw, &cfg),
                Err(AugmentError::BadSpacing { .. })
            ),
            "{d_fixed_mm}"
        );
    }
    let cfg = PreprocessConfig {
        window: 4,
        ..Default::default()
    };
    assert_eq!(expert_demonstration(raw, &cfg), Err(AugmentError::BadWindow(4)));
    let one = trajectory(raw.poses[..1].to_vec());
    assert!(matches!(
        expert_demonstration(&one, &PreprocessConfig::default()),
        Err(AugmentError::TooFewPoses { got: 1, .. })
    ));
    let mut mismatched = raw.clone();
    mismatched.timestamps.pop();
    assert!(matches!(
        smooth(&mismatched, 5),
        Err(AugmentError::LengthMismatch { .. })
    ));
}

#[test]
fn pure_rotation_gives_several_waypoints() {
    let limits = ActionLimits::default();
    let rho = rotation_scale_mm_per_rad(&limits);
    let axis = Vector3::new(0.2, 1.0, -0.3).normalize();
    // 20° in 15 frames about a fixed camera centre, with angular tremor.
    let poses: Vec<Pose> = (0..15)
        .map(|k| {
            let jitter = Vector3::new(1.0, -0.5, 0.3) * (0.002 * ((k * 3 % 4) as f64 - 1.5));
            let r = axis * (20f64.to_radians() * k as f64 / 14.0) + jitter;
            Isometry3::from_parts(
                Translation3::new(3.0, -2.0, 50.0),
                UnitQuaternion::from_scaled_axis(r),
            )
        })
        .collect();
    let demo = expert_demonstration(&trajectory(poses), &PreprocessConfig::default()).unwrap();
    let w = &demo.waypoints;
    // ≈ 20° · ρ ≈ 10 combined mm: about ten 2° steps.
    assert!((8..=12).contains(&w.len()), "{} waypoints", w.len());
    for p in w {
        assert!((p.translation.vector - Vector3::new(3.0, -2.0, 50.0)).norm() < 1e-12);
    }
    for pair in w[..w.len() - 1].windows(2) {
        assert!((combined_distance(&pair[0], &pair[1], rho) - 1.0).abs() < 1e-6);
    }
    assert!(demo.actions.iter().all(|a| a[..3].iter().all(|v| v.abs() < 1e-9)));
}

/// Replays `demo` and checks it passes through every waypoint, in order, with every action
/// within the limits.
fn assert_replays(demo: &Demonstration, what: &str) {
    assert!(
        demo.actions
            .iter()
            .all(|a| a.iter().all(|v| v.abs() <= 1.0 + ACTION_TOLERANCE)),
        "{what}: action over the limit"
    );
    let states = demo.states();
    assert_eq!(states.len(), demo.steps() + 1);
    let mut next = 0;
    for s in &states {
        if next < demo.waypoints.len() && same_pose(s, &demo.waypoints[next], 1e-9) {
            next += 1;
        }
    }
    assert_eq!(
        next,
        demo.waypoints.len(),
        "{what}: replay missed waypoint {next}"
    );
    assert!(same_pose(states.last().unwrap(), demo.endpoint(), 1e-9), "{what}");
}

#[test]
fn expert_actions_replay_the_waypoints() {
    let cfg = PreprocessConfig::default();
    for (i, raw) in scenes().iter().enumerate() {
        let demo = expert_demonstration(raw, &cfg).unwrap();
        assert_eq!(demo.steps(), table_steps(raw, &cfg).unwrap());
        assert!(demo.steps() >= demo.waypoints.len() - 1);
        assert_replays(&demo, &format!("scene {i}"));
    }
    // Steps far over the limits are split, and replaying still lands on each waypoint.
    let limits = ActionLimits::default();
    let big: Vec<Pose> = (0..4)
        .map(|k| {
            Isometry3::from_parts(
                Translation3::new(4.0 * k as f64, -3.0 * k as f64, 0.5 * k as f64),
                UnitQuaternion::from_euler_angles(0.1 * k as f64, -0.15 * k as f64, 0.3 * k as f64),
            )
        })
        .collect();
    let demo = Demonstration::from_waypoints(big.clone(), limits);
    assert!(
        demo.steps() >= 3 * 6,
        "0.3 rad per step needs ≥ 6 splits: {}",
        demo.steps()
    );
    assert_eq!(demo.actions, expert_actions(&big, &limits));
    assert_replays(&demo, "large steps");
    let mut pose = big[0];
    for a in &demo.actions {
        pose = apply_action(&pose, a, &limits);
    }
    assert!(same_pose(&pose, &big[3], 1e-9));
}

#[test]
fn table_steps_match_the_path_length() {
    let cfg = PreprocessConfig::default();
    let steps: Vec<f64> = scenes()
        .iter()
        .map(|t| table_steps(t, &cfg).unwrap() as f64)
        .collect();
    let lengths: Vec<f64> = scenes()
        .iter()
        .map(|t| smooth(t, 5).unwrap().path_length())
        .collect();
    for (s, l) in steps.iter().zip(&lengths) {
        // At 1 combined mm per step, never fewer steps than smoothed millimetres (minus the
        // merged remainder), and rotation adds only a few.
        assert!(
            *s >= (l - 0.5).floor() && *s <= 2.0 * l + 3.0,
            "{s} steps for {l} mm"
        );
    }
    let stats = MeanStd::of(&steps);
    assert!(stats.mean > 3.0 && stats.mean < 20.0, "{stats}");
}

#[test]
fn spta_starts_at_the_sample_and_ends_near_the_expert() {
    let cfg = SptaConfig::default();
    for (i, raw) in scenes().iter().enumerate() {
        let expert = expert_demonstration(raw, &PreprocessConfig::default()).unwrap();
        let w = &expert.waypoints;
        for seed in 0..16u64 {
            let what = format!("scene {i} seed {seed}");
            let a = spta(w, &expert.limits, &cfg, seed).unwrap();
            let demo = &a.demonstration;
            assert!(same_pose(demo.start(), &a.start, 1e-9), "{what}");
            assert!(a.workspace.contains(&a.start.translation.vector, 1e-12), "{what}");
            assert!((1.0..cfg.k_max).contains(&a.workspace.k), "{what}");
            assert!(
                rotation_angle(&a.start.rotation, &w[0].rotation) <= cfg.start_rotation_rad + 1e-12,
                "{what}"
            );
            assert!(a.reference_start < w.len() - 1, "{what}");
            for j in 0..w.len() - 1 {
                let (d_star, d_j) = (
                    (w[a.reference_start].translation.vector - a.start.translation.vector).norm(),
                    (w[j].translation.vector - a.start.translation.vector).norm(),
                );
                assert!(d_star <= d_j, "{what}: j* is not the nearest waypoint");
            }
            assert_eq!(demo.waypoints.len(), w.len() - a.reference_start, "{what}");

            // Ends within ε of the expert's endpoint, after replaying the actions.
            let (eps_p, eps_r) = (a.epsilon_position.norm(), a.epsilon_rotation.norm());
            assert!(eps_p <= cfg.epsilon_position_mm && eps_r <= cfg.epsilon_rotation_rad);
            let reached = *demo.states().last().unwrap();
            let end = expert.endpoint();
            assert!(position_error(&reached, end) <= eps_p + 1e-9, "{what}");
            assert!(
                rotation_angle(&reached.rotation, &end.rotation) <= eps_r + 1e-9,
                "{what}"
            );

            // Shape: once e^{γ j'} < 0.05 the offset from the reference is ≤ 0.05·|e_0| + |ε|.
            let (dist_p, dist_r) = (a.initial_offset_position.norm(), a.initial_offset_rotation.norm());
            assert!((dist_p - position_error(&a.start, &w[a.reference_start])).abs() < 1e-9);
            for (jp, p) in demo.waypoints.iter().enumerate() {
                if (cfg.gamma * jp as f64).exp() >= 0.05 {
                    continue;
                }
                let reference = &w[a.reference_start + jp];
                assert!(
                    position_error(p, reference) <= 0.05 * dist_p + eps_p + 1e-9,
                    "{what} j' {jp}"
                );
                let dr = rotation_angle(&p.rotation, &reference.rotation);
                assert!(dr <= 0.05 * dist_r + eps_r + 1e-9, "{what} j' {jp}");
            }
            assert_replays(demo, &what);
        }
    }
}

#[test]
fn spta_is_deterministic_per_seed() {
    let expert = expert_demonstration(&scenes()[3], &PreprocessConfig::default()).unwrap();
    let cfg = SptaConfig {
        rate: 6,
        ..Default::default()
    };
    let (a, b) = (
        augment(&expert, &cfg, 42).unwrap(),
        augment(&expert, &cfg, 42).unwrap(),
    );
    assert_eq!(a.len(), 6);
    assert_eq!(a, b);
    let c = augment(&expert, &cfg, 43).unwrap();
    for (x, y) in a.iter().zip(&c) {
        assert_ne!(x.start, y.start);
        assert_ne!(x.demonstration, y.demonstration);
    }
    // Paths of one scene differ from each other too.
    assert_ne!(a[0].start, a[1].start);
    let single = spta(&expert.waypoints, &expert.limits, &cfg, 7).unwrap();
    assert_eq!(single, spta(&expert.waypoints, &expert.limits, &cfg, 7).unwrap());

    let all = demonstrations(&scenes()[3], &PreprocessConfig::default(), &cfg, 42).unwrap();
    assert_eq!(all.len(), 7);
    assert_eq!(all[0], expert);
    assert_eq!(all[1], a[0].demonstration);
    let raw_only = SptaConfig {
        rate: 0,
        ..Default::default()
    };
    assert_eq!(
        demonstrations(&scenes()[3], &PreprocessConfig::default(), &raw_only, 42).unwrap(),
        vec![expert]
    );
}
