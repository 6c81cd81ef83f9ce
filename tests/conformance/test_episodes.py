"""§3.1–3.3 and §5 create/reset/step: the reply's shape, the action maths, the reward, seeding
(reproduced from the document's functions), evaluation starts, autoreset modes, depth encodings."""

import numpy as np
import pytest

from spec import array, episode_seed, matrix, motion, pose_distance, scene_index, tensor

W, H = 24, 16


def step(wire, gid, actions):
    return wire.call("step", {"group": gid, "actions": tensor(np.asarray(actions, np.float32))})


def check_reply(r, n, depth="float32"):
    """Every field of a StepReply with the dtype and shape of the table in §5 step."""
    rgb = array(r["obs"]["rgb"])
    assert rgb.dtype == np.uint8 and rgb.shape == (n, H, W, 3)
    if depth == "none":
        assert r["obs"].get("depth") is None
    else:
        d = array(r["obs"]["depth"])
        assert d.dtype == np.dtype(depth) and d.shape == (n, H, W)
    want = {
        "reward": ("float32", (n,)),
        "terminated": ("bool", (n,)),
        "truncated": ("bool", (n,)),
    }
    info = {
        "success": ("bool", (n,)),
        "position_error_mm": ("float32", (n,)),
        "rotation_error_deg": ("float32", (n,)),
        "steps": ("int32", (n,)),
        "clipped": ("bool", (n,)),
        "out_of_scene": ("uint8", (n,)),
        "scene": ("uint32", (n,)),
        "pose": ("float64", (n, 7)),
        "reset": ("bool", (n,)),
    }
    for k, (dt, shape) in want.items():
        a = array(r[k])
        assert a.dtype == np.dtype(dt) and a.shape == shape, k
    for k, (dt, shape) in info.items():
        a = array(r["info"][k])
        assert a.dtype == np.dtype(dt) and a.shape == shape, k
    assert set(r["timing"]) >= {"render_ms", "total_ms"}
    return r


def test_create_reply(wire, split, info):
    g = wire.create(num_envs=3, split=split, width=W, height=H, seed=5, autoreset="same_step")
    assert g["num_envs"] == 3 and (g["width"], g["height"]) == (W, H)
    assert g["scenes"] == info["splits"][split]
    assert g["depth"] == "float32" and g["autoreset"] == "same_step"
    assert len(g["intrinsics"]) == len(g["scenes"])
    for k in g["intrinsics"]:
        assert k["fx"] > 0 and k["fy"] > 0 and 0 <= k["cx"] <= W and 0 <= k["cy"] <= H
    assert g["episode"] == info["episode"]
    check_reply(wire.call("reset", {"group": g["group"]}), 3)
    wire.call("close", {"group": g["group"]})


def test_the_action_moves_the_camera_in_its_own_frame_and_clips(wire, split, info):
    g = wire.create(num_envs=4, split=split, width=W, height=H, seed=21, max_steps=1024)
    r0 = wire.call("reset", {"group": g["group"]})
    poses = array(r0["info"]["pose"])
    actions = np.array(
        [
            [0.5, 0.0, -1.0, 0.0, 0.25, 0.0],
            [0.0, 0.0, 0.0, 1.0, -0.5, 0.3],
            [2.0, -3.0, 0.0, 0.0, 0.0, 7.0],  # clipped to [1, -1, 0, 0, 0, 1]
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ]
    )
    r1 = check_reply(step(wire, g["group"], actions), 4)
    a = info["action"]
    for i in range(4):
        want = matrix(poses[i]) @ motion(actions[i], a["translation_mm"], a["rotation_deg"])
        dt, dr = pose_distance(want, matrix(array(r1["info"]["pose"])[i]))
        assert dt < 1e-6 and dr < 1e-6, (i, dt, dr)
    assert array(r1["info"]["clipped"]).tolist() == [False, False, True, False]
    assert array(r1["info"]["steps"]).tolist() == [1, 1, 1, 1]
    wire.call("close", {"group": g["group"]})


def test_reward_is_the_documented_progress(wire, split, info):
    g = wire.create(num_envs=8, split=split, width=W, height=H, seed=2, max_steps=1024)
    r = wire.call("reset", {"group": g["group"]})
    e = g["episode"]
    rng = np.random.default_rng(0)

    def err(reply):
        i = reply["info"]
        return array(i["position_error_mm"]) / e["success_mm"] + array(i["rotation_error_deg"]) / e["success_deg"]

    assert np.all(array(r["reward"]) == 0), "0 on a reset"
    for _ in range(3):
        before = err(r)
        r = step(wire, g["group"], rng.uniform(-1, 1, (8, 6)))
        after = err(r)
        success = array(r["info"]["success"]).astype(float)
        out = (array(r["info"]["out_of_scene"]) > 0).astype(float)
        fresh = array(r["info"]["reset"])
        want = (before - after) + 10 * success - 10 * out
        got = array(r["reward"])
        np.testing.assert_allclose(got[~fresh], want[~fresh], atol=2e-3)
        assert np.all(got[fresh] == 0)
        assert np.all(array(r["terminated"]) >= array(r["info"]["success"])), "success implies terminated"
    wire.call("close", {"group": g["group"]})


def test_seeding_draws_the_documented_scenes_and_repeats(wire, split):
    n, seed = 6, 1234567
    g = wire.create(num_envs=n, split=split, width=W, height=H, seed=seed, max_steps=1)
    scenes = len(g["scenes"])
    r = wire.call("reset", {"group": g["group"]})
    want = [scene_index(episode_seed(seed, i, 0), scenes) for i in range(n)]
    assert array(r["info"]["scene"]).tolist() == want
    first = array(r["info"]["pose"]).copy()
    zero = np.zeros((n, 6))
    assert array(step(wire, g["group"], zero)["truncated"]).all()  # max_steps 1
    r = step(wire, g["group"], zero)  # next_step: the envs start episode 1 instead of moving
    assert array(r["info"]["reset"]).all()
    assert array(r["info"]["scene"]).tolist() == [scene_index(episode_seed(seed, i, 1), scenes) for i in range(n)]
    # reset with the same seed restarts the counters: the same first episodes again.
    r = wire.call("reset", {"group": g["group"], "seed": seed})
    assert np.array_equal(array(r["info"]["pose"]), first)
    # Another group with that seed meets the same episodes, whatever else runs.
    h = wire.create(num_envs=n, split=split, width=W, height=H, seed=seed)
    assert np.array_equal(array(wire.call("reset", {"group": h["group"]})["info"]["pose"]), first)
    other = wire.create(num_envs=n, split=split, width=W, height=H, seed=seed + 1)
    assert not np.array_equal(array(wire.call("reset", {"group": other["group"]})["info"]["pose"]), first)
    for x in (g, h, other):
        wire.call("close", {"group": x["group"]})


def test_evaluation_starts_depend_only_on_seed_scene_and_episode(wire, split, info):
    names = info["splits"][split]
    a, b = names[0], names[-1]
    g = wire.create(num_envs=2, split=split, width=W, height=H, seed=9)
    h = wire.create(num_envs=3, split=split, width=W, height=H, seed=4)
    p = array(wire.call("reset", {"group": g["group"], "scenes": [a, b], "episodes": [3, 5]})["info"]["pose"])
    q = array(
        wire.call("reset", {"group": h["group"], "scenes": [b, b, a], "episodes": [5, 6, 3], "seed": 9})["info"]["pose"]
    )
    assert np.array_equal(p[0], q[2]) and np.array_equal(p[1], q[0])
    assert not np.array_equal(q[0], q[1]), "another episode starts elsewhere"
    for x in (g, h):
        wire.call("close", {"group": x["group"]})


@pytest.mark.parametrize("mode", ["next_step", "same_step", "disabled"])
def test_autoreset_modes(wire, split, mode):
    n = 2
    g = wire.create(num_envs=n, split=split, width=W, height=H, seed=8, max_steps=1, autoreset=mode)
    gid, zero = g["group"], np.zeros((n, 6))
    wire.call("reset", {"group": gid})
    r = check_reply(step(wire, gid, zero), n)
    ended = array(r["terminated"]) | array(r["truncated"])
    assert ended.all()
    if mode == "next_step":
        assert r.get("final_envs") is None
        r = step(wire, gid, np.ones((n, 6)))  # ignored: the envs start anew
        assert array(r["info"]["reset"]).all() and np.all(array(r["reward"]) == 0)
        assert not (array(r["terminated"]) | array(r["truncated"])).any()
        assert array(r["info"]["steps"]).tolist() == [0] * n
    elif mode == "same_step":
        assert array(r["final_envs"]).tolist() == list(range(n))
        assert array(r["final_obs"]["rgb"]).shape == (n, H, W, 3)
        assert array(r["info"]["reset"]).all()
        # reset_info: the new episodes' first state, as a reset of a twin group reports it.
        starts = r["reset_info"]
        assert array(starts["pose"]).shape == (n, 7) and array(starts["scene"]).shape == (n,)
        twin = wire.create(num_envs=n, split=split, width=W, height=H, seed=8, max_steps=1, autoreset="disabled")
        wire.call("reset", {"group": twin["group"]})
        step(wire, twin["group"], zero)
        t = wire.call("reset", {"group": twin["group"]} | {"mask": [True] * n})
        for key in ("success", "position_error_mm", "rotation_error_deg", "pose", "scene"):
            assert np.array_equal(array(starts[key]), array(t["info"][key])), key
        wire.call("close", {"group": twin["group"]})
        # From then on the restarted envs' state is their new episode's: a reset that leaves
        # every env alone (an all-false mask) reports it.
        now = wire.call("reset", {"group": gid, "mask": [False] * n})
        for key in ("success", "position_error_mm", "rotation_error_deg", "pose", "scene"):
            assert np.array_equal(array(starts[key]), array(now["info"][key])), key
        assert array(now["info"]["steps"]).tolist() == [0] * n and not array(now["terminated"]).any()
    else:
        assert wire.error("step", {"group": gid, "actions": tensor(zero.astype(np.float32))}).code == "needs_reset"
        wire.call("reset", {"group": gid, "mask": [True, False]})
        assert wire.error("step", {"group": gid, "actions": tensor(zero.astype(np.float32))}).code == "needs_reset"
        r = wire.call("reset", {"group": gid, "mask": [False, True]})
        assert array(r["info"]["reset"]).tolist() == [False, True]
        step(wire, gid, zero)
    wire.call("close", {"group": gid})


def test_a_mask_of_all_false_changes_nothing(wire, split):
    g = wire.create(num_envs=3, split=split, width=W, height=H, seed=6, max_steps=1024)
    wire.call("reset", {"group": g["group"]})
    r = step(wire, g["group"], np.full((3, 6), 0.2))
    s = wire.call("reset", {"group": g["group"], "mask": [False] * 3})
    assert np.array_equal(array(s["info"]["pose"]), array(r["info"]["pose"]))
    assert np.array_equal(array(s["info"]["steps"]), array(r["info"]["steps"]))
    assert not array(s["info"]["reset"]).any() and np.all(array(s["reward"]) == 0)
    wire.call("close", {"group": g["group"]})


def test_depth_encodings_agree(wire, split):
    reps = {}
    for depth in ("float32", "uint16", "none"):
        g = wire.create(num_envs=2, split=split, width=W, height=H, seed=13, depth=depth)
        assert g["depth"] == depth
        reps[depth] = (check_reply(wire.call("reset", {"group": g["group"]}), 2, depth), g)
        wire.call("close", {"group": g["group"]})
    f = array(reps["float32"][0]["obs"]["depth"])
    scale = reps["uint16"][1]["depth_u16_scale_mm"]
    u = array(reps["uint16"][0]["obs"]["depth"]).astype(np.float64) * scale
    assert np.array_equal(f == 0, u == 0), "0 means no point in both encodings"
    assert np.max(np.abs(u - f)) <= scale / 2 + 1e-6, "uint16 is depth in units of depth_u16_scale_mm"
    for r in reps.values():
        assert np.array_equal(array(r[0]["obs"]["rgb"]), array(reps["float32"][0]["obs"]["rgb"]))


def test_env_offset_splits_a_vector_env_over_groups_with_the_same_episodes(wire, split):
    seed, n = 77, 5
    whole = wire.create(num_envs=n, split=split, width=W, height=H, seed=seed)
    assert whole["env_offset"] == 0
    parts = [
        wire.create(num_envs=2, split=split, width=W, height=H, seed=seed, env_offset=0),
        wire.create(num_envs=3, split=split, width=W, height=H, seed=seed, env_offset=2),
    ]
    assert [p["env_offset"] for p in parts] == [0, 2]
    r = wire.call("reset", {"group": whole["group"]})
    pieces = [wire.call("reset", {"group": p["group"]}) for p in parts]
    for field in ("pose", "scene"):
        joined = np.concatenate([array(p["info"][field]) for p in pieces])
        assert np.array_equal(joined, array(r["info"][field])), field
    scenes = len(whole["scenes"])
    assert array(pieces[1]["info"]["scene"]).tolist() == [
        scene_index(episode_seed(seed, 2 + i, 0), scenes) for i in range(3)
    ]
    for g in (whole, *parts):
        wire.call("close", {"group": g["group"]})
