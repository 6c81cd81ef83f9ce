"""GroupPool and the pooled vector env: two real servers behind a real router on loopback."""

import contextlib
import subprocess
import threading
import time

import numpy as np
import pytest

from ecmsim_agents import ECMSimError, ECMSimVectorEnv, NoServerError, ServerError, discover
from ecmsim_agents.pool import GroupPool, PoolError, allocate
from ecmsim_agents.server import ServerProcess, find_ecmsim, free_port


@pytest.fixture(scope="module")
def router():
    ep = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([str(find_ecmsim()), "router", "--listen", ep], stderr=subprocess.DEVNULL)
    yield ep
    proc.terminate()
    proc.wait(10)


def wait_for(router, n, timeout=30.0):
    deadline = time.monotonic() + timeout
    while len(found := discover(router, timeout=2.0)) != n:
        assert time.monotonic() < deadline, found
        time.sleep(0.2)
    return found


@pytest.fixture(scope="module")
def two_servers(scene_set, router):
    args = ("--connect", router, "--renderer", "cpu", "--max-envs-total", "12")
    with (
        ServerProcess(scene_set, args=(*args, "--namespace", "p1")) as a,
        ServerProcess(scene_set, args=(*args, "--namespace", "p2")) as b,
    ):
        wait_for(router, 2)
        yield a, b


def test_allocate_follows_capacity():
    assert allocate(6, [4096, 4096]) == [3, 3]
    assert allocate(7, [30, 10]) == [5, 2]
    assert allocate(5, [1, 100]) == [0, 5]
    assert sum(allocate(13, [7, 5, 3])) == 13
    with pytest.raises(PoolError, match=r"10 envs asked for; the servers can host \[4, 5\]"):
        allocate(10, [4, 5])


def test_a_pool_meets_the_same_episodes_as_one_server(two_servers, router):
    one, _ = two_servers
    opts = dict(width=24, height=16, seed=5, autoreset="same_step", max_steps=3)
    with GroupPool(router, 8, split="train", **opts) as pool:
        assert pool.sizes == [4, 4] and [s["namespace"] for s in pool.servers] == ["p1", "p2"]
        from ecmsim_agents import Client

        with Client(one.endpoint, namespace="p1") as c, c.create_group(8, split="train", **opts) as g:
            rng = np.random.default_rng(0)
            for r, s in [(pool.reset(), g.reset())] + [
                (pool.step(a), g.step(a)) for a in rng.uniform(-1, 1, (5, 8, 6)).astype(np.float32)
            ]:
                assert np.array_equal(r.info["pose"], s.info["pose"])
                assert np.array_equal(r.rgb, s.rgb) and np.array_equal(r.reward, s.reward)
                assert (r.final_envs is None) == (s.final_envs is None)
                if r.final_envs is not None:
                    assert np.array_equal(r.final_envs, s.final_envs) and np.array_equal(r.final_rgb, s.final_rgb)
            assert np.array_equal(pool.expert(), g.expert())
            # Partial resets with named scenes and evaluation episodes, split across the servers.
            mask = np.array([True, False, False, True, True, False, True, False])
            names = [pool.scenes[0]] * 4
            r = pool.reset(mask=mask, scenes=names, episodes=[0, 1, 2, 3])
            s = g.reset(mask=mask, scenes=names, episodes=[0, 1, 2, 3])
            assert np.array_equal(r.info["pose"], s.info["pose"])


def test_the_pooled_vector_env(two_servers, router):
    env = ECMSimVectorEnv(6, endpoint=router, width=24, height=16, seed=3, pool=True)
    try:
        obs, _ = env.reset()
        assert obs["rgb"].shape == (6, 16, 24, 3)
        obs, reward, term, trunc, info = env.step(env.expert_actions())
        assert reward.shape == (6,) and info["pose"].shape == (6, 7)
        # Split phase over the pool: the step runs while the caller goes on.
        env.step_async(env.expert_actions())
        obs, reward, term, trunc, info = env.step_wait()
        assert obs["rgb"].shape == (6, 16, 24, 3) and info["server_lost"].shape == (6,)
        with pytest.raises(ECMSimError, match="no step in flight"):
            env.step_wait()
    finally:
        env.close()


def test_bad_pools_are_clear_errors(two_servers, router, tmp_path):
    with pytest.raises(PoolError, match=r"30 envs asked for; the servers can host \[12, 12\]"):
        GroupPool(router, 30, split="train", width=16, height=16)
    with pytest.raises(Exception, match="hosts split 'nope'"):
        GroupPool(router, 2, split="nope")
    # A server with other scenes under the same split name is refused, the digests named.
    other = tmp_path / "other"
    subprocess.run(
        [str(find_ecmsim()), "scenes", "generate", "--count", "3", "--test", "1", "--seed", "99", "--out", str(other)],
        check=True,
        capture_output=True,
    )
    with ServerProcess(other, args=("--connect", router, "--namespace", "p3", "--renderer", "cpu")):
        wait_for(router, 3)
        with pytest.raises(PoolError, match="differs .digests .*p3/"):
            GroupPool(router, 2, split="train")
    wait_for(router, 2)


def test_illc_train_over_a_router_rolls_out_on_every_server(two_servers, router, tmp_path):
    # The CLI finds both servers and spreads the rollouts (held-out scenes: named scenes, not a split).
    import os
    import sys

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "ecmsim_agents.illc.cli", "train", "--algo", "illc", "--preset", "tiny",
           "--server", router, "--out", str(out), "--set", "val.episodes=1"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "TQDM_DISABLE": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    assert "2 servers host the training scenes" in r.stderr
    assert "rollouts over 2 servers: [2, 2] envs" in r.stderr
    assert (out / "policy.pt").exists()


def _start_router(ep: str) -> subprocess.Popen:
    return subprocess.Popen([str(find_ecmsim()), "router", "--listen", ep], stderr=subprocess.DEVNULL)


def _wait_namespaces(router, names, timeout=30.0):
    deadline = time.monotonic() + timeout
    while set(names) - {s["namespace"] for s in discover(router, timeout=2.0)}:
        assert time.monotonic() < deadline, f"{names} not all behind {router}"
        time.sleep(0.2)


@contextlib.contextmanager
def _router_with(scene_set, *namespaces):
    """A router of the test's own with a server per namespace behind it, all discovered (these
    tests kill them): ``(router, servers by namespace, start)``; ``start(ns)`` adds one more.
    Everything started is stopped afterwards."""
    router = f"tcp/127.0.0.1:{free_port()}"
    proc = _start_router(router)
    args = ("--connect", router, "--renderer", "cpu", "--max-envs-total", "8")
    started: list[ServerProcess] = []

    def start(ns: str) -> ServerProcess:
        started.append(ServerProcess(scene_set, args=(*args, "--namespace", ns)))
        return started[-1]

    try:
        servers = {ns: start(ns) for ns in namespaces}
        _wait_namespaces(router, namespaces)
        yield router, servers, start
    finally:
        for server in started:
            server.stop()
        proc.terminate()
        proc.wait(10)


@pytest.mark.parametrize("mode", ["next_step", "same_step", "disabled"])
def test_failover_when_a_server_dies(scene_set, mode):
    with _router_with(scene_set, f"k-{mode}", f"d-{mode}") as (router, servers, _):
        keep, doomed = servers[f"k-{mode}"], servers[f"d-{mode}"]
        pool = GroupPool(router, 4, split="train", width=16, height=16, seed=1, autoreset=mode, max_steps=64)
        with pool:
            assert pool.sizes == [2, 2]
            gone = next(k for k, s in enumerate(pool.servers) if s["namespace"] == f"d-{mode}")
            lost = np.zeros(4, bool)
            lost[pool._starts[gone] : pool._starts[gone + 1]] = True
            pool.reset()
            zero = np.zeros((4, 6), np.float32)
            assert not pool.step(zero).info["server_lost"].any()
            doomed.stop()
            r = pool.step(zero)  # the dead server's episodes end here
            assert np.array_equal(r.info["server_lost"], lost) and np.array_equal(r.truncated, lost)
            assert pool.lost_servers and pool.lost_servers[0].startswith(f"d-{mode}/")
            if mode == "same_step":
                assert np.array_equal(r.final_envs, np.flatnonzero(lost)) and r.info["reset"][lost].all()
            elif mode == "next_step":
                r = pool.step(zero)  # the boundary: new episodes on the surviving server
                assert r.info["reset"][lost].all() and not r.info["server_lost"].any()
            else:
                with pytest.raises(ServerError, match="needs_reset"):
                    pool.step(zero)
                r = pool.reset(mask=lost)
                assert r.info["reset"][lost].all()
            assert all(s["namespace"] == f"k-{mode}" for s in pool.servers)
            assert not pool.step(zero).info["server_lost"].any()
            # The last server goes: the episodes end, then a clear error, no hang.
            keep.stop()
            t = time.monotonic()
            if mode == "same_step":  # the ending step restarts at once: there is nowhere to go
                with pytest.raises(NoServerError, match="no live server"):
                    pool.step(zero)
            else:
                assert pool.step(zero).info["server_lost"].all()
                with pytest.raises(NoServerError, match="no live server"):
                    pool.step(zero) if mode == "next_step" else pool.reset()
            assert time.monotonic() - t < 60


def test_a_server_lost_during_a_partial_reset_ends_its_episodes_at_the_next_step(scene_set):
    # TorchRL resets only the envs that ended, and the pool asks every server. A server that dies
    # just before such a reset is found gone there. A reset's reply ends no episode, so the next
    # step must end them (truncated, server_lost), not refuse with needs_reset.
    with _router_with(scene_set, "pk", "pd") as (router, servers, _):
        doomed = servers["pd"]
        opts = dict(width=16, height=16, seed=2, autoreset="disabled", max_steps=64)
        with GroupPool(router, 4, split="train", **opts) as pool:
            gone = next(k for k, s in enumerate(pool.servers) if s["namespace"] == "pd")
            lost = np.zeros(4, bool)
            lost[pool._starts[gone] : pool._starts[gone + 1]] = True
            pool.reset()
            zero = np.zeros((4, 6), np.float32)
            pool.step(zero)
            doomed.stop()
            pool.reset(mask=~lost)  # only the surviving server's envs start again
            r = pool.step(zero)
            assert np.array_equal(r.info["server_lost"], lost) and np.array_equal(r.truncated, lost)
            assert len(pool.lost_servers) == 1
            r = pool.reset(mask=lost)  # their boundary: new episodes on the surviving server
            assert r.info["reset"][lost].all() and all(s["namespace"] == "pk" for s in pool.servers)
            assert not pool.step(zero).info["server_lost"].any()


def test_a_restarted_server_gets_its_envs_back(scene_set):
    lines: list[str] = []
    with _router_with(scene_set, "rk", "rd") as (router, servers, start):
        doomed = servers["rd"]
        opts = dict(width=16, height=16, seed=2, autoreset="next_step", max_steps=1024)
        with GroupPool(router, 4, split="train", rebalance_every=0.2, log=lines.append, **opts) as pool:
            gone = next(k for k, s in enumerate(pool.servers) if s["namespace"] == "rd")
            slot = slice(pool._starts[gone], pool._starts[gone + 1])
            pool.reset()
            zero = np.zeros((4, 6), np.float32)
            doomed.stop()
            assert pool.step(zero).info["server_lost"][slot].all()
            assert pool.step(zero).info["reset"][slot].all()  # doubled up on the survivor
            assert [s["namespace"] for s in pool.servers] == ["rk", "rk"]
            start("rd")  # the same namespace comes back
            deadline = time.monotonic() + 30
            while not pool.moves:
                assert time.monotonic() < deadline, "the restarted server was never used again"
                r = pool.step(zero)
            # The move ends the slot's episodes as truncated, flagged; the others go on.
            others = np.ones(4, bool)
            others[slot] = False
            assert r.info["moved"][slot].all() and r.truncated[slot].all()
            assert not r.info["moved"][others].any() and not r.truncated[others].any()
            r = pool.step(zero)  # next_step: new episodes, on the server that came back
            assert r.info["reset"][slot].all() and not r.info["moved"].any()
            assert sorted(s["namespace"] for s in pool.servers) == ["rd", "rk"]
            assert any("moving envs" in line and "rk/" in line and "rd/" in line for line in lines), lines


def test_a_lone_server_is_waited_for_within_the_grace(scene_set):
    router = f"tcp/127.0.0.1:{free_port()}"
    proc = _start_router(router)
    args = ("--connect", router, "--renderer", "cpu", "--namespace", "lone")
    first = ServerProcess(scene_set, args=args)
    again = None
    lines: list[str] = []
    try:
        _wait_namespaces(router, ["lone"])
        opts = dict(width=16, height=16, seed=4, autoreset="disabled", max_steps=64)
        with GroupPool(router, 2, split="train", grace=60, log=lines.append, **opts) as pool:
            pool.reset()
            old_id = pool.servers[0]["server_id"]
            zero = np.zeros((2, 6), np.float32)
            first.stop()
            assert pool.step(zero).info["server_lost"].all()
            # Restarted while the pool waits at the boundary: its scenes, a new server id.
            started: list[ServerProcess] = []
            restart = threading.Timer(1.5, lambda: started.append(ServerProcess(scene_set, args=args)))
            restart.start()
            r = pool.reset()
            restart.join()
            again = started[0]
            assert r.info["reset"].all() and not r.info["server_lost"].any()
            assert pool.servers[0]["namespace"] == "lone" and pool.servers[0]["server_id"] != old_id
            assert not pool.step(zero).info["server_lost"].any()
            assert any("waiting up to 60 s" in line for line in lines), lines
            # Gone for good: the wait ends with a clear error after the grace.
            pool._grace = 1.0
            again.stop()
            pool.step(zero)
            t = time.monotonic()
            with pytest.raises(NoServerError, match=r"within 1 s .*lost so far: lone/"):
                pool.reset()
            assert time.monotonic() - t < 20
    finally:
        for s in (first, again):
            if s is not None:
                s.stop()
        proc.terminate()
        proc.wait(10)


def test_a_router_restart_is_survived(scene_set):
    port = free_port()
    router = f"tcp/127.0.0.1:{port}"
    proc = _start_router(router)
    args = ("--connect", router, "--renderer", "cpu")
    a = ServerProcess(scene_set, args=(*args, "--namespace", "ra"))
    b = ServerProcess(scene_set, args=(*args, "--namespace", "rb"))
    try:
        _wait_namespaces(router, ["ra", "rb"])
        opts = dict(width=16, height=16, seed=6, autoreset="next_step", max_steps=1024)
        pool = GroupPool(router, 4, split="train", grace=60, timeout=5.0, rebalance_every=0.2, **opts)
        with pool:
            pool.reset()
            zero = np.zeros((4, 6), np.float32)
            proc.terminate()
            proc.wait(10)
            r = pool.step(zero)
            assert r.info["server_lost"].all() and r.truncated.all()
            proc = _start_router(router)  # the same port: sessions and servers reconnect
            r = pool.step(zero)  # waits for the servers behind the new router
            assert r.info["reset"].all() and not r.info["server_lost"].any()
            # The servers rejoin one at a time: envs that doubled up on the first go back to the
            # second once it is there (CI once saw ['rb', 'rb'] right after the restart).
            deadline = time.monotonic() + 30
            while sorted(s["namespace"] for s in pool.servers) != ["ra", "rb"]:
                assert time.monotonic() < deadline, [s["namespace"] for s in pool.servers]
                assert not pool.step(zero).info["server_lost"].any()
            assert not pool.step(zero).info["server_lost"].any()
    finally:
        a.stop()
        b.stop()
        proc.terminate()
        proc.wait(10)


def test_no_server_error_names_each_lost_server_once(scene_set):
    # Both slots end up on one server (the other died); when it dies too, both slots are lost
    # there, and the error names it once.
    with _router_with(scene_set, "ok", "od") as (router, servers, _):
        opts = dict(width=16, height=16, seed=1, autoreset="next_step", max_steps=64)
        with GroupPool(router, 4, split="train", **opts) as pool:
            pool.reset()
            zero = np.zeros((4, 6), np.float32)
            servers["od"].stop()
            pool.step(zero)  # od's episodes end
            pool.step(zero)  # and start again on ok
            assert [s["namespace"] for s in pool.servers] == ["ok", "ok"]
            servers["ok"].stop()
            assert pool.step(zero).info["server_lost"].all()
            with pytest.raises(NoServerError, match="lost so far: ") as raised:
                pool.step(zero)
    lost = str(raised.value).split("lost so far: ")[1].split(", ")
    assert [name.split("/")[0] for name in lost] == ["od", "ok"], raised.value
    assert len(pool.lost_servers) == 3  # the record keeps every loss, one per slot
