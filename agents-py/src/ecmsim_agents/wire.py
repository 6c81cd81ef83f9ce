"""MessagePack and tensors as the ECMSim protocol puts them on the wire (protocol/PROTOCOL.md §2).

Requests are small and encoded with ``msgpack``. Replies can be megabytes of image data, so they are
decoded here by a small pure-Python reader that returns every MessagePack *bin* as a ``memoryview``
into the payload: images become numpy arrays over the received buffer without a copy.
"""

from __future__ import annotations

import struct
from typing import Any

import msgpack
import numpy as np

_BE = {1: ">B", 2: ">H", 4: ">I", 8: ">Q"}
_BE_SIGNED = {1: ">b", 2: ">h", 4: ">i", 8: ">q"}

#: The deepest nesting of maps and arrays a reply may have (the server's limit for requests too).
#: The deepest real reply nests 5 (``demos``: page, list, demo, tensor, shape). The reader
#: recurses per level: without a limit, a hostile reply ≈ 500 levels deep (1 KB) would end in a
#: RecursionError that no caller expects, instead of a WireError.
MAX_DEPTH = 64


class WireError(ValueError):
    """A reply that is not valid MessagePack or not a valid tensor."""


def encode(message: Any) -> bytes:
    """Encodes a request: a map with named fields, ``bytes`` as bin."""
    return msgpack.packb(message, use_bin_type=True)


def decode(buffer: bytes | bytearray | memoryview) -> Any:
    """Decodes one MessagePack value; bins are zero-copy ``memoryview`` slices of ``buffer``.

    Raises:
        WireError: Not MessagePack, bytes left over, or maps and arrays nested deeper than
            :data:`MAX_DEPTH`.
    """
    view = memoryview(buffer).cast("B")
    try:
        value, end = _read(view, 0, 0)
    except (IndexError, struct.error, UnicodeDecodeError) as e:
        raise WireError(f"malformed MessagePack: {e}") from e
    if end != len(view):
        raise WireError(f"{len(view) - end} bytes after the message")
    return value


def _read(b: memoryview, i: int, depth: int) -> tuple[Any, int]:
    """The value at ``b[i]`` inside ``depth`` maps and arrays, and where it ends."""
    t = b[i]
    i += 1
    if t <= 0x7F:
        return t, i
    if 0x80 <= t <= 0x8F:
        return _map(b, i, t & 0x0F, depth)
    if 0x90 <= t <= 0x9F:
        return _array(b, i, t & 0x0F, depth)
    if 0xA0 <= t <= 0xBF:
        n = t & 0x1F
        return str(b[i : i + n], "utf-8"), i + n
    if t >= 0xE0:
        return t - 0x100, i
    if t == 0xC0:
        return None, i
    if t == 0xC2:
        return False, i
    if t == 0xC3:
        return True, i
    if t in (0xC4, 0xC5, 0xC6):
        w = 1 << (t - 0xC4)
        n = _uint(b, i, w)
        i += w
        if i + n > len(b):
            raise WireError("bin runs past the end")
        return b[i : i + n], i + n
    if t == 0xCA:
        return struct.unpack_from(">f", b, i)[0], i + 4
    if t == 0xCB:
        return struct.unpack_from(">d", b, i)[0], i + 8
    if 0xCC <= t <= 0xCF:
        w = 1 << (t - 0xCC)
        return _uint(b, i, w), i + w
    if 0xD0 <= t <= 0xD3:
        w = 1 << (t - 0xD0)
        return struct.unpack_from(_BE_SIGNED[w], b, i)[0], i + w
    if t in (0xD9, 0xDA, 0xDB):
        w = 1 << (t - 0xD9)
        n = _uint(b, i, w)
        i += w
        return str(b[i : i + n], "utf-8"), i + n
    if t in (0xDC, 0xDD):
        w = 2 if t == 0xDC else 4
        return _array(b, i + w, _uint(b, i, w), depth)
    if t in (0xDE, 0xDF):
        w = 2 if t == 0xDE else 4
        return _map(b, i + w, _uint(b, i, w), depth)
    raise WireError(f"unsupported MessagePack type 0x{t:02x}")


def _uint(b: memoryview, i: int, w: int) -> int:
    return struct.unpack_from(_BE[w], b, i)[0]


def _nest(depth: int) -> int:
    """The depth inside one more map or array; refused past :data:`MAX_DEPTH`."""
    if depth >= MAX_DEPTH:
        raise WireError(f"malformed MessagePack: nesting deeper than {MAX_DEPTH}")
    return depth + 1


def _map(b: memoryview, i: int, n: int, depth: int) -> tuple[dict, int]:
    depth = _nest(depth)
    out = {}
    for _ in range(n):
        k, i = _read(b, i, depth)
        v, i = _read(b, i, depth)
        try:
            out[k] = v
        except TypeError as e:  # a map or an array as a key
            raise WireError(f"malformed MessagePack: a {type(k).__name__} as a map key") from e
    return out, i


def _array(b: memoryview, i: int, n: int, depth: int) -> tuple[list, int]:
    depth = _nest(depth)
    out = []
    for _ in range(n):
        v, i = _read(b, i, depth)
        out.append(v)
    return out, i


_DTYPES = {
    "bool": np.dtype(np.bool_),
    "uint8": np.dtype("<u1"),
    "uint16": np.dtype("<u2"),
    "uint32": np.dtype("<u4"),
    "int32": np.dtype("<i4"),
    "float32": np.dtype("<f4"),
    "float64": np.dtype("<f8"),
}


def to_array(tensor: dict) -> np.ndarray:
    """A wire tensor ``{dtype, shape, data}`` as a read-only numpy array over its bytes (no copy)."""
    try:
        dtype = _DTYPES[tensor["dtype"]]
        shape = tuple(int(d) for d in tensor["shape"])
        data = tensor["data"]
    except (KeyError, TypeError) as e:
        raise WireError(f"not a tensor: {e}") from e
    count = int(np.prod(shape, dtype=np.int64)) if shape else 1
    if len(data) != count * dtype.itemsize:
        raise WireError(f"tensor {shape} of {tensor['dtype']} needs {count * dtype.itemsize} bytes, has {len(data)}")
    return np.frombuffer(data, dtype=dtype, count=count).reshape(shape)


def from_array(array: np.ndarray) -> dict:
    """A numpy array as a wire tensor (little-endian, C order)."""
    a = np.asarray(array)
    name = {v: k for k, v in _DTYPES.items()}.get(a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype)
    if name is None:
        raise WireError(f"dtype {a.dtype} has no wire name (use one of {', '.join(_DTYPES)})")
    a = np.ascontiguousarray(a, dtype=_DTYPES[name])
    return {"dtype": name, "shape": list(a.shape), "data": a.tobytes()}
