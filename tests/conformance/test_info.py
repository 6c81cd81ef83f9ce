"""§5 info and ping; §2 the encoding rules a server must accept."""

import msgpack
import numpy as np

from spec import array, tensor


def test_info_describes_the_server(info, namespace):
    assert info["protocol_version"] == 1
    assert isinstance(info["server_version"], str) and isinstance(info["server_id"], str)
    assert info["namespace"] == namespace
    assert isinstance(info["renderer"], str)
    names = [s["name"] for s in info["scenes"]]
    assert names and len(set(names)) == len(names)
    for s in info["scenes"]:
        assert set(s) >= {"name", "split", "points", "expert_steps"}
        assert s["points"] > 0 and s["expert_steps"] >= 1
    for split, members in info["splits"].items():
        assert set(members) <= set(names), split
        assert all(s["split"] == split for s in info["scenes"] if s["name"] in members and split != "all")
    a = info["action"]
    assert a["shape"] == [6] and a["low"] == -1 and a["high"] == 1
    assert a["translation_mm"] > 0 and a["rotation_deg"] > 0
    o = info["observation"]
    assert o["width"] >= 8 and o["height"] >= 8 and o["max_pixels"] >= o["width"] * o["height"]
    assert o["depth_u16_scale_mm"] > 0
    e = info["episode"]
    assert e["max_steps"] >= 1 and e["success_mm"] > 0 and e["success_deg"] > 0
    lim = info["limits"]
    for k in ("max_envs_per_group", "max_envs_total", "max_request_bytes", "max_reply_bytes", "max_demos_per_request"):
        assert isinstance(lim[k], int) and lim[k] > 0, k
    assert lim["lease_s"] > 0
    assert set(info["load"]) >= {"groups", "envs"}


def test_info_takes_an_empty_payload_or_an_empty_map(wire):
    assert wire.call("info")["protocol_version"] == 1
    assert wire.call("info", {})["protocol_version"] == 1


def test_ping_answers_any_payload_with_the_server_id(wire, info):
    for payload in (b"", b"\x00\xff not msgpack", msgpack.packb([1, 2, 3])):
        kind, body = wire.raw(wire.key("ping"), payload)
        assert kind == "ok" and body == {"server_id": info["server_id"]}


def test_unknown_fields_are_ignored_and_nil_is_absent(wire, split):
    g = wire.create(num_envs=1, split=split, width=16, height=16, future_field={"x": 1}, max_steps=None, seed=None)
    r = wire.call("reset", {"group": g["group"], "mask": None, "another_unknown": [1, 2]})
    assert array(r["reward"]).shape == (1,)
    wire.call("close", {"group": g["group"]})


def test_floats_of_either_width_and_actions_of_either_dtype(wire, split):
    # float32 fields (use_single_float) and a float64 action tensor are both accepted.
    g = wire.call(
        "create",
        {"client_id": wire.client_id, "num_envs": 2, "split": split, "width": 16, "height": 16, "success_mm": 2.5},
        use_single_float=True,
    )
    assert abs(g["episode"]["success_mm"] - 2.5) < 1e-6
    wire.call("reset", {"group": g["group"]})
    for dtype in (np.float32, np.float64):
        r = wire.call("step", {"group": g["group"], "actions": tensor(np.zeros((2, 6), dtype))})
        assert array(r["reward"]).dtype == np.float32
    wire.call("close", {"group": g["group"]})


def test_the_server_shows_a_token_and_digests_its_splits(wire, info, namespace):
    keys = [str(r.ok.key_expr) for r in wire.session.liveliness().get(f"ecmsim/{namespace}/server/*") if r.ok]
    assert f"ecmsim/{namespace}/server/{info['server_id']}" in keys
    digests = info["split_digests"]
    assert set(digests) >= set(info["splits"]) | {"all"}
    assert all(len(d) == 16 and int(d, 16) >= 0 for d in digests.values())
