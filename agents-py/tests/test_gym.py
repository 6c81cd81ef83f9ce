import contextlib
import inspect
import logging
import re
import subprocess
import threading
import time

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import ecmsim_agents  # noqa: F401  (registers ECMSim-v0)
from ecmsim_agents import ECMSimVectorEnv, NoServerError, discover
from ecmsim_agents.gym_env import POOL_GRACE_S
from ecmsim_agents.server import ServerProcess, find_ecmsim, free_port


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
                # The info beside the new observation is the new episode's (gymnasium's SAME_STEP).
                assert info["steps"][e] == 0 and info["final_info"]["steps"][e] > 0
                assert not np.array_equal(info["pose"][e], info["final_info"]["pose"][e])
    assert seen
    env.close()


def test_vector_partial_reset_and_seeding(server):
    a = ECMSimVectorEnv(3, endpoint=server.endpoint, width=32, height=24, autoreset_mode=AutoresetMode.DISABLED)
    b = ECMSimVectorEnv(3, endpoint=server.endpoint, width=32, height=24, autoreset_mode=AutoresetMode.DISABLED)
    oa, ia = a.reset(seed=9)
    ob, ib = b.reset(seed=9)
    assert np.array_equal(oa["rgb"], ob["rgb"]) and np.array_equal(ia["pose"], ib["pose"])
    first = oa["rgb"].copy()  # arena views last until the step after next
    actions = np.tile(np.linspace(-1, 1, 6, dtype=np.float32), (3, 1))
    ra, rb = a.step(actions), b.step(actions)
    assert np.array_equal(ra[0]["depth"], rb[0]["depth"]) and np.array_equal(ra[1], rb[1])
    oc, _ = a.reset(seed=10)
    assert not np.array_equal(oc["rgb"], first)
    before = np.array(a.step(actions)[4]["pose"])
    _, info = a.reset(options={"reset_mask": np.array([False, True, False])})
    assert np.array_equal(info["reset"], [False, True, False])
    assert np.array_equal(info["pose"][[0, 2]], before[[0, 2]])
    a.close()
    b.close()


def test_depth_encodings_agree(server):
    # The same episodes with each encoding: uint16 is the server's 1/64 mm units, uint8 the depth
    # scaled to 0..255 over 0..depth_max_mm; "no point" stays 0 in all of them.
    envs = {
        mode: ECMSimVectorEnv(2, endpoint=server.endpoint, width=32, height=24, depth=mode, seed=3, depth_max_mm=128.0)
        for mode in ("float32", "uint16", "uint8", "none")
    }
    try:
        actions = np.tile(np.linspace(-1, 1, 6, dtype=np.float32), (2, 1))
        for step in range(2):
            out = {m: (e.reset()[0] if step == 0 else e.step(actions)[0]) for m, e in envs.items()}
            for m, obs in out.items():
                assert envs[m].observation_space.contains(obs), m
            mm, u16, u8 = out["float32"]["depth"], out["uint16"]["depth"], out["uint8"]["depth"]
            assert u16.dtype == np.uint16 and u8.dtype == np.uint8 and u16.shape == u8.shape == mm.shape
            assert "depth" not in out["none"] and np.array_equal(out["none"]["rgb"], out["float32"]["rgb"])
            scale = envs["uint16"].group.depth_scale_mm
            assert scale == 1 / 64 and np.abs(u16 * scale - mm).max() <= scale / 2 + 1e-4
            want = np.minimum(np.rint(mm * 255 / 128.0), 255)
            # uint8 is made from uint16: a pixel on a rounding boundary may differ by one.
            assert np.array_equal(u8 == 0, mm == 0) and np.abs(u8 - want).max() <= 1
            assert (u8[mm >= 129] == 255).all()
    finally:
        for e in envs.values():
            e.close()


def test_single_env_depth_encodings_pass_check_env(server):
    for mode in ("uint16", "uint8", "none"):
        env = gym.make("ECMSim-v0", endpoint=server.endpoint, width=40, height=32, depth=mode)
        check_env(env.unwrapped)
        obs, _ = env.reset(seed=1)
        assert ("depth" in obs) == (mode != "none")
        env.close()
    with pytest.raises(ValueError, match="depth 'mm': one of float32, uint16, uint8, none"):
        ECMSimVectorEnv(1, endpoint=server.endpoint, depth="mm")


def test_pool_grace_defaults_to_illc_trains(capsys):
    from ecmsim_agents.illc.cli import main

    with pytest.raises(SystemExit):
        main(["train", "--help"])
    helptext = " ".join(capsys.readouterr().out.split())
    default = float(re.search(r"--grace SECONDS .*?\(default (\d+)\)", helptext)[1])
    assert inspect.signature(ECMSimVectorEnv).parameters["grace_s"].default == default == POOL_GRACE_S


@contextlib.contextmanager
def _router():
    ep = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([str(find_ecmsim()), "router", "--listen", ep], stderr=subprocess.DEVNULL)
    try:
        yield ep
    finally:
        proc.terminate()
        proc.wait(10)


def _wait_for(router, namespace, timeout=30.0):
    deadline = time.monotonic() + timeout
    while namespace not in {s["namespace"] for s in discover(router, timeout=2.0)}:
        assert time.monotonic() < deadline, f"{namespace} never appeared behind {router}"
        time.sleep(0.2)


def test_a_pooled_env_waits_for_a_replacement_server(scene_set, caplog):
    zero = np.zeros((2, 6), np.float32)
    opts = dict(width=16, height=16, seed=4, max_steps=64, pool=True)
    started: list[ServerProcess] = []
    with _router() as router:

        def start() -> None:
            args = ("--connect", router, "--renderer", "cpu", "--namespace", "grace")
            started.append(ServerProcess(scene_set, args=args))

        try:
            start()
            _wait_for(router, "grace")
            env = ECMSimVectorEnv(2, endpoint=router, grace_s=60, **opts)
            try:
                env.reset()
                started[0].stop()
                _, _, _, trunc, info = env.step(zero)  # the server's episodes end here
                assert info["server_lost"].all() and trunc.all()
                # A replacement starts while the env waits at the boundary (next_step).
                restart = threading.Timer(1.5, start)
                restart.start()
                with caplog.at_level(logging.WARNING, logger="ecmsim_agents.gym_env"):
                    _, _, _, _, info = env.step(zero)
                restart.join()
                assert info["reset"].all() and not info["server_lost"].any()
                assert "waiting up to 60 s" in caplog.text
                assert not env.step(zero)[4]["server_lost"].any()
            finally:
                env.close()
            # One that does not come back: a clear error once the (short) grace has passed.
            env = ECMSimVectorEnv(2, endpoint=router, grace_s=1, **opts)
            try:
                env.reset()
                started[-1].stop()
                assert env.step(zero)[4]["server_lost"].all()
                t = time.monotonic()
                with pytest.raises(NoServerError, match=r"within 1 s"):
                    env.step(zero)
                assert 1 <= time.monotonic() - t < 20
            finally:
                env.close()
        finally:
            for s in started:
                s.stop()
