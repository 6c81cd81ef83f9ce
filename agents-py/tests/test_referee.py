"""The referee's parts that run in this venv (bench/imitation, whose trainer needs its own): the
state a demonstration pose gets, checked against a real server's state group, the evaluation of
a state policy, the comparison's refusals, and our learner's runs written as the referee's."""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench" / "imitation"))

import compare  # noqa: E402
from states import observe, path_states  # noqa: E402

from ecmsim_agents.illc.evaluate import evaluate  # noqa: E402


def test_a_demonstration_pose_gets_the_servers_state(client):
    names = client.info()["splits"]["train"][:2]
    page = client.demos(scenes=names, rate=1, seed=3, start=0, count=8)
    goal = {d["scene"]: np.array(d["poses"][-1]) for d in page["demos"] if d["path"] == 0}
    path = page["demos"][0]
    states = path_states(path["poses"], goal[path["scene"]])
    assert states.shape == (len(path["poses"]), 6) and np.abs(states[-1]).max() < 1e-6
    with client.create_group(4, scenes=names, width=48, height=40, depth="none", observation="state", seed=1) as g:
        r = g.reset(seed=1)
        for i in range(4):
            scene = g.scenes[int(r.info["scene"][i])]
            mine = path_states(np.array(r.info["pose"][i : i + 1]), goal[scene])[0]
            np.testing.assert_allclose(mine, observe(r.state[i : i + 1])[0], atol=1e-5)


def test_a_state_policy_is_evaluated_from_the_canonical_starts(client):
    def towards_goal(r, group):
        return np.clip(observe(r.state), -1.0, 1.0)

    kw = dict(split="val", episodes=3, num_envs=8, width=48, height=40, show=False)
    out = evaluate(client, towards_goal, observation="state", **kw)
    again = evaluate(client, towards_goal, observation="state", **kw)
    assert out["observation"] == "state" and out["episodes"] == again["episodes"]
    assert out["summary"]["success_rate"]["mean"] > 50.0


def _result(impl: str, algo: str, seed: int, sr: float, prior: float | None = None) -> dict:
    val = {"final": {"summary": {"success_rate": {"mean": sr, "std": 0.0}}, "episodes": {}}}
    if prior is not None:
        val["prior"] = {"summary": {"success_rate": {"mean": prior, "std": 0.0}}, "episodes": {}}
    return {
        "impl": impl, "algo": algo, "seed": seed, "observation": "state", "frames": 4096 if algo != "bc" else 0,
        "bc_epochs": 50, "demos": {"scenes": 4, "rate": 0, "seed": seed, "trajectories": 4, "transitions": 32},
        "val": val,
    }  # fmt: skip


def _runs() -> list[dict]:
    return [
        _result(impl, algo, s, 30.0 + s + (5 if algo == "airl" else 0), 30.0 + s if algo == "airl" else None)
        for impl in ("imitation", "ecmsim")
        for algo in ("bc", "airl")
        for s in (0, 1, 2)
    ]


def test_the_comparison_pairs_by_seed_and_each_airl_against_its_prior():
    text = compare.table(compare.check(_runs()))
    assert "| imitation | airl | 3 | 35.0, 36.0, 37.0 | 36.00 ± 1.00 |" in text
    assert "| ecmsim | airl − prior | +5.00 | [+5.00, +5.00] |" in text
    # Each method both implementations ran, ours against the referee's, seed by seed.
    assert "| airl | +0.00 | [+0.00, +0.00] |" in text and "| bc | +0.00 |" in text


@pytest.mark.parametrize(
    "change, reason",
    [
        (lambda r: r["demos"].update(rate=32), "other demonstrations"),
        (lambda r: r["demos"].update(trajectories=5), "demonstrations differ"),
        (lambda r: r.update(observation="images"), "differ in observation"),
        (lambda r: r.update(frames=8192), "differ in frames"),
        (lambda r: r.update(seed=7), "not run on the same seeds"),
    ],
)
def test_the_comparison_refuses_runs_that_differ(change, reason):
    runs = copy.deepcopy(_runs())
    change(runs[-1])  # ecmsim airl, seed 2
    with pytest.raises(compare.Refused, match=reason):
        compare.check(runs)


def test_the_comparison_refuses_two_runs_of_one_seed(tmp_path, capsys):
    runs = _runs() + [_result("ecmsim", "bc", 0, 10.0)]
    files = []
    for i, r in enumerate(runs):
        files.append(tmp_path / f"{i}.json")
        files[-1].write_text(json.dumps(r))
    assert compare.main([str(f) for f in files]) == 2
    assert "two runs of seed 0" in capsys.readouterr().err


def test_a_variant_is_a_method_of_its_own():
    slow = [{**_result("imitation", "airl", s, 31.0 + s, 30.0 + s), "variant": "ppo_lr=1e-05"} for s in (0, 1, 2)]
    runs = _runs() + slow
    methods = compare.check(runs)
    assert ("imitation", "airl (ppo_lr=1e-05)") in methods and len(methods[("imitation", "airl")]) == 3
    assert "| imitation | airl (ppo_lr=1e-05) − prior | +1.00 |" in compare.table(methods)


def test_our_learners_run_is_written_as_the_referees(server, tmp_path):
    import ours

    shrink = ["adversarial.iterations=1", "bc.epochs=1", "rollout.num_envs=4", "rollout.steps=4", "val.episodes=1",
              "bc.demo_scenes=2", "eval.envs=8"]  # fmt: skip
    out = tmp_path / "ecmsim-airl-s0"
    ours.main(["--algo", "airl", "--seed", "0", "--server", server.endpoint, "--out", str(out), "--val-episodes", "1",
               *(a for s in shrink for a in ("--set", s))])  # fmt: skip
    mine = json.loads((out / "result.json").read_text())
    assert (mine["impl"], mine["algo"], mine["observation"], mine["frames"]) == ("ecmsim", "airl", "state", 16)
    assert {k: mine["demos"][k] for k in ("scenes", "rate", "seed", "trajectories")} == {
        "scenes": 2, "rate": 0, "seed": 0, "trajectories": 2,
    }  # fmt: skip
    assert mine["demos"]["transitions"] > 0
    assert set(mine["val"]) == {"prior", "final"} and mine["variant"] == ",".join(shrink)
    assert mine["discriminator"]["iterations"] == 1
    # It pairs with a referee run of the same demonstrations and frames, seed by seed.
    theirs = {**_result("imitation", "airl", 0, 50.0, 40.0), "frames": 16, "demos": mine["demos"]}
    methods = compare.check([mine, theirs])
    assert set(methods) == {("ecmsim", f"airl ({mine['variant']})"), ("imitation", "airl")}


def test_image_mode_observations_are_the_groups_rgbd_channels_first(client):
    from ecmsim_sb3 import DEPTH_MAX_MM, GroupVecEnv, image_obs

    rgb = np.arange(2 * 3 * 4 * 3, dtype=np.uint8).reshape(2, 3, 4, 3)
    depth = np.array([0.0, 0.4, 128.0, 300.0] * 6, np.float32).reshape(2, 3, 4)
    obs = image_obs(rgb, depth)
    assert obs.shape == (2, 4, 3, 4) and obs.dtype == np.uint8 and obs.flags.c_contiguous
    np.testing.assert_array_equal(obs[:, :3].transpose(0, 2, 3, 1), rgb)
    # 0 stays "no point"; ≈ 1 mm a level; depth beyond DEPTH_MAX_MM saturates.
    assert obs[0, 3, 0].tolist() == [0, 0, 128, 255] and DEPTH_MAX_MM == 256.0
    venv = GroupVecEnv(client, 4, split="train", seed=2, width=48, height=40, observation="images")
    try:
        assert venv.observation_space.shape == (4, 40, 48) and venv.observation_space.dtype == np.uint8
        first = venv.reset()
        assert first.shape == (4, 4, 40, 48) and venv.observation_space.contains(first[0])
        with client.create_group(4, split="train", width=48, height=40, seed=2) as g:
            r = g.reset(seed=2)
            np.testing.assert_array_equal(first, image_obs(r.rgb, r.depth))
        venv.step_async(np.zeros((4, 6), np.float32))
        obs, rewards, dones, infos = venv.step_wait()
        assert obs.shape == first.shape and len(infos) == 4
    finally:
        venv.close()


def test_image_mode_demonstrations_hold_a_rendered_frame_per_state(client):
    from ecmsim_sb3 import DemoSpec, demo_paths

    spec = DemoSpec(scenes=2, rate=1, seed=0, observation="images", width=48, height=40)
    paths = demo_paths(client, spec)
    states = demo_paths(client, DemoSpec(scenes=2, rate=1, seed=0))
    assert len(paths) == len(states) == 4
    for (obs, acts), (s, a) in zip(paths, states, strict=True):
        assert obs.shape == (len(acts) + 1, 4, 40, 48) and obs.dtype == np.uint8
        np.testing.assert_array_equal(acts, a)
        assert len(s) == len(obs)
    with pytest.raises(ValueError, match="observation 'pixels'"):
        DemoSpec(observation="pixels")


def test_our_finished_image_run_is_scored_as_the_referees(server, tmp_path):
    import ours

    from ecmsim_agents import Client
    from ecmsim_agents.illc.presets import preset
    from ecmsim_agents.illc.train import train

    run = tmp_path / "bc-s0"
    with Client(server.endpoint, timeout=20.0) as client:
        train(preset("tiny").updated({"algo": "bc", "val.split": ""}), client, run)
    out = tmp_path / "ecmsim-images-bc-s0"
    common = ["--server", server.endpoint, "--val-episodes", "1", "--observation", "images"]
    ours.main(["--algo", "bc", "--seed", "0", "--out", str(out), "--from-run", str(run), *common])
    mine = json.loads((out / "result.json").read_text())
    assert (mine["observation"], mine["image_size"], mine["frames"]) == ("images", [16, 16], 0)
    assert mine["val"]["final"]["episodes"] == mine["val"]["prior"]["episodes"]
    # A run of another algorithm, seed or mode is refused by name; so is --set beside --from-run.
    with pytest.raises(SystemExit, match="an image run of bc, seed 0; this comparison needs an image run of illc"):
        ours.main(["--algo", "airl", "--seed", "0", "--out", str(tmp_path / "x"), "--from-run", str(run), *common])
    with pytest.raises(SystemExit, match="--set would train another one"):
        ours.main(["--algo", "bc", "--seed", "0", "--out", str(tmp_path / "y"), "--from-run", str(run), "--set",
                   "bc.epochs=1", *common])  # fmt: skip
