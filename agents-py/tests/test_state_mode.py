"""State groups (PROTOCOL.md §3.7) through the Python client, the gymnasium envs and TorchRL: the
goal relative to the camera, no images, the image envs' episodes; and the options that would mix
a state result with an image one, refused."""

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from ecmsim_agents import ECMSimEnv, ECMSimVectorEnv, ServerError
from ecmsim_agents.gym_env import STATE_SPACE

LIMITS = np.array([1.5] * 3 + [np.radians(3.0)] * 3, np.float32)


def towards_goal(state: np.ndarray) -> np.ndarray:
    """The state's motion as an action: divided by the limits, clipped."""
    return np.clip(state / LIMITS, -1.0, 1.0).astype(np.float32)


def test_a_state_vector_env_runs_the_image_envs_episodes(server):
    kw = dict(endpoint=server.endpoint, split="train", width=48, height=40, seed=5)
    kw["autoreset_mode"] = AutoresetMode.SAME_STEP
    s, im = ECMSimVectorEnv(4, observation="state", **kw), ECMSimVectorEnv(4, **kw)
    try:
        assert s.single_observation_space["state"] == STATE_SPACE and "rgb" not in s.single_observation_space
        assert s.group.observation == "state" and im.group.observation == "images"
        (os, infos), (oi, infoi) = s.reset(), im.reset()
        assert os["state"].shape == (4, 6) and os["state"].dtype == np.float32
        assert s.render() is None
        successes, finals = 0, 0
        for _ in range(40):
            a = towards_goal(os["state"])
            os, rs, ts, us, infos = s.step(a)
            oi, ri, ti, ui, infoi = im.step(a)
            np.testing.assert_array_equal(infos["pose"], infoi["pose"])
            np.testing.assert_array_equal(rs, ri)
            np.testing.assert_array_equal(ts, ti)
            if "final_obs" in infos:
                # SAME_STEP: the ended episodes' own info is final_info (info is the new ones').
                successes += int(infos["final_info"]["success"][ts].sum())
                for e in np.flatnonzero(infos["_final_obs"]):
                    assert infos["final_obs"][e]["state"].shape == (6,)
                    finals += 1
        # Steering by the state reaches the goal: the sanity task is solvable.
        assert successes >= 4 and finals >= successes
    finally:
        s.close()
        im.close()


def test_a_single_state_env_reaches_the_goal(server):
    env = ECMSimEnv(server.endpoint, split="train", width=32, height=32, observation="state")
    try:
        obs, _ = env.reset(seed=3)
        assert set(obs) == {"state"} and env.render() is None
        for _ in range(16):
            obs, _, term, trunc, info = env.step(towards_goal(obs["state"]))
            if term or trunc:
                break
        assert info["success"]
    finally:
        env.close()


def test_state_in_the_torchrl_env(server):
    import torch
    from torchrl.envs.utils import check_env_specs

    from ecmsim_agents import ECMSimTorchEnv

    env = ECMSimTorchEnv(3, endpoint=server.endpoint, width=32, height=32, observation="state")
    try:
        check_env_specs(env)
        td = env.reset()
        assert td["state"].shape == (3, 6) and "rgb" not in td.keys() and "depth" not in td.keys()
        td["action"] = torch.clamp(td["state"] / torch.as_tensor(LIMITS), -1.0, 1.0)
        out = env.step(td)
        assert out["next", "state"].shape == (3, 6)
    finally:
        env.close()


def test_options_that_would_mix_state_and_images_are_refused(server, client):
    with pytest.raises(ValueError, match="observes no images"):
        ECMSimVectorEnv(2, endpoint=server.endpoint, observation="state", depth="uint16")
    with pytest.raises(ValueError, match="no images to render"):
        ECMSimEnv(server.endpoint, observation="state", render_mode="rgb_array")
    with pytest.raises(ValueError, match="pool"):
        ECMSimVectorEnv(2, endpoint=server.endpoint, observation="state", pool=True)
    with pytest.raises(ValueError, match="observation must be one of"):
        ECMSimEnv(server.endpoint, observation="pixels")
    # On the wire: a state group with depth is the server's bad_request.
    with pytest.raises(ServerError, match="a state group sends no images") as e:
        client.create_group(1, observation="state", depth="float32")
    assert e.value.code == "bad_request"
