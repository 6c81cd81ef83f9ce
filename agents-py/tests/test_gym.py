import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import ecmsim_agents  # noqa: F401  (registers ECMSim-v0)
from ecmsim_agents import ECMSimVectorEnv


def test_check_env(server):
    env = gym.make("ECMSim-v0", endpoint=server.endpoint, width=40, height=32, render_mode="rgb_array")
    check_env(env.unwrapped)
    obs, info = env.reset(seed=5)
    assert env.observation_space.contains(obs)
    assert env.render().shape == (32, 40, 3)
    total = 0
    for _ in range(20):
        obs, r, term, trunc, info = env.step(env.unwrapped.expert_action())
        total += r
        if term or trunc:
            break
    assert term and info["success"], "the expert reaches the goal"
    env.close()


def _drive(env: ECMSimVectorEnv, steps: int):
    out = []
    for _ in range(steps):
        out.append(env.step(env.expert_actions()))
    return out


def test_vector_next_step_autoreset(server):
    env = gym.make_vec(
        "ECMSim-v0", num_envs=4, vectorization_mode="vector_entry_point", endpoint=server.endpoint, width=32, height=24
    )
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    env.reset(seed=1)
    prev_done = np.zeros(4, bool)
    resets = 0
    for obs, reward, term, trunc, info in _drive(env, 30):
        # An env that ended in the previous step is reset now: reward 0, not done, step 0.
        assert np.array_equal(info["reset"], prev_done)
        assert (reward[prev_done] == 0).all() and not (term | trunc)[prev_done].any()
        assert (info["steps"][prev_done] == 0).all()
        resets += prev_done.sum()
        prev_done = term | trunc
        assert env.observation_space.contains(obs)
    assert resets >= 4
    env.close()


def test_vector_same_step_autoreset(server):
    env = ECMSimVectorEnv(3, endpoint=server.endpoint, width=32, height=24, autoreset_mode=AutoresetMode.SAME_STEP)
    env.reset(seed=2)
    seen = False
    for _obs, _reward, term, trunc, info in _drive(env, 20):
        done = term | trunc
        if done.any():
            seen = True
            assert np.array_equal(info["_final_obs"], done)
            for e in np.flatnonzero(done):
                assert info["final_obs"][e]["rgb"].shape == (24, 32, 3)
                assert info["reset"][e] and info["final_info"]["success"][e]
    assert seen
    env.close()


def test_vector_partial_reset_and_seeding(server):
    a = ECMSimVectorEnv(3, endpoint=server.endpoint, width=32, height=24, autoreset_mode=AutoresetMode.DISABLED)
    b = ECMSimVectorEnv(3, endpoint=server.endpoint, width=32, height=24, autoreset_mode=AutoresetMode.DISABLED)
    oa, ia = a.reset(seed=9)
    ob, ib = b.reset(seed=9)
    assert np.array_equal(oa["rgb"], ob["rgb"]) and np.array_equal(ia["pose"], ib["pose"])
    actions = np.tile(np.linspace(-1, 1, 6, dtype=np.float32), (3, 1))
    ra, rb = a.step(actions), b.step(actions)
    assert np.array_equal(ra[0]["depth"], rb[0]["depth"]) and np.array_equal(ra[1], rb[1])
    oc, _ = a.reset(seed=10)
    assert not np.array_equal(oc["rgb"], oa["rgb"])
    before = np.array(a.step(actions)[4]["pose"])
    _, info = a.reset(options={"reset_mask": np.array([False, True, False])})
    assert np.array_equal(info["reset"], [False, True, False])
    assert np.array_equal(info["pose"][[0, 2]], before[[0, 2]])
    a.close()
    b.close()
