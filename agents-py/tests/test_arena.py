"""The observation arena from Python (PROTOCOL.md §3.8): a group's frames through shared memory
equal its replies' own, in the client, the VectorEnv and the TorchRL env; an arena the server
refuses falls back to replies; no file is left in /dev/shm."""

from __future__ import annotations

import glob

import numpy as np
import pytest
import torch

from ecmsim_agents import ECMSimVectorEnv, ServerError, arena
from ecmsim_agents.torchrl_env import ECMSimTorchEnv

pytestmark = pytest.mark.skipif(not arena.available(), reason="no writable /dev/shm here")


def arenas() -> set[str]:
    return set(glob.glob(str(arena.ARENA_DIR / "ecmsim-arena-*")))


@pytest.mark.parametrize("depth", ["float32", "uint16"])
def test_a_groups_frames_through_its_arena_equal_its_replies(client, depth):
    before = arenas()
    opts = dict(split="train", width=24, height=16, depth=depth, seed=3, autoreset="same_step")
    with client.create_group(4, arena=True, **opts) as a, client.create_group(4, **opts) as b:
        assert a.arena is not None and b.arena is None
        assert arenas() == before, "the arena's file is removed once the server has mapped it"
        ra, rb = a.reset(), b.reset()
        rng = np.random.default_rng(1)
        for _ in range(4):
            np.testing.assert_array_equal(ra.rgb, rb.rgb)
            np.testing.assert_array_equal(ra.depth, rb.depth)
            assert ra.depth.dtype == rb.depth.dtype and not ra.rgb.flags.writeable
            act = rng.uniform(-1, 1, (4, 6)).astype(np.float32)
            ra, rb = a.step(act), b.step(act)
            np.testing.assert_array_equal(ra.info["pose"], rb.info["pose"])


def test_an_arena_the_server_refuses_falls_back_to_replies(client, monkeypatch):
    before = arenas()
    real = arena.Arena.__init__

    def one_byte_short(self, num_envs, width, height, depth):
        real(self, num_envs, width, height, depth)
        self._map.resize(2 * self.slot_bytes - 1)  # the file too: ftruncate under the map

    monkeypatch.setattr(arena.Arena, "__init__", one_byte_short)
    with client.create_group(2, arena=True, split="train", width=16, height=16) as g:
        assert g.arena is None
        r = g.reset()
        assert r.rgb.shape == (2, 16, 16, 3) and r.rgb.any()
    assert arenas() == before


def test_the_vector_and_torchrl_envs_use_the_arena_with_the_same_frames(server):
    kw = dict(endpoint=server.endpoint, width=24, height=16, seed=5)
    with_arena, without = ECMSimVectorEnv(3, **kw), ECMSimVectorEnv(3, arena=False, **kw)
    try:
        assert with_arena.group.arena is not None and without.group.arena is None
        (oa, _), (ob, _) = with_arena.reset(seed=5), without.reset(seed=5)
        for _ in range(3):
            for k in ob:
                np.testing.assert_array_equal(oa[k], ob[k])
            act = with_arena.action_space.sample()
            oa, *_ = with_arena.step(act)
            ob, *_ = without.step(act)
    finally:
        with_arena.close()
        without.close()
    ta, tb = ECMSimTorchEnv(3, **kw), ECMSimTorchEnv(3, arena=False, **kw)
    try:
        assert ta.group.arena is not None
        torch.manual_seed(0)
        ra = ta.rollout(6, break_when_any_done=False)
        torch.manual_seed(0)
        rb = tb.rollout(6, break_when_any_done=False)
        # Each step's frames are the env's own copies: a rollout of 6 steps outlives the 2 slots.
        assert torch.equal(ra["rgb"], rb["rgb"]) and torch.equal(ra["next", "depth"], rb["next", "depth"])
    finally:
        ta.close()
        tb.close()


def test_a_refused_create_leaves_no_arena_behind(client):
    before = arenas()
    with pytest.raises(ServerError) as e:
        client.create_group(2, arena=True, split="no-such-split", width=16, height=16)
    assert e.value.code == "unknown_split"
    assert arenas() == before
