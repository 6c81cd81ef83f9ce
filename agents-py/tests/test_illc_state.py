"""The learner in state mode (``net.observation = "state"``, PROTOCOL.md §3.7): demonstrations whose
states are the server's, networks that read six numbers, and BC, GAIL and ILLC trained and
evaluated against a real server, their results marked as state results."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from ecmsim_agents.demos import DemoDataset
from ecmsim_agents.illc.adversarial import AIRL, GAIL, Transitions, gradient_penalty
from ecmsim_agents.illc.augment import mirror_action
from ecmsim_agents.illc.cli import main
from ecmsim_agents.illc.evaluate import evaluate, net_policy
from ecmsim_agents.illc.nets import STATE_UNITS, ActorCritic
from ecmsim_agents.illc.presets import preset
from ecmsim_agents.illc.train import check_config, load_policy, train


def tiny_state(algo: str):
    return preset("tiny").updated({"algo": algo, "net.observation": "state", "bc.demo_scenes": 2})


def test_state_demonstrations_hold_the_servers_states(client):
    names = client.info()["splits"]["train"]
    demos = DemoDataset.from_server(client, scenes=names[:2], rate=1, seed=3, observation="state")
    assert demos.rgb is None and demos.depth is None and demos.state.shape[1] == 6
    assert demos.scenes == names[:2] and set(demos.demo.tolist()) == {0, 1}
    # The expert's path ends at the goal (state zero); an SPTA path ends within success of it.
    last = demos[torch.nonzero(demos.done).flatten()]
    expert, spta = last["next_state"][last["demo"] == 0], last["next_state"][last["demo"] == 1]
    assert expert.abs().max() < 1e-4
    assert spta[:, :3].norm(dim=1).max() < 2.0 and spta[:, 3:].abs().max() < np.deg2rad(5.0)
    # A state group's observation at a start is what the dataset would store for that pose.
    from ecmsim_agents.demos import pose_states

    with client.create_group(4, scenes=names[:2], width=48, height=40, depth="none", observation="state") as g:
        r = g.reset(seed=5)
        for i in range(4):
            goal = demos.goal_pose[g.scenes[int(r.info["scene"][i])]]
            mine = pose_states(np.array(r.info["pose"][i : i + 1]), goal)[0]
            np.testing.assert_allclose(mine, np.array(r.state[i]), atol=1e-4)
    # Items and the replay buffer carry states where image demonstrations carry frames.
    td = demos.as_tensordict()
    assert td["state"].shape == (len(demos), 6) and td["next", "state"].shape == (len(demos), 6)
    assert "rgb" not in td.keys()
    with pytest.raises(ValueError, match="image demonstrations"):
        demos.with_states(None, None, torch.zeros(1, 6), ["x"])


def test_state_networks_read_six_numbers_and_mirror_as_a_motion():
    torch.manual_seed(0)
    net = ActorCritic(hidden=32, observation="state", mirror_average=False)
    assert net.obs_keys == ("state",)
    state = torch.randn(5, 6) * STATE_UNITS * 4
    mu, log_std, v = net({"state": state})
    assert mu.shape == (5, 6) and log_std.shape == (5, 6) and v.shape == (5,)
    # The deterministic mirror average is exactly equivariant under the left–right mirror.
    net.mirror_average = True
    a = net.act({"state": state}, deterministic=True)[0]
    b = net.act({"state": mirror_action(state)}, deterministic=True)[0]
    assert torch.allclose(b, mirror_action(a), atol=1e-6)
    # The discriminators take states too; the R1 penalty is finite and trains their weights.
    s = {"state": state}
    t = Transitions(s, s, torch.zeros(5), torch.zeros(5), torch.zeros(5, 6))
    airl = AIRL(True, 0.9, observation="state")
    assert airl.f(t).shape == (5,) and GAIL(True, observation="state").logits(t).shape == (5,)
    gp = gradient_penalty(airl, t)
    gp.backward()
    assert gp.item() >= 0 and airl.r_b.mlp[0].weight.grad is not None


@pytest.mark.parametrize("algo", ["bc", "gail", "illc"])
def test_state_runs_train_and_evaluate_as_state_results(client, tmp_path, algo):
    cfg = tiny_state(algo)
    train(cfg, client, tmp_path / algo)
    net, saved = load_policy(tmp_path / algo)
    assert saved.net.observation == "state" and net.obs_keys == ("state",)
    r = evaluate(client, net_policy(net), split="val", episodes=2, num_envs=4, observation="state")
    assert r["observation"] == "state" and r["summary"]["scenes"] == 2
    if algo != "bc":
        rows = list(csv.DictReader(open(tmp_path / algo / "log.csv")))
        assert [int(x["iteration"]) for x in rows] == [1, 2]
    # An image policy cannot be evaluated on a state group, nor a state policy on images.
    with pytest.raises(ValueError, match="state group"):
        evaluate(client, net_policy(net), split="val", episodes=1, num_envs=2)


def test_illc_eval_of_a_state_run_writes_a_state_result(server, client, tmp_path):
    train(tiny_state("bc"), client, tmp_path / "run")
    args = ["eval", "--run", str(tmp_path / "run"), "--split", "val", "--episodes", "2", "--server", server.endpoint]
    assert main(args) == 0
    result = json.loads((tmp_path / "run" / "eval-val" / "eval.json").read_text())
    assert result["observation"] == "state"


def test_state_mode_refuses_what_needs_images():
    with pytest.raises(ValueError, match="closed-loop labels rendered frames"):
        check_config(tiny_state("closed-loop"))
    with pytest.raises(ValueError, match="colour jitter needs images"):
        check_config(tiny_state("bc").updated({"bc.jitter": 0.2}))
    with pytest.raises(ValueError, match="net.observation='pixels'"):
        check_config(tiny_state("bc").updated({"net.observation": "pixels"}))
    with pytest.raises(ValueError, match="bc.demo_scenes=-1"):
        check_config(preset("tiny").updated({"bc.demo_scenes": -1}))


def test_the_state_preset_is_the_referees_protocol():
    cfg = preset("state")
    check_config(cfg)
    # 64 envs × 64 steps = 4096 frames an iteration, 50 iterations: the referee's 204 800 frames.
    assert cfg.rollout.num_envs * cfg.rollout.steps * cfg.adversarial.iterations == 204_800
    assert (cfg.bc.demo_scenes, cfg.bc.spta_rate, cfg.bc.epochs, cfg.adversarial.max_minutes) == (4, 0, 50, 0.0)
