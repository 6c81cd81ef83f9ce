import json
from pathlib import Path

import pytest

from ecmsim_agents.metrics import Episode, metrics, summarize

VECTORS = Path(__file__).resolve().parents[2] / "ecmsim" / "tests" / "data" / "metrics_vectors.json"


def test_metrics_match_the_rust_test_vectors():
    data = json.loads(VECTORS.read_text())
    per_scene = []
    for scene in data["scenes"]:
        m = metrics([Episode(**e) for e in scene["episodes"]])
        exp = scene["expected"]
        assert m.episodes == exp["episodes"]
        assert m.success_rate == pytest.approx(exp["success_rate"])
        assert m.steps == pytest.approx(exp["steps"])
        if exp["action_efficiency"] is None:
            assert m.action_efficiency is None
        else:
            assert m.action_efficiency == pytest.approx(exp["action_efficiency"])
        per_scene.append(m)
    s = summarize(per_scene)
    exp = data["summary"]
    assert s.scenes == exp["scenes"]
    for k in ("success_rate", "action_efficiency", "steps"):
        assert getattr(s, k).mean == pytest.approx(exp[k]["mean"])
        assert getattr(s, k).std == pytest.approx(exp[k]["std"])


def test_hand_computed_efficiency():
    m = metrics([Episode(True, 5, (0, 0, 0), (3, 4, 0)), Episode(False, 16, (0, 0, 0), (9, 9, 9))])
    assert (m.success_rate, m.action_efficiency, m.steps) == (50.0, 1.0, 10.5)
