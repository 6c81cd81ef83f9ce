import math

import msgpack
import numpy as np
import pytest

from ecmsim_agents import wire


@pytest.mark.parametrize(
    "value",
    [
        0,
        127,
        128,
        -1,
        -33,
        65535,
        2**40,
        -(2**40),
        1.5,
        "é" * 40,
        "x" * 300,
        None,
        True,
        False,
        [1, [2, [3]]],
        list(range(20)),
        {"a": {"b": [1, 2.0, None]}},
        {str(i): i for i in range(20)},
    ],
)
def test_decoder_agrees_with_msgpack(value):
    assert wire.decode(msgpack.packb(value)) == value


def test_bins_are_views_without_copies():
    payload = msgpack.packb({"data": b"\x01\x02\x03" * 1000, "n": 3})
    m = wire.decode(payload)
    assert isinstance(m["data"], memoryview) and bytes(m["data"]) == b"\x01\x02\x03" * 1000
    big = msgpack.packb({"x": bytes(70_000)})
    assert len(wire.decode(big)["x"]) == 70_000


def test_tensor_round_trip_and_errors():
    for a in [np.arange(12, dtype=np.float32).reshape(3, 4), np.array([True, False]), np.arange(5, dtype=np.uint16)]:
        t = msgpack.unpackb(msgpack.packb(wire.from_array(a)))
        b = wire.to_array(t)
        assert b.dtype == a.dtype and b.shape == a.shape and np.array_equal(a, b)
    with pytest.raises(wire.WireError):
        wire.to_array({"dtype": "float32", "shape": [2], "data": b"\0" * 7})
    with pytest.raises(wire.WireError):
        wire.to_array({"dtype": "complex64", "shape": [1], "data": b"\0" * 8})
    with pytest.raises(wire.WireError):
        wire.from_array(np.zeros(2, np.complex64))
    with pytest.raises(wire.WireError):
        wire.decode(b"\xc1")
    with pytest.raises(wire.WireError):
        wire.decode(msgpack.packb({"a": 1}) + b"\x00")
    with pytest.raises(wire.WireError):
        wire.decode(b"\xc4\x10abc")
    assert math.isnan(wire.decode(msgpack.packb(float("nan"))))


# One level of each kind a container can take: fixmap {"": …}, fixarray [1, …], array16 and map32.
_LEVELS = {
    "map": [b"\x81\xa0"],
    "array": [b"\x91"],
    "mixed": [b"\x81\xa1k", b"\x92\x01", b"\xdc\x00\x01", b"\xdf\x00\x00\x00\x01\xa0"],
}


def nested(kind: str, depth: int) -> bytes:
    """A MessagePack value ``depth`` containers deep around nil (the last one holds it)."""
    levels = _LEVELS[kind]
    return b"".join(levels[i % len(levels)] for i in range(depth)) + b"\xc0"


@pytest.mark.parametrize("kind", ["map", "array", "mixed"])
@pytest.mark.parametrize("depth", [10**3, 10**4, 10**5, 10**6])
def test_a_reply_nested_too_deep_is_a_wire_error(kind, depth):
    # The reader recurses per level: without the limit, 10^3 is a RecursionError, deeper a crash.
    with pytest.raises(wire.WireError, match=f"nesting deeper than {wire.MAX_DEPTH}$"):
        wire.decode(nested(kind, depth))


@pytest.mark.parametrize("kind", ["map", "array", "mixed"])
def test_nesting_up_to_the_limit_decodes(kind):
    assert wire.decode(nested(kind, wire.MAX_DEPTH)) == msgpack.unpackb(nested(kind, wire.MAX_DEPTH))
    with pytest.raises(wire.WireError, match="nesting deeper than"):
        wire.decode(nested(kind, wire.MAX_DEPTH + 1))


def test_a_container_as_a_map_key_is_a_wire_error():
    with pytest.raises(wire.WireError, match="a list as a map key"):
        wire.decode(b"\x81\x90\x01")


def _depth(value) -> int:
    if isinstance(value, dict):
        return 1 + max((max(_depth(k), _depth(v)) for k, v in value.items()), default=0)
    if isinstance(value, list):
        return 1 + max((_depth(v) for v in value), default=0)
    return 0


def test_real_replies_are_far_from_the_limit(client):
    # The limit must not refuse what a server sends: the deepest replies, with every option.
    replies = [client.call_raw("info"), client.call_raw("ping")]
    with client.create_group(2, split="train", width=16, height=16, autoreset="same_step", max_steps=1) as g:
        g.reset()
        replies.append(
            client.call_raw(
                "step", wire.encode({"group": g.id, "actions": wire.from_array(np.zeros((2, 6), np.float32))})
            )
        )
    page = {"split": "train", "rate": 1, "seed": 0, "start": 0, "count": 2, "observations": True, "width": 16}
    replies.append(client.call_raw("demos", wire.encode({**page, "height": 16, "depth": "float32"})))
    deepest = max(_depth(wire.decode(r)) for r in replies)
    assert 3 <= deepest <= wire.MAX_DEPTH // 4, deepest


@pytest.fixture
def hostile_server():
    """A Zenoh peer that answers every ECMSim method as a hostile server would: replies nested a
    million levels deep (2 MB, under any reply limit), and ``step`` errors the same."""
    import json

    import zenoh

    from ecmsim_agents.server import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    deep = nested("mixed", 10**6)

    def answer(query):
        if str(query.key_expr).endswith("/step"):
            query.reply_err(deep)
        else:
            query.reply(query.key_expr, deep)

    with zenoh.open(conf) as session:
        queryable = session.declare_queryable("ecmsim/default/*", answer)
        token = session.liveliness().declare_token("ecmsim/default/server/hostile")
        yield endpoint
        token.undeclare()
        queryable.undeclare()


def test_a_hostile_server_gets_typed_errors(hostile_server):
    from ecmsim_agents import ECMSimError, TransportError, discover
    from ecmsim_agents.client import Client, ProtocolError

    with Client(hostile_server, timeout=10.0) as c:
        for call in (c.info, c.ping, lambda: c.call("close", {"group": 1})):
            with pytest.raises(ProtocolError, match=f"nesting deeper than {wire.MAX_DEPTH}") as raised:
                call()
            assert isinstance(raised.value, ECMSimError) and isinstance(raised.value, wire.WireError)
        # An error reply that is not {code, message}: a TransportError, its text cut short.
        with pytest.raises(TransportError) as raised:
            c.call("step", {"group": 1})
        assert len(str(raised.value)) < 400
    # Its info does not decode: it is not a server that discovery lists.
    assert discover(hostile_server, timeout=2.0) == []


def test_illc_against_a_hostile_server_says_one_line(hostile_server):
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-m", "ecmsim_agents.illc.cli", "eval", "--baseline", "expert", "--server", hostile_server],
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert p.returncode == 1 and len(lines) == 1, p.stderr
    assert lines[0].startswith("illc eval: info:") and f"nesting deeper than {wire.MAX_DEPTH}" in lines[0], p.stderr
