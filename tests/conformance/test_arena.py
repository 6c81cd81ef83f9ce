"""§3.8 the observation arena: frames in shared memory equal the replies' own, slots alternate,
bad arenas are refused with `arena_unavailable` (or `bad_request` for a path of another form),
and a vanished client's arena is unmapped. Needs the server on this host (skipped when
`ECMSIM_ENDPOINT` names another, unless `ECMSIM_SAME_HOST=1`)."""

import glob
import mmap
import os
import secrets
import time

import numpy as np
import pytest

from spec import Wire, array, tensor

pytestmark = pytest.mark.skipif(
    bool(os.environ.get("ECMSIM_ENDPOINT")) and os.environ.get("ECMSIM_SAME_HOST") != "1",
    reason="the arena needs the server on this host",
)

N, W, H = 3, 16, 12
DEPTH_BYTES = {"float32": 4, "uint16": 2, "none": 0}


def slot_bytes(depth: str, n: int = N) -> int:
    return n * W * H * (3 + DEPTH_BYTES[depth])


def make_arena(size: int, allocate: bool = True) -> tuple[str, mmap.mmap]:
    path = f"/dev/shm/ecmsim-arena-{secrets.token_hex(16)}"
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        if allocate:
            os.posix_fallocate(fd, 0, size)
        else:
            os.ftruncate(fd, size)  # sparse: its pages come on first write
        return path, mmap.mmap(fd, size)
    finally:
        os.close(fd)


def frames(m: mmap.mmap, slot: int, depth: str) -> tuple[np.ndarray, np.ndarray | None]:
    base, rgb_bytes = slot * slot_bytes(depth), N * H * W * 3
    rgb = np.frombuffer(m, np.uint8, rgb_bytes, base).reshape(N, H, W, 3).copy()
    if depth == "none":
        return rgb, None
    dt = np.dtype("<f4" if depth == "float32" else "<u2")
    return rgb, np.frombuffer(m, dt, N * H * W, base + rgb_bytes).reshape(N, H, W).copy()


@pytest.mark.parametrize("depth", ["float32", "uint16", "none"])
def test_arena_frames_are_the_replies_frames(wire, split, depth):
    path, m = make_arena(2 * slot_bytes(depth))
    spec = dict(num_envs=N, split=split, width=W, height=H, depth=depth, seed=5, autoreset="same_step")
    with_arena = wire.create(**spec, arena=path)
    os.unlink(path)  # mapped on both sides: the file can go (§3.8, "Cleanup")
    plain = wire.create(**spec)
    assert with_arena["arena"] is True and plain["arena"] is False
    rng = np.random.default_rng(0)
    seen = []
    try:
        for t in range(5):
            if t == 0:
                a = wire.call("reset", {"group": with_arena["group"]})
                b = wire.call("reset", {"group": plain["group"]})
            else:
                act = tensor(rng.uniform(-1, 1, (N, 6)).astype(np.float32))
                a = wire.call("step", {"group": with_arena["group"], "actions": act})
                b = wire.call("step", {"group": plain["group"], "actions": act})
            assert a["arena_slot"] == t % 2, "slots alternate from 0"
            assert a["obs"].get("rgb") is None and a["obs"].get("depth") is None
            assert "arena_slot" not in b
            rgb, dep = frames(m, a["arena_slot"], depth)
            np.testing.assert_array_equal(rgb, array(b["obs"]["rgb"]))
            if depth == "none":
                assert b["obs"].get("depth") is None
            else:
                np.testing.assert_array_equal(dep, array(b["obs"]["depth"]))
            for k in b["info"]:
                np.testing.assert_array_equal(array(a["info"][k]), array(b["info"][k]))
            np.testing.assert_array_equal(array(a["reward"]), array(b["reward"]))
            # The reply before this one is still in the other slot (valid until the next reply).
            if seen:
                prev_rgb, _ = frames(m, 1 - a["arena_slot"], depth)
                np.testing.assert_array_equal(prev_rgb, seen[-1])
            seen.append(rgb)
    finally:
        wire.call("close", {"group": with_arena["group"]})
        wire.call("close", {"group": plain["group"]})
        m.close()


def test_bad_arenas_are_refused_and_change_nothing(wire, split, info):
    def refusal(arena, **extra):
        msg = {"client_id": wire.client_id, "num_envs": N, "split": split, "width": W, "height": H, "arena": arena}
        return wire.error("create", {**msg, **extra})

    envs = wire.call("info")["load"]["envs"]
    path, m = make_arena(2 * slot_bytes("float32") - 1)
    try:
        e = refusal(path)
        assert e.code == "arena_unavailable" and str(2 * slot_bytes("float32")) in e.message, e.message
        e = refusal(path, observation="state")
        assert e.code == "arena_unavailable" and "state" in e.message, e.message
        link = f"/dev/shm/ecmsim-arena-{secrets.token_hex(16)}"
        os.symlink(path, link)
        try:
            assert refusal(link).code == "arena_unavailable"
        finally:
            os.unlink(link)
    finally:
        os.unlink(path)
        m.close()
    sparse, m = make_arena(2 * slot_bytes("float32"), allocate=False)
    try:
        e = refusal(sparse)
        assert e.code == "arena_unavailable" and "allocate" in e.message, e.message
    finally:
        os.unlink(sparse)
        m.close()
    gone = refusal(path)  # the file has vanished (or lives on another host)
    assert gone.code == "arena_unavailable" and "another host" in gone.message, gone.message
    for other in ["/etc/passwd", "/tmp/ecmsim-arena-" + "0" * 32, "/dev/shm/ecmsim-arena-../../etc/passwd"]:
        assert refusal(other).code == "bad_request", other
    assert wire.call("info")["load"]["envs"] == envs


def mapped_anywhere(name: str) -> bool:
    for maps in glob.glob("/proc/[0-9]*/maps"):
        try:
            with open(maps) as f:
                if name in f.read():
                    return True
        except OSError:
            continue  # a process that ended, or one we may not read
    return False


def test_a_vanished_clients_arena_is_unmapped(endpoint, namespace, split):
    gone = Wire(endpoint, namespace)
    path, m = make_arena(2 * slot_bytes("float32"))
    g = gone.create(num_envs=N, split=split, width=W, height=H, arena=path)
    gone.call("reset", {"group": g["group"]})
    os.unlink(path)
    m.close()
    name = os.path.basename(path)
    assert mapped_anywhere(name), "the server does not map the arena"
    gone.close()  # the liveliness token goes with the session, and the group with it
    deadline = time.monotonic() + 15
    while mapped_anywhere(name):
        assert time.monotonic() < deadline, "the vanished client's arena is still mapped after 15 s"
        time.sleep(0.2)
