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
