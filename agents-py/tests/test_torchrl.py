import pytest
import torch
from torchrl.envs.utils import check_env_specs

from ecmsim_agents.client import ECMSimError
from ecmsim_agents.torchrl_env import ECMSimTorchEnv


def test_check_env_specs_and_partial_resets(server):
    env = ECMSimTorchEnv(4, endpoint=server.endpoint, width=32, height=24)
    check_env_specs(env, seed=3)
    td = env.rollout(25, break_when_any_done=False)
    assert td.batch_size == torch.Size([4, 25])
    done = td["next", "done"].squeeze(-1)
    assert done.any(), "random actions end some episodes within 25 steps"
    # After a done, the env was reset (partial reset through "_reset"): its step count restarts.
    steps = td["next", "episode_steps"].squeeze(-1)
    for e, t in done.nonzero().tolist():
        if t + 1 < 25:
            assert steps[e, t + 1] == 1
    env.close()


def test_seeded_rollouts_repeat(server):
    def run(seed):
        env = ECMSimTorchEnv(2, endpoint=server.endpoint, width=32, height=24)
        env.set_seed(seed)
        td = env.reset()
        out = [td["rgb"].clone()]
        for _ in range(3):
            td["action"] = torch.full((2, 6), 0.1)
            td = env.step(td)["next"]
            out.append(td["rgb"].clone())
        env.close()
        return torch.stack(out)

    assert torch.equal(run(4), run(4))
    assert not torch.equal(run(4), run(5))


def test_depth_encodings(server):
    # uint16 arrives as int32 (torch's uint16 has no comparisons), in the server's 1/64 mm units.
    want = {"uint16": (torch.int32, 65535), "uint8": (torch.uint8, 255)}
    ref = ECMSimTorchEnv(2, endpoint=server.endpoint, width=32, height=24)
    ref.set_seed(6)
    mm = ref.reset()["depth"]
    ref.close()
    for mode, (dtype, high) in want.items():
        env = ECMSimTorchEnv(2, endpoint=server.endpoint, width=32, height=24, depth=mode)
        check_env_specs(env, seed=3)
        spec = env.observation_spec["depth"]
        assert spec.dtype == dtype and spec.space.high.max() == high and spec.shape == (2, 24, 32, 1)
        env.set_seed(6)
        d = env.reset()["depth"]
        assert d.dtype == dtype and torch.equal(d == 0, mm == 0)
        if mode == "uint16":
            assert (d * (1 / 64) - mm).abs().max() <= 1 / 128 + 1e-4
        env.close()
    env = ECMSimTorchEnv(2, endpoint=server.endpoint, width=32, height=24, depth="none")
    assert "depth" not in env.observation_spec.keys() and "depth" not in env.reset().keys()
    env.close()


def test_same_step_restarts_match_masked_resets_without_a_reset_call(server):
    # The env's own group autoresets in the same step; the twin's group is `disabled`, whose
    # partial resets are masked `reset` calls (TorchRL's way). Same seed, same actions: the same
    # rollout, entry for entry, and the same-step env never calls `reset` after the first.
    from ecmsim_agents import Client

    with Client(server.endpoint) as c:
        disabled = c.create_group(4, split="train", width=32, height=24, depth="float32", seed=5, autoreset="disabled")
        twin = ECMSimTorchEnv(4, client=c, width=32, height=24, group=disabled)
        env = ECMSimTorchEnv(4, client=c, width=32, height=24, seed=5)
        assert env.group.autoreset == "same_step"
        calls = []
        reset = env.group.reset
        env.group.reset = lambda *a, **k: calls.append(k) or reset(*a, **k)
        torch.manual_seed(0)
        actions = torch.rand(30, 4, 6) * 2 - 1

        def rollout(e):
            td, out = e.reset(), []
            for t in range(30):
                td["action"] = actions[t]
                step, td = e.step_and_maybe_reset(td)
                out.append(step.clone())
            return torch.stack(out, dim=1)

        mine, theirs = rollout(env), rollout(twin)
        assert mine["next", "done"].any(), "random actions end some episodes within 30 steps"
        for key in theirs.keys(include_nested=True, leaves_only=True):
            assert torch.equal(mine[key], theirs[key]), key
        assert len(calls) == 1, "only the first reset reaches the server"
        # A server that predates reset_info cannot say where the new episodes start: a clear
        # error, not facts of the ended ones.
        old = ECMSimTorchEnv(4, client=c, width=32, height=24, seed=5)
        step = old.group.step

        def without_reset_info(*a, **k):
            r = step(*a, **k)
            r.reset_info = None
            return r

        old.group.step = without_reset_info
        with pytest.raises(ECMSimError, match="predates it"):
            rollout(old)
        for e in (env, twin, old):
            e.close()
