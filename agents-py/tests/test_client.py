import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ecmsim_agents import Client, ECMSimError, NoServerError, ServerError, TransportError
from ecmsim_agents.server import ServerProcess


def test_info_and_a_group_lifecycle(client):
    info = client.info()
    assert info["protocol_version"] == 1 and len(info["scenes"]) == 10
    assert info["splits"]["val"] == ["val-000", "val-001"]
    with client.create_group(3, split="train", width=40, height=32, seed=2) as g:
        assert (g.num_envs, g.width, g.height, len(g.scenes)) == (3, 40, 32, 6)
        r = g.reset()
        assert r.rgb.shape == (3, 32, 40, 3) and r.rgb.dtype == np.uint8
        assert r.depth.shape == (3, 32, 40) and r.depth.dtype == np.float32
        assert r.info["reset"].all() and r.info["pose"].shape == (3, 7)
        r = g.step(np.zeros((3, 6), np.float32))
        assert (r.info["steps"] == 1).all() and np.isfinite(r.reward).all()
        e = g.expert()
        assert e.shape == (3, 6) and np.abs(e).max() <= 1 + 1e-6
    assert client.info()["load"]["groups"] == 0, "the context manager closed the group"


def test_replies_over_shared_memory_and_over_the_socket_agree(server):
    # Large replies come through Zenoh's shared memory on the server's host (copied out of the
    # ZShm), and over the socket for a client without it (ZBytes.to_bytes): the same bytes.
    results = []
    for shm in (True, False):
        with Client(server.endpoint, timeout=20.0, shared_memory=shm) as c:
            with c.create_group(16, split="train", width=160, height=128, seed=5) as g:
                g.reset()
                results.append(g.step(np.full((16, 6), 0.25, np.float32)))
    a, b = results
    assert a.rgb.nbytes + a.depth.nbytes > 2_000_000, "a reply big enough to travel by shared memory"
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    assert np.array_equal(a.reward, b.reward) and np.array_equal(a.info["pose"], b.info["pose"])


def test_server_errors_carry_code_and_message(client):
    g = client.create_group(2, width=16, height=16)
    with pytest.raises(ServerError) as e:
        g.step(np.zeros((2, 6)))
    assert e.value.code == "needs_reset"
    g.reset()
    with pytest.raises(ServerError) as e:
        g.step(np.zeros((2, 5), np.float32))
    assert e.value.code == "bad_request" and "shape" in e.value.message
    bad = np.zeros((2, 6), np.float32)
    bad[1, 3] = np.nan
    with pytest.raises(ServerError) as e:
        g.step(bad)
    assert e.value.code == "non_finite_action"
    with pytest.raises(ServerError) as e:
        client.create_group(1, scenes=["no-such-scene"])
    assert e.value.code == "unknown_scene"
    with pytest.raises(ServerError) as e:
        client.create_group(1, split="nope")
    assert e.value.code == "unknown_split"
    g.close()
    with pytest.raises(ServerError) as e:
        client.call("step", {"group": g.id, "actions": {"dtype": "float32", "shape": [2, 6], "data": bytes(48)}})
    assert e.value.code == "unknown_group"
    with pytest.raises(ServerError) as e:
        client.call_raw("step", b"\xc1\xc1")
    assert e.value.code == "malformed"


def test_no_server_is_a_clear_error_not_a_hang():
    t = time.monotonic()
    with pytest.raises(ECMSimError):
        with Client("tcp/127.0.0.1:9", timeout=2.0) as c:
            c.ping()
    assert time.monotonic() - t < 15


def test_a_call_that_gave_up_leaves_no_work_running(scene_set, tmp_path):
    """The client's timeout travels as ``timeout_ms``: the server's one worker drops the page
    once the caller has given up, and is free for the next request long before the page would
    have been rendered."""
    log = tmp_path / "serve.log"
    with ServerProcess(scene_set, args=("--renderer", "cpu", "--workers", "1"), log=log) as s:
        with Client(s.endpoint, timeout=0.3) as c:
            with pytest.raises(TransportError):
                c.demos(split="train", rate=63, count=256, observations=True, width=160, height=128, depth="none")
        deadline = time.monotonic() + 20
        while "deadline_exceeded" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        text = log.read_text()
        assert "demos: deadline_exceeded: timeout_ms = 300" in text, text[-2000:]
        assert "frames rendered" in text
        with Client(s.endpoint, timeout=20.0) as c:
            assert c.ping()["server_id"]


def test_server_killed_mid_episode(scene_set):
    s = ServerProcess(scene_set, args=("--renderer", "cpu"))
    try:
        with Client(s.endpoint, timeout=3.0) as c:
            g = c.create_group(2, width=16, height=16)
            g.reset()
            g.step(np.zeros((2, 6), np.float32))
            s.process.send_signal(signal.SIGKILL)
            s.process.wait()
            t = time.monotonic()
            with pytest.raises((TransportError, NoServerError)):
                g.step(np.zeros((2, 6), np.float32))
            assert time.monotonic() - t < 10, "the call failed within its timeout"
    finally:
        s.stop()


CHILD = """
import sys, time
from ecmsim_agents import Client
c = Client(sys.argv[1])
g = c.create_group(2, width=16, height=16)
print("ready", flush=True)
time.sleep(600)
"""


def test_a_crashed_clients_groups_are_reclaimed(server, client):
    before = client.info()["load"]["groups"]
    child = subprocess.Popen([sys.executable, "-c", CHILD, server.endpoint], stdout=subprocess.PIPE, env=os.environ)
    assert child.stdout.readline().strip() == b"ready"
    assert client.info()["load"]["groups"] == before + 1
    child.kill()
    child.wait()
    deadline = time.monotonic() + 15
    while client.info()["load"]["groups"] != before:
        assert time.monotonic() < deadline, "the server did not reclaim the killed client's group"
        time.sleep(0.1)


def test_demos_over_the_protocol(client):
    p = client.demos(split="test", rate=2, seed=1, start=0, count=3, observations=True, width=16, height=16)
    assert p["total"] == 6 and len(p["demos"]) == 3
    states = sum(d["poses"].shape[0] for d in p["demos"])
    assert p["rgb"].shape == (states, 16, 16, 3)
    for d in p["demos"]:
        assert d["poses"].shape[0] == d["actions"].shape[0] + 1


def test_sessions_sharing_a_client_id_are_one_client(server):
    # PROTOCOL.md §1: a client_id's groups live while any session holds its liveliness token.
    import zenoh

    from ecmsim_agents.client import zenoh_config

    def groups(c):
        return c.info()["load"]["groups"]

    def wait_for(c, n):
        deadline = time.monotonic() + 10
        while groups(c) != n and time.monotonic() < deadline:
            time.sleep(0.1)
        return groups(c)

    with Client(server.endpoint) as watcher:
        a = Client(server.endpoint)
        g = a.create_group(1, split="test", width=16, height=16)
        g.reset(seed=0)
        other = zenoh.open(zenoh_config(server.endpoint, None, False))
        token = other.liveliness().declare_token(f"ecmsim/default/client/{a.id}")
        time.sleep(0.5)
        a.close()  # the creating session goes, the other session's token stays
        time.sleep(1.5)
        assert groups(watcher) == 1, "the group lives while a session holds the id's token"
        token.undeclare()
        other.close()
        assert wait_for(watcher, 0) == 0, "the last token gone frees the group"


def test_protocol_md_ten_line_client_runs_as_written(server):
    """PROTOCOL.md §7, run against a real server with only the endpoint changed."""
    spec = (Path(__file__).resolve().parents[2] / "protocol" / "PROTOCOL.md").read_text()
    section = spec.split("## 7. A client in ten lines (Python)", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    assert code.count("\n") <= 14, "the example stays short"
    scope: dict = {}
    exec(compile(code.replace("tcp/127.0.0.1:7447", server.endpoint), "PROTOCOL.md §7", "exec"), scope)
    r = scope["r"]
    assert len(r["reward"]["shape"]) == 1 and r["reward"]["shape"][0] == 4
    assert scope["obs"]["rgb"]["shape"][0] == 4
    scope["s"].close()


def test_discover_lists_the_servers_behind_a_router(scene_set):
    from ecmsim_agents import discover
    from ecmsim_agents.server import find_ecmsim, free_port

    router = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([str(find_ecmsim()), "router", "--listen", router], stderr=subprocess.DEVNULL)
    try:
        a = ServerProcess(scene_set, args=("--connect", router, "--namespace", "a", "--renderer", "cpu"))
        b = ServerProcess(scene_set, args=("--connect", router, "--namespace", "b", "--renderer", "cpu"))
        with a, b:
            deadline = time.monotonic() + 30
            while len(found := discover(router, timeout=2.0)) < 2:
                assert time.monotonic() < deadline, found
                time.sleep(0.2)
            assert [s["namespace"] for s in found] == ["a", "b"]
            assert found[0]["info"]["split_digests"] == found[1]["info"]["split_digests"]
            total = found[0]["info"]["limits"]["max_envs_total"]
            with Client(router, namespace="a") as c, c.create_group(4, split="train", width=16, height=16):
                assert discover(router)[0]["free_envs"] == total - 4
            b.stop()
            deadline = time.monotonic() + 15
            while [s["namespace"] for s in discover(router, timeout=2.0)] != ["a"]:
                assert time.monotonic() < deadline
                time.sleep(0.2)
    finally:
        proc.terminate()
        proc.wait(10)


def test_discover_an_unreachable_endpoint_is_a_clear_error():
    from ecmsim_agents import discover
    from ecmsim_agents.server import free_port

    t = time.monotonic()
    with pytest.raises(NoServerError, match="cannot reach"):
        discover(f"tcp/127.0.0.1:{free_port()}")
    assert time.monotonic() - t < 10


def test_split_phase_steps_and_the_ping_pong(server):
    from ecmsim_agents.pipeline import PingPong

    opts = dict(split="train", width=24, height=16, seed=9, autoreset="next_step", max_steps=8)
    with Client(server.endpoint) as c:
        with c.create_group(4, **opts) as g:
            g.reset()
            g.step_async(np.zeros((4, 6), np.float32))
            with pytest.raises(ECMSimError, match="in flight"):
                g.step_async(np.zeros((4, 6), np.float32))
            with pytest.raises(ECMSimError, match="reset while a step is in flight"):
                g.reset()
            assert g.step_wait().rgb.shape == (4, 16, 24, 3)
            with pytest.raises(ECMSimError, match="no step in flight"):
                g.step_wait()
        # Two halves in ping-pong meet the same episodes as the same halves in lock step.
        script = np.random.default_rng(0).uniform(-1, 1, (2, 6, 2, 6)).astype(np.float32)  # half, step, env
        poses = {}
        for pipelined in (True, False):
            with c.create_group(2, env_offset=0, **opts) as a, c.create_group(2, env_offset=2, **opts) as b:
                seen: dict[int, list] = {0: [], 1: []}
                if pipelined:
                    calls: list[int] = []

                    def policy(r, calls=calls):
                        # The ping-pong asks for A's actions, then B's, in turn.
                        calls.append(len(calls))
                        return script[calls[-1] % 2, calls[-1] // 2]

                    for h, r, _ in PingPong((a, b), policy).run(6):
                        seen[h].append(r.info["pose"].copy())
                    assert len(calls) == 12
                else:
                    a.reset()
                    b.reset()
                    for t in range(6):
                        seen[0].append(a.step(script[0, t]).info["pose"].copy())
                        seen[1].append(b.step(script[1, t]).info["pose"].copy())
                poses[pipelined] = seen
        for h in (0, 1):
            assert len(poses[True][h]) == 6
            assert all(np.array_equal(x, y) for x, y in zip(poses[True][h], poses[False][h], strict=True))
