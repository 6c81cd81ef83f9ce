"""§5 expert, demos and close; §3.4 liveliness: a vanished client's groups are freed."""

import time

import msgpack
import numpy as np

from spec import Wire, array, matrix, motion, pose_distance, tensor


def test_the_expert_reaches_the_goal_from_every_start(wire, split):
    n = 8
    g = wire.create(num_envs=n, split=split, width=16, height=16, seed=17)
    gid = g["group"]
    wire.call("reset", {"group": gid})
    outcome = np.zeros(n, np.int8)  # each env's first episode: 1 success, -1 failure, 0 running
    for _ in range(g["episode"]["max_steps"]):
        a = array(wire.call("expert", {"group": gid})["actions"])
        assert a.dtype == np.float32 and a.shape == (n, 6) and np.all(np.abs(a) <= 1)
        r = wire.call("step", {"group": gid, "actions": tensor(a)})
        ended = (array(r["terminated"]) | array(r["truncated"])) & (outcome == 0)
        outcome[ended] = np.where(array(r["info"]["success"])[ended], 1, -1)
    assert outcome.tolist() == [1] * n
    wire.call("close", {"group": gid})


def test_demos_are_numbered_scene_major_and_follow_the_action_maths(wire, split, info):
    rate = 2
    scenes = info["splits"][split]
    page = wire.call(
        "demos", {"split": split, "rate": rate, "seed": 0, "start": 0, "count": rate + 2, "observations": True,
                  "width": 16, "height": 16, "depth": "float32"}
    )  # fmt: skip
    assert page["total"] == len(scenes) * (rate + 1) and page["start"] == 0
    demos = page["demos"]
    assert [(d["scene"], d["path"]) for d in demos[: rate + 1]] == [(scenes[0], k) for k in range(rate + 1)]
    a = info["action"]
    frames = 0
    for d in demos:
        poses, actions = array(d["poses"]), array(d["actions"])
        assert poses.shape == (len(actions) + 1, 7) and actions.shape[1:] == (6,)
        for t, act in enumerate(actions):
            want = matrix(poses[t]) @ motion(act, a["translation_mm"], a["rotation_deg"])
            dt, dr = pose_distance(want, matrix(poses[t + 1]))
            assert dt < 1e-3 and dr < 1e-3, (d["scene"], d["path"], t, dt, dr)
        frames += len(poses)
    assert array(page["obs"]["rgb"]).shape == (frames, 16, 16, 3)
    assert array(page["obs"]["depth"]).shape == (frames, 16, 16)
    past = wire.call("demos", {"split": split, "rate": rate, "seed": 0, "start": page["total"], "count": 1,
                               "observations": False})  # fmt: skip
    assert past["demos"] == []


def test_close_frees_the_group(wire, split):
    g = wire.create(num_envs=2, split=split, width=16, height=16)
    assert wire.call("close", {"group": g["group"]}) == {"group": g["group"]}
    assert wire.error("reset", {"group": g["group"]}).code == "unknown_group"
    assert wire.error("close", {"group": g["group"]}).code == "unknown_group"


def test_a_vanished_clients_groups_are_freed(endpoint, namespace, wire, split):
    gone = Wire(endpoint, namespace)
    g = gone.create(num_envs=2, split=split, width=16, height=16)
    gone.call("reset", {"group": g["group"]})
    gone.close()  # the liveliness token goes with the session
    deadline = time.monotonic() + 15
    while True:
        kind, _ = wire.raw(wire.key("reset"), msgpack.packb({"group": g["group"]}))
        if kind == "err":
            assert wire.error("reset", {"group": g["group"]}).code == "unknown_group"
            break
        assert time.monotonic() < deadline, "the vanished client's group is still there after 15 s"
        time.sleep(0.2)


def test_a_group_is_used_by_whoever_holds_its_id(endpoint, namespace, wire, split):
    # Ids are capabilities (§3.4): another session may step a live client's group.
    g = wire.create(num_envs=1, split=split, width=16, height=16)
    other = Wire(endpoint, namespace)
    try:
        r = other.call("reset", {"group": g["group"]})
        assert array(r["info"]["reset"]).tolist() == [True]
    finally:
        other.close()
    wire.call("close", {"group": g["group"]})
