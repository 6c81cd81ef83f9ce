"""The image-only servo against a real server: it reaches the goal from the canonical evaluation
starts, agrees episode by episode with the Rust servo, and the evaluation rule is one rule (the
expert's outcomes are identical through ``ecmsim expert`` and ``evaluate``)."""

import json
import subprocess

import numpy as np
import pytest

from ecmsim_agents.illc.cli import main
from ecmsim_agents.illc.evaluate import evaluate, expert_policy
from ecmsim_agents.server import find_ecmsim
from ecmsim_agents.servo import NoGoal, estimate_goal, servo_action, servo_policy


def _rust_eval(scene_set, policy: str, split: str, episodes: int, seed: int) -> dict:
    out = subprocess.run(
        [str(find_ecmsim()), "expert", "--scenes", str(scene_set), "--split", split, "--episodes", str(episodes)]
        + ["--seed", str(seed), "--policy", policy, "--json"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return {r["scene"]: [[e["success"], e["steps"]] for e in r["episodes"]] for r in json.loads(out)["per_scene"]}


@pytest.mark.parametrize("split", ["train", "test"])
def test_expert_outcomes_are_identical_through_both_tools(client, scene_set, split):
    py = evaluate(client, expert_policy, split=split, episodes=6, num_envs=5, seed=3)
    assert py["episodes"] == _rust_eval(scene_set, "expert", split, 6, 3)
    assert py["summary"]["success_rate"]["mean"] == 100.0


def test_servo_reaches_the_goal_and_matches_the_rust_servo(client, scene_set):
    py = evaluate(client, servo_policy(client), split="train", episodes=4, num_envs=12, seed=5)
    assert py["summary"]["success_rate"]["mean"] >= 95.0
    rust = _rust_eval(scene_set, "servo", "train", 4, 5)
    successes = [s for eps in py["episodes"].values() for s, _ in eps]
    agree = sum(a == b for s in rust for a, b in zip(py["episodes"][s], rust[s], strict=True))
    # Same rule in two languages: the same outcome in (nearly) every episode.
    assert agree >= 0.95 * len(successes), (py["episodes"], rust)


def test_servo_cli_writes_eval_json(server, tmp_path, capsys):
    code = main(
        ["eval", "--baseline", "servo", "--split", "test", "--episodes", "2", "--server", server.endpoint]
        + ["--out", str(tmp_path)]
    )
    assert code == 0
    saved = json.loads((tmp_path / "eval.json").read_text())
    assert saved["summary"]["success_rate"]["mean"] >= 50.0
    assert "| servo |" in capsys.readouterr().out


def test_views_without_the_goal_content_are_typed_errors():
    k = {"fx": 100.0, "fy": 100.0, "cx": 7.5, "cy": 7.5}
    empty = np.zeros((16, 16), np.float32)
    with pytest.raises(NoGoal, match="no instrument"):
        estimate_goal(np.zeros((16, 16, 3), np.uint8), empty, k)
    # Tissue only (red, at 50 mm): still no instrument.
    red = np.zeros((16, 16, 3), np.uint8)
    red[..., 0] = 200
    with pytest.raises(NoGoal):
        estimate_goal(red, empty + 50.0, k)
    # Without an estimate the servo backs off along the optical axis to see more.
    assert servo_action(None).tolist() == [0, 0, -1, 0, 0, 0]
