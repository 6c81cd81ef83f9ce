"""§4: every error code, each from the request the document says gives it, and a request that
fails changes nothing."""

import msgpack
import numpy as np
import pytest

from spec import array, tensor


@pytest.fixture
def group(wire, split):
    g = wire.create(num_envs=2, split=split, width=16, height=16, seed=3)
    wire.call("reset", {"group": g["group"]})
    yield g
    try:
        wire.call("close", {"group": g["group"]})
    except Exception:
        pass


def code(wire, method, msg=None, raw=None, key=None):
    return wire.error(method, msg, raw_payload=raw, key=key).code


def create_code(wire, **fields):
    """The error code of a `create` with these fields (and the wire's client id)."""
    return code(wire, "create", {"client_id": wire.client_id, **fields})


@pytest.mark.parametrize(
    "raw",
    [
        b"\xc1",  # never used in MessagePack
        msgpack.packb([1, 2]),  # an array, not a map
        msgpack.packb({1: 2}),  # integer keys
        msgpack.packb({"client_id": "x", "num_envs": 1}) + b"\x00",  # trailing bytes
        msgpack.packb({"num_envs": 1}),  # client_id missing
        msgpack.packb({"client_id": "x", "num_envs": "one"}),  # a field of the wrong type
    ],
)
def test_malformed_create(wire, raw):
    assert code(wire, "create", raw=raw) == "malformed"


def test_malformed_tensor_data_that_is_not_bin(wire, group):
    t = tensor(np.zeros((2, 6), np.float32))
    t["data"] = list(t["data"])
    assert code(wire, "step", {"group": group["group"], "actions": t}) == "malformed"


def test_bad_requests(wire, group, info):
    gid = group["group"]
    assert code(wire, "step", {"group": gid, "actions": tensor(np.zeros((2, 5), np.float32))}) == "bad_request"
    assert code(wire, "step", {"group": gid, "actions": tensor(np.zeros((3, 6), np.float32))}) == "bad_request"
    assert code(wire, "step", {"group": gid, "actions": tensor(np.zeros((2, 6), np.int32))}) == "bad_request"
    short = tensor(np.zeros((2, 6), np.float32))
    short["data"] = short["data"][:-4]
    assert code(wire, "step", {"group": gid, "actions": short}) == "bad_request"
    assert code(wire, "reset", {"group": gid, "mask": [True]}) == "bad_request"
    split = next(iter(k for k, v in info["splits"].items() if v))
    assert create_code(wire, num_envs=1, split=split, width=7) == "bad_request"
    assert create_code(wire, num_envs=1, split=split, height=4097) == "bad_request"
    assert code(wire, "create", {"client_id": "not a chunk!", "num_envs": 1, "split": split}) == "bad_request"


def test_non_finite_actions_move_nothing(wire, group):
    gid = group["group"]
    before = array(wire.call("reset", {"group": gid, "mask": [False, False]})["info"]["pose"]).copy()
    for bad in (np.nan, np.inf, -np.inf):
        a = np.zeros((2, 6), np.float32)
        a[1, 2] = bad
        assert code(wire, "step", {"group": gid, "actions": tensor(a)}) == "non_finite_action"
    after = wire.call("reset", {"group": gid, "mask": [False, False]})
    assert np.array_equal(array(after["info"]["pose"]), before)
    assert not array(after["info"]["reset"]).any()


def test_unknown_group_scene_split_method(wire, group, info, namespace):
    assert code(wire, "step", {"group": 12345, "actions": tensor(np.zeros((2, 6), np.float32))}) == "unknown_group"
    assert code(wire, "close", {"group": 12345}) == "unknown_group"
    assert create_code(wire, num_envs=1, scenes=["no-such-scene"]) == "unknown_scene"
    assert create_code(wire, num_envs=1, split="no-such-split") == "unknown_split"
    # reset may name only the group's own scenes.
    others = [s["name"] for s in info["scenes"] if s["name"] not in group["scenes"]]
    names = (others or ["no-such-scene"])[:1] * 2
    assert code(wire, "reset", {"group": group["group"], "scenes": names}) == "unknown_scene"
    assert code(wire, None, {}, key=f"ecmsim/{namespace}/no-such-method") == "unknown_method"
    assert code(wire, None, {}, key=f"ecmsim/{namespace}/step/x") == "unknown_method"


def test_limits(wire, info, split):
    lim = info["limits"]
    n = lim["max_envs_per_group"] + 1
    assert create_code(wire, num_envs=n, split=split, width=8, height=8) == "limit_exceeded"
    over = {"split": split, "rate": 1, "seed": 0, "start": 0, "count": lim["max_demos_per_request"] + 1}
    assert code(wire, "demos", {**over, "observations": False}) == "limit_exceeded"


def test_too_large_request_and_reply(wire, info, split):
    lim = info["limits"]
    pad = b"\x00" * (lim["max_request_bytes"] + 1)
    assert create_code(wire, num_envs=1, split=split, pad=pad) == "too_large"
    # Replies are sized before rendering: a group whose step reply exceeds max_reply_bytes is refused.
    side = int((info["observation"]["max_pixels"]) ** 0.5)
    side = max(8, min(side, 4096))
    per_env = side * side * (3 + 4)
    envs = min(lim["max_envs_per_group"], lim["max_reply_bytes"] // per_env + 1)
    if envs * per_env <= lim["max_reply_bytes"]:
        pytest.skip("max_reply_bytes admits every group this server allows")
    fields = {"client_id": wire.client_id, "num_envs": envs, "split": split, "width": side, "height": side}
    err = wire.error("create", fields)
    assert err.code in ("too_large", "limit_exceeded"), err
    if err.code == "too_large":
        assert str(lim["max_reply_bytes"]) in err.message, "the message gives both numbers"


def test_needs_reset(wire, split):
    g = wire.create(num_envs=1, split=split, width=16, height=16)
    zero = tensor(np.zeros((1, 6), np.float32))
    assert code(wire, "step", {"group": g["group"], "actions": zero}) == "needs_reset"
    assert code(wire, "expert", {"group": g["group"]}) == "needs_reset"
    wire.call("close", {"group": g["group"]})


def test_a_passed_deadline_drops_the_request(wire, split):
    before = wire.call("info")["load"]
    msg = {"client_id": wire.client_id, "num_envs": 1, "split": split, "width": 16, "height": 16, "timeout_ms": 0}
    assert code(wire, "create", msg) == "deadline_exceeded"
    assert wire.call("info")["load"]["groups"] <= before["groups"], "the dropped create made a group"


def nested(levels: int, kind: str) -> bytes:
    """``levels`` of maps (``{"k": …}``), arrays or both in turn around a 0, built without
    recursion (msgpack's packer would refuse such depths)."""
    wraps = [b"\x81\xa1k" if kind == "maps" or (kind == "mixed" and i % 2 == 0) else b"\x91" for i in range(levels)]
    return b"".join(wraps) + b"\x00"


def with_field(msg: dict, name: str, raw_value: bytes) -> bytes:
    """``msg`` packed as a map with one more field whose value is already encoded."""
    head = msgpack.packb({**msg, name: None})
    assert head.endswith(b"\xc0") and len(msg) + 1 < 16
    return head[:-1] + raw_value


@pytest.mark.parametrize("kind", ["maps", "arrays", "mixed"])
@pytest.mark.parametrize("levels", [64, 1_000, 10_000, 1_000_000])
def test_nesting_deeper_than_64_is_malformed(wire, group, split, kind, levels):
    """§2: maps and arrays nest at most 64 deep (the request's map is level 1); deeper is
    ``malformed`` through every method, however deep, and the server keeps serving."""
    cases = [
        ("create", {"client_id": wire.client_id, "num_envs": 1}, "scenes"),
        ("step", {"group": group["group"]}, "actions"),
        ("demos", {"rate": 0, "seed": 0, "start": 0, "count": 1, "observations": False}, "split"),
    ]
    for method, msg, field in cases:
        err = wire.error(method, None, raw_payload=with_field(msg, field, nested(levels, kind)))
        assert err.code == "malformed" and "nesting deeper than 64" in err.message, (method, err)
    zero = tensor(np.zeros((2, 6), np.float32))
    wire.call("step", {"group": group["group"], "actions": zero})


def test_nesting_of_64_levels_is_within_the_bound(wire):
    """An unknown field is ignored (§2) at the deepest nesting allowed, and refused one deeper:
    ``close`` of a group that does not exist gets past the decoder to ``unknown_group``."""
    closing = {"group": 12345}
    assert wire.error("close", None, raw_payload=with_field(closing, "x", nested(63, "mixed"))).code == "unknown_group"
    assert wire.error("close", None, raw_payload=with_field(closing, "x", nested(64, "mixed"))).code == "malformed"


def test_a_tensor_by_position_is_malformed(wire, group):
    """§4: arrays by position are malformed, a tensor ``[dtype, shape, data]`` too."""
    t = tensor(np.zeros((2, 6), np.float32))
    positional = [t["dtype"], t["shape"], t["data"]]
    assert code(wire, "step", {"group": group["group"], "actions": positional}) == "malformed"


def test_integers_at_any_value_get_their_fields_codes(wire, split):
    """§2: request integers are uint64; past a field's range is that field's code, not malformed."""
    top = 2**64 - 1
    page = {"split": split, "rate": 0, "seed": 0, "observations": False}
    assert code(wire, "demos", {**page, "start": 0, "count": top}) == "limit_exceeded"
    for start in (2**32, top):
        reply = wire.call("demos", {**page, "start": start, "count": 1})
        assert reply["demos"] == [] and reply["start"] == start
    assert create_code(wire, num_envs=top, split=split) == "limit_exceeded"
    assert create_code(wire, num_envs=1, split=split, width=top) == "bad_request"
    assert code(wire, "demos", {**page, "start": -1, "count": 1}) == "malformed"
