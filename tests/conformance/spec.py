"""What protocol/PROTOCOL.md specifies, written from it alone: the wire (a Zenoh query with a
MessagePack map, an error reply `{code, message}`), tensors, the seeding functions of §3.3 and the
action maths of §3.1. Nothing here imports the project's own client: the suite checks a server
against the document, so that another server, or another client library, can be checked too.
"""

from __future__ import annotations

import json
import math
import uuid

import msgpack
import numpy as np
import zenoh

M64 = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15
SCENE_SALT = 0x5CE7E5A170000001
DTYPES = {"bool", "uint8", "uint16", "uint32", "int32", "float32", "float64"}


class ProtocolError(Exception):
    """An error reply of the server (§4): `code` for programs, `message` for people."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class Wire:
    """One Zenoh session in client mode, with its own liveliness token and client id (§1)."""

    def __init__(self, endpoint: str, namespace: str, timeout_s: float = 30.0):
        settings = {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
        }
        cfg = zenoh.Config.from_json5(json.dumps(settings))
        self.session = zenoh.open(cfg)
        self.namespace = namespace
        self.timeout_s = timeout_s
        self.client_id = "conformance-" + uuid.uuid4().hex[:16]
        self.token = self.session.liveliness().declare_token(f"ecmsim/{namespace}/client/{self.client_id}")

    def key(self, method: str) -> str:
        return f"ecmsim/{self.namespace}/{method}"

    def raw(self, key: str, payload: bytes):
        """The one reply to a query on `key`: `("ok", map)` or `("err", payload bytes)`."""
        replies = list(self.session.get(key, payload=payload, timeout=self.timeout_s))
        assert len(replies) == 1, f"{key}: expected exactly one reply, got {len(replies)}"
        r = replies[0]
        if r.ok is not None:
            return "ok", msgpack.unpackb(r.ok.payload.to_bytes(), raw=False)
        return "err", r.err.payload.to_bytes()

    def call(self, method: str, msg: dict | None = None, **pack) -> dict:
        """A successful call; raises `ProtocolError` on an error reply."""
        payload = b"" if msg is None else msgpack.packb(msg, **pack)
        kind, body = self.raw(self.key(method), payload)
        if kind == "err":
            err = msgpack.unpackb(body, raw=False)
            assert isinstance(err, dict) and set(err) >= {"code", "message"}, err
            raise ProtocolError(err["code"], err["message"])
        assert isinstance(body, dict), f"{method}: the reply is not a map: {body!r}"
        return body

    def error(self, method: str, msg, raw_payload: bytes | None = None, key: str | None = None) -> ProtocolError:
        """The error a call must give (fails the test when it succeeds)."""
        payload = raw_payload if raw_payload is not None else msgpack.packb(msg)
        kind, body = self.raw(key or self.key(method), payload)
        assert kind == "err", f"{method}: expected an error reply, got {body!r}"
        err = msgpack.unpackb(body, raw=False)
        assert isinstance(err, dict) and isinstance(err.get("code"), str) and isinstance(err.get("message"), str), err
        assert err["message"], "an error message is for people: it must not be empty"
        return ProtocolError(err["code"], err["message"])

    def create(self, **fields) -> dict:
        return self.call("create", {"client_id": self.client_id, **fields})

    def close(self) -> None:
        self.token.undeclare()
        self.session.close()


# --- tensors (§2) ---------------------------------------------------------------------------


def tensor(a: np.ndarray) -> dict:
    """A tensor map of a numpy array, little-endian, C order."""
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": a.astype(a.dtype.newbyteorder("<")).tobytes()}


def array(t: dict) -> np.ndarray:
    """A tensor map as a numpy array, after checking it is one."""
    assert set(t) >= {"dtype", "shape", "data"}, t.keys()
    assert t["dtype"] in DTYPES, t["dtype"]
    assert isinstance(t["data"], bytes), "tensor data must be a MessagePack bin"
    dtype = np.dtype(t["dtype"]).newbyteorder("<")
    assert len(t["data"]) == int(np.prod(t["shape"])) * dtype.itemsize, "data length != prod(shape) × itemsize"
    return np.frombuffer(t["data"], dtype=dtype).reshape(t["shape"])


# --- seeding (§3.3) -------------------------------------------------------------------------


def rotl(x: int, r: int) -> int:
    return ((x << r) | (x >> (64 - r))) & M64


def finalize(z: int) -> int:
    z ^= z >> 30
    z = (z * 0xBF58476D1CE4E5B9) & M64
    z ^= z >> 27
    z = (z * 0x94D049BB133111EB) & M64
    return z ^ (z >> 31)


def mix(a: int, b: int) -> int:
    return finalize(((a ^ rotl((b * GOLDEN) & M64, 17)) + GOLDEN) & M64)


def splitmix(z: int) -> int:
    return finalize((z + GOLDEN) & M64)


def path_seed(seed: int, k: int) -> int:
    return splitmix(seed ^ splitmix(k))


def fnv1a(name: str) -> int:
    h = 0xCBF29CE484222325
    for b in name.encode():
        h = ((h ^ b) * 0x100000001B3) & M64
    return h


def eval_start_seed(seed: int, scene: str, k: int) -> int:
    return mix(mix(seed, fnv1a(scene)), k)


def episode_seed(seed: int, env: int, k: int) -> int:
    """Env `env`'s k-th episode (§3.3)."""
    return mix(mix(seed, env), k)


def scene_index(ep_seed: int, scenes: int) -> int:
    """The scene an episode draws, as an index into the group's scenes."""
    return mix(ep_seed, SCENE_SALT) % scenes


# --- poses and actions (§3.1) ---------------------------------------------------------------


def rotation(q: np.ndarray) -> np.ndarray:
    """The rotation matrix of a TUM quaternion `qx qy qz qw`."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix(tum: np.ndarray) -> np.ndarray:
    """`world_from_camera` as a 4×4 matrix from a TUM row `tx ty tz qx qy qz qw`."""
    m = np.eye(4)
    m[:3, :3] = rotation(np.asarray(tum[3:], dtype=np.float64))
    m[:3, 3] = tum[:3]
    return m


def motion(action: np.ndarray, translation_mm: float, rotation_deg: float) -> np.ndarray:
    """The camera-frame motion of an action: `(t, Rz(γ)·Ry(β)·Rx(α))`, components clipped to [-1, 1]."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    al, be, ga = np.radians(a[3:] * rotation_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(al), -math.sin(al)], [0, math.sin(al), math.cos(al)]])
    ry = np.array([[math.cos(be), 0, math.sin(be)], [0, 1, 0], [-math.sin(be), 0, math.cos(be)]])
    rz = np.array([[math.cos(ga), -math.sin(ga), 0], [math.sin(ga), math.cos(ga), 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = rz @ ry @ rx
    m[:3, 3] = a[:3] * translation_mm
    return m


def pose_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(translation mm, rotation degrees) between two 4×4 poses."""
    d = a[:3, :3].T @ b[:3, :3]
    # |R − I|_F = 2√2·sin(θ/2): precise for small angles, where acos of the trace is not.
    s = min(1.0, float(np.linalg.norm(d - np.eye(3))) / (2 * math.sqrt(2)))
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), math.degrees(2 * math.asin(s))
