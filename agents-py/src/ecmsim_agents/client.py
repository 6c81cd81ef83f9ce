"""The ECMSim protocol client (written from protocol/PROTOCOL.md): sessions, env groups, errors.

Reconnects: a Zenoh client session keeps trying to reach its endpoints by itself. A call made while
the server is unreachable fails with :class:`NoServerError` or :class:`TransportError` (after the
timeout) instead of hanging; once the server is back, the next call works. Groups do not survive a
server restart: their calls then fail with ``ServerError(code="unknown_group")``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from . import arena as arena_mod
from . import wire

PROTOCOL_VERSION = 1
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class ECMSimError(Exception):
    """Base of every error this package raises for the protocol."""


class ServerError(ECMSimError):
    """An error reply from the server.

    Attributes:
        code: The protocol's error code (``"non_finite_action"``, ``"unknown_group"``, ...).
        message: The server's explanation.
    """

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class TransportError(ECMSimError):
    """Zenoh failed or the call timed out (the server may be gone)."""


class NoServerError(ECMSimError):
    """Nobody answered: no server serves this namespace at the configured endpoints."""


class ProtocolError(ECMSimError, wire.WireError):
    """A reply that is not the protocol's: not MessagePack, nested too deep, a bad tensor."""


# What Zenoh's messages carry for its own developers: the Rust source location (`at
# /root/.cargo/.../orchestrator.rs:447.`, `[zenoh/src/net/....rs:12]`) and Debug wrappers.
_ZENOH_SOURCE = re.compile(r"\s*(?:\bat\s+\S+\.rs:\d+(?::\d+)?\.?|\[[^\]\s]+\.rs(?::\d+)*\])")
_ZENOH_JSON5 = re.compile(r'Json5Err\(Message \{ msg: "(.*?)", location: .*', re.S)
_ZENOH_SINGLE = re.compile(r"Single\(([^()]*)\)")


def zenoh_message(error: BaseException | str) -> str:
    """Zenoh's error text as a user should see it: without its source paths and Debug wrappers
    (``Unable to connect to any of [tcp/127.0.0.1:9]!``, not ``... [Single(tcp/127.0.0.1:9)]!  at
    /root/.cargo/git/checkouts/zenoh-.../orchestrator.rs:447.``)."""
    text = str(error)
    text = _ZENOH_JSON5.sub(r"\1", text)
    text = _ZENOH_SOURCE.sub("", text)
    text = _ZENOH_SINGLE.sub(r"\1", text)
    return " ".join(text.split())


def _endpoints_text(endpoints: Sequence[str] | str | None, config_file: str | Path | None) -> str:
    """The endpoints a session was given, as in :func:`zenoh_config`, for a message."""
    if endpoints is None:
        return f"the endpoints of {config_file}" if config_file else os.environ.get("ECMSIM_ENDPOINT", DEFAULT_ENDPOINT)
    return endpoints if isinstance(endpoints, str) else ", ".join(endpoints)


def _unreachable(endpoints: Sequence[str] | str | None, config_file: str | Path | None, e: zenoh.ZError) -> str:
    """Why a session could not open, once per endpoint (Zenoh names each endpoint again)."""
    where, why = _endpoints_text(endpoints, config_file), zenoh_message(e)
    if why.startswith("Unable to connect to any of"):
        return f"cannot reach {where}: nothing answered (nothing listens there, or it refused TLS or credentials)"
    if "Endpoints must be of the form" in why:
        return f"{where}: not an endpoint; give PROTOCOL/ADDRESS, e.g. {DEFAULT_ENDPOINT}"
    return f"cannot reach {where}: {why}"


def _decode(method: str, payload: bytes) -> Any:
    """A reply's payload decoded; :class:`ProtocolError` when it is not MessagePack."""
    try:
        return wire.decode(payload)
    except wire.WireError as e:
        raise ProtocolError(f"{method}: the server's reply is not the protocol's: {e}") from e


def zenoh_config(
    endpoints: Sequence[str] | str | None = None,
    config_file: str | Path | None = None,
    shared_memory: bool = True,
) -> zenoh.Config:
    """A client-mode Zenoh config: a config file (TLS, passwords, ...) and/or endpoints.

    Args:
        endpoints: Endpoint(s) to connect to; default ``$ECMSIM_ENDPOINT`` or ``tcp/127.0.0.1:7447``.
        config_file: A Zenoh JSON5 configuration file applied first.
        shared_memory: Accept large replies through shared memory when on the server's host.
    """
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    if endpoints is None and config_file is None:
        endpoints = os.environ.get("ECMSIM_ENDPOINT", DEFAULT_ENDPOINT)
    if isinstance(endpoints, str):
        endpoints = [endpoints]
    conf.insert_json5("mode", '"client"')
    if endpoints:
        conf.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    if config_file is None:
        conf.insert_json5("scouting/multicast/enabled", "false")
    if not shared_memory:
        conf.insert_json5("transport/shared_memory/enabled", "false")
    return conf


RESET_INFO_KEYS = ("success", "position_error_mm", "rotation_error_deg", "pose", "scene")
"""What a same-step reply says of the episodes it started (``StepResult.reset_info``)."""


@dataclass
class StepResult:
    """A ``reset``/``step`` reply as numpy arrays (views of the received payload, read-only).

    Attributes:
        rgb: uint8 ``[N, H, W, 3]`` (None in a state group).
        depth: float32 mm or uint16 ``[N, H, W]`` (0 = no point), or None when depth is off.
        reward: float32 ``[N]``.
        terminated: bool ``[N]``.
        truncated: bool ``[N]``.
        info: Per-env arrays: success, position_error_mm, rotation_error_deg, steps, clipped,
            out_of_scene, scene, pose ``[N, 7]``, reset.
        final_envs: Envs whose episode ended in this step (same-step autoreset), else None.
        final_rgb: Their last RGB frames.
        final_depth: Their last depth frames.
        timing: Server-side ``{render_ms, total_ms}``.
        state: A state group's observation, float32 ``[N, 6]``: the motion from each camera to its
            goal (mm, rad; PROTOCOL.md §3.7); None in an image group.
        final_state: The ended envs' last states (same-step autoreset, state groups).
        reset_info: The first state of the episodes those envs started (same-step autoreset):
            ``success``, ``position_error_mm``, ``rotation_error_deg``, ``pose`` ``[K, 7]`` and
            ``scene``, in ``final_envs`` order; None otherwise (or from a server before it).
    """

    rgb: np.ndarray | None
    depth: np.ndarray | None
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, np.ndarray]
    final_envs: np.ndarray | None = None
    final_rgb: np.ndarray | None = None
    final_depth: np.ndarray | None = None
    timing: dict[str, float] = field(default_factory=dict)
    state: np.ndarray | None = None
    final_state: np.ndarray | None = None
    reset_info: dict[str, np.ndarray] | None = None

    @classmethod
    def from_message(cls, m: dict, arena: "arena_mod.Arena | None" = None) -> "StepResult":
        """Builds the arrays of a decoded reply (:class:`ProtocolError` when it lacks a field);
        frames the reply puts in an arena (``arena_slot``) are read from ``arena``."""
        try:
            return cls._from_message(m, arena)
        except (KeyError, TypeError, AttributeError, ValueError, wire.WireError) as e:
            raise ProtocolError(f"a reset/step reply that is not the protocol's: {type(e).__name__} {e}") from e

    @classmethod
    def _from_message(cls, m: dict, arena: "arena_mod.Arena | None") -> "StepResult":
        obs = m["obs"]
        final = m.get("final_obs")
        arr = lambda d, k: wire.to_array(d[k]) if d and d.get(k) is not None else None  # noqa: E731
        slot = m.get("arena_slot")
        if slot is not None:
            if arena is None:
                raise KeyError("arena_slot in a reply to a group without an arena")
            rgb, depth = arena.frames(int(slot))
        else:
            rgb = arr(obs, "rgb")
            depth = wire.to_array(obs["depth"]) if obs.get("depth") is not None else None
        if rgb is None and obs.get("state") is None:
            raise KeyError("obs has neither rgb nor state")
        return cls(
            rgb=rgb,
            depth=depth,
            reward=wire.to_array(m["reward"]),
            terminated=wire.to_array(m["terminated"]),
            truncated=wire.to_array(m["truncated"]),
            info={k: wire.to_array(v) for k, v in m["info"].items()},
            final_envs=wire.to_array(m["final_envs"]) if m.get("final_envs") is not None else None,
            final_rgb=arr(final, "rgb"),
            final_depth=wire.to_array(final["depth"]) if final and final.get("depth") is not None else None,
            timing=dict(m.get("timing") or {}),
            state=arr(obs, "state"),
            final_state=arr(final, "state"),
            reset_info={k: wire.to_array(v) for k, v in m["reset_info"].items()} if m.get("reset_info") else None,
        )


class Client:
    """A connection to one ECMSim server namespace.

    It declares the liveliness token ``ecmsim/<namespace>/client/<id>``, so the server frees this
    client's groups as soon as the client goes away, even if the process is killed.

    Args:
        endpoints: Endpoint(s) of the server or of a Zenoh router.
        namespace: The server's namespace.
        config_file: Optional Zenoh JSON5 config (TLS, user/password).
        timeout: Seconds before a call fails with :class:`TransportError`.
        shared_memory: Accept large replies through shared memory.

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        endpoints: Sequence[str] | str | None = None,
        namespace: str = "default",
        config_file: str | Path | None = None,
        timeout: float = 30.0,
        shared_memory: bool = True,
    ):
        self.namespace = namespace
        self.timeout = timeout
        self.id = f"py-{secrets.token_hex(8)}"
        try:
            self._session = zenoh.open(zenoh_config(endpoints, config_file, shared_memory))
        except zenoh.ZError as e:
            raise NoServerError(_unreachable(endpoints, config_file, e)) from e
        self._token = self._session.liveliness().declare_token(f"ecmsim/{namespace}/client/{self.id}")
        self._closed = False

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Ends the session (the server frees this client's groups)."""
        if not self._closed:
            self._closed = True
            self._token.undeclare()
            self._session.close()

    def call_raw(self, method: str, payload: bytes = b"") -> bytes:
        """Sends raw bytes to a method; returns the raw reply payload or raises."""
        return self.send_raw(method, payload).wait_raw()

    def send_raw(self, method: str, payload: bytes = b"") -> "Pending":
        """Sends raw bytes to a method and returns at once; :meth:`Pending.wait_raw` reads the
        reply. The server works on the request while the caller does something else."""
        if self._closed:
            raise ECMSimError("the client is closed")
        key = f"ecmsim/{self.namespace}/{method}"
        try:
            replies = self._session.get(key, payload=payload, timeout=self.timeout)
        except zenoh.ZError as e:
            raise TransportError(f"{method}: {zenoh_message(e)}") from e
        return Pending(method, key, replies)

    def call(self, method: str, message: dict | None = None) -> Any:
        """Encodes ``message`` with this client's timeout as its ``timeout_ms`` (so the server
        drops the work once this call has given up), calls ``method`` and decodes the reply."""
        return self.send(method, message).wait()

    def send(self, method: str, message: dict | None = None) -> "Pending":
        """:meth:`call` in two halves: the request goes now, :meth:`Pending.wait` decodes the reply."""
        message = dict(message or {})
        message.setdefault("timeout_ms", max(1, int(self.timeout * 1000)))
        return self.send_raw(method, wire.encode(message))

    def info(self) -> dict:
        """The server's ``info`` (scenes, splits, specs, limits), with a version check."""
        info = _decode("info", self.call_raw("info"))
        if not isinstance(info, dict):
            raise ProtocolError(f"info: the server's reply is a {type(info).__name__}, not a map")
        if info.get("protocol_version") != PROTOCOL_VERSION:
            raise ECMSimError(f"server speaks protocol {info.get('protocol_version')}, this client {PROTOCOL_VERSION}")
        return info

    def ping(self) -> dict:
        """An empty round trip."""
        return _decode("ping", self.call_raw("ping"))

    def create_group(self, num_envs: int, arena: bool = False, **options: Any) -> "Group":
        """Creates an env group (options as in PROTOCOL.md ``create``: split, scenes, width,
        height, depth, observation, max_steps, success_mm, success_deg, seed, autoreset,
        env_offset).

        ``arena=True``: an image group's frames come through an observation arena (PROTOCOL.md
        §3.8) where the server can reach it: read-only views valid until the reply after the
        next one. A server on another host (or one that refuses it) gives replies as without."""
        message = {"client_id": self.id, "num_envs": int(num_envs)}
        message.update({k: v for k, v in options.items() if v is not None})
        shm = None
        if arena and message.get("observation", "images") == "images" and arena_mod.available():
            # The size the server will use: the request's, else its default (info.observation).
            size = {} if "width" in message and "height" in message else self.info()["observation"]
            width, height = (int(message.get(k, size.get(k, 0))) for k in ("width", "height"))
            try:
                shm = arena_mod.Arena(int(num_envs), width, height, message.get("depth", "float32"))
                message["arena"] = str(shm.path)
            except OSError:
                shm = None  # /dev/shm is full (or refuses): replies, as without
        try:
            try:
                created = self.call("create", message)
            except ServerError as e:
                if shm is None or e.code != "arena_unavailable":
                    raise
                shm.close()
                shm = None
                del message["arena"]
                created = self.call("create", message)
        except BaseException:
            if shm is not None:  # any other failure: no file is left behind
                shm.close()
            raise
        if shm is not None and not created.get("arena"):
            shm.close()  # a server that predates arenas: the frames come in its replies
            shm = None
        if shm is not None:
            shm.unlink()  # mapped on both sides now: no file is left behind whoever dies
        group = Group(self, created, shm)
        wanted = options.get("observation") or "images"
        if group.observation != wanted:
            group.close()
            raise ECMSimError(
                f"asked for a {wanted} group, the server made an {group.observation} one: it predates state groups"
            )
        return group

    def env_group(
        self,
        num_envs: int,
        split: str | None,
        scenes: Sequence[str] | None,
        width: int,
        height: int,
        depth: bool,
        max_steps: int | None,
        autoreset: str,
        seed: int = 0,
    ) -> "Group":
        """The group behind an environment: named scenes, else a split; float32 depth or none."""
        return self.create_group(
            num_envs,
            split=None if scenes else split,
            scenes=list(scenes) if scenes else None,
            width=width,
            height=height,
            depth="float32" if depth else "none",
            max_steps=max_steps,
            seed=seed,
            autoreset=autoreset,
        )

    def demos(self, **request: Any) -> dict:
        """A page of demonstrations (PROTOCOL.md ``demos``), tensors as numpy arrays."""
        m = self.call("demos", {k: v for k, v in request.items() if v is not None})
        out = {
            "total": m["total"],
            "start": m["start"],
            "demos": [
                {
                    "scene": d["scene"],
                    "path": d["path"],
                    "poses": wire.to_array(d["poses"]),
                    "actions": wire.to_array(d["actions"]),
                }
                for d in m["demos"]
            ],
        }
        if m.get("obs"):
            out["rgb"] = wire.to_array(m["obs"]["rgb"])
            out["depth"] = wire.to_array(m["obs"]["depth"]) if m["obs"].get("depth") is not None else None
        return out


class Pending:
    """A request on its way: the reply is read (and its error raised) by :meth:`wait`."""

    def __init__(self, method: str, key: str, replies):
        self._method, self._key, self._replies = method, key, replies

    def wait_raw(self) -> bytes:
        """Blocks for the reply; returns its raw payload or raises its error."""
        try:
            reply = next(iter(self._replies), None)
        except zenoh.ZError as e:
            raise TransportError(f"{self._method}: {zenoh_message(e)}") from e
        if reply is None:
            raise NoServerError(f"no server answered {self._key}")
        if reply.ok is not None:
            # One copy out of Zenoh: eclipse-zenoh 1.10's abi3 wheel compiles ZBytes' buffer
            # protocol out (it needs the 3.11 limited API). bytes(ZShm) is a plain copy, where
            # ZBytes.to_bytes zeroes its buffer first: 1.0 against 1.5 ms for a 9 MB step reply.
            payload = reply.ok.payload
            shm = payload.as_shm()
            return bytes(shm) if shm is not None else payload.to_bytes()
        err = reply.err.payload.to_bytes()
        try:
            m = wire.decode(err)
            raise ServerError(str(m["code"]), str(m["message"]))
        except (wire.WireError, KeyError, TypeError):
            # Zenoh's own errors (a timeout) are text; anything else, a hostile reply, is cut short.
            text = zenoh_message(err.decode("utf-8", "replace"))
            raise TransportError(f"{self._method}: {text[:300]}{'…' if len(text) > 300 else ''}") from None

    def wait(self) -> Any:
        """Blocks for the reply and decodes it (:class:`ProtocolError` if it is not MessagePack)."""
        return _decode(self._method, self.wait_raw())


class Group:
    """An env group on the server; a context manager that closes it.

    Attributes:
        id: The group id.
        num_envs: N.
        scenes: The group's scene names (``info["scene"]`` indexes them).
        width, height: Image size.
        depth: ``"float32"``, ``"uint16"`` or ``"none"``.
        depth_scale_mm: mm per unit of uint16 depth.
        autoreset: ``"next_step"``, ``"same_step"`` or ``"disabled"``.
        episode: ``{max_steps, success_mm, success_deg}``.
        observation: ``"images"`` or ``"state"`` (PROTOCOL.md §3.7).
    """

    def __init__(self, client: Client, created: dict, arena: "arena_mod.Arena | None" = None):
        self.client = client
        #: The observation arena the frames come through (None: in replies).
        self.arena = arena
        self.id = created["group"]
        self.num_envs = int(created["num_envs"])
        self.scenes = list(created["scenes"])
        self.width = int(created["width"])
        self.height = int(created["height"])
        self.depth = created["depth"]
        self.depth_scale_mm = float(created["depth_u16_scale_mm"])
        self.autoreset = created["autoreset"]
        self.episode = dict(created["episode"])
        # A server older than state groups leaves the field out: its groups observe images.
        self.observation = created.get("observation", "images")
        #: ``{fx, fy, cx, cy}`` (px, at the group's image size) per scene of ``scenes``.
        self.intrinsics = [dict(k) for k in created.get("intrinsics", [])]
        #: Env ``i`` is seeded as env ``env_offset + i`` (-1: a server older than the field).
        self.env_offset = int(created.get("env_offset", -1))
        self.closed = False
        self._pending: Pending | None = None

    def __enter__(self) -> "Group":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        # Already failing (most often: the server is gone). Freeing the group must not add a
        # second error to the first; a gone client's groups are freed through liveliness anyway.
        with contextlib.suppress(ECMSimError):
            self.close()

    def reset(
        self,
        mask: Sequence[bool] | np.ndarray | None = None,
        seed: int | None = None,
        scenes: Sequence[str] | None = None,
        episodes: Sequence[int] | None = None,
    ) -> StepResult:
        """Starts new episodes in the masked envs (all without a mask).

        Args:
            mask: Which envs to reset (length ``num_envs``); all when absent.
            seed: Reseeds the group (episode counters restart).
            scenes: One scene name per reset env, in env order.
            episodes: One evaluation episode index per reset env (needs ``scenes``): env k then
                starts the canonical evaluation start of episode ``episodes[k]`` of ``scenes[k]``
                under ``seed`` (PROTOCOL.md, "Evaluation episodes"), the start ``ecmsim expert``
                uses too.
        """
        self._idle("reset")
        message: dict[str, Any] = {"group": self.id}
        if mask is not None:
            message["mask"] = [bool(x) for x in np.asarray(mask).reshape(-1)]
        if seed is not None:
            message["seed"] = int(seed)
        if scenes is not None:
            message["scenes"] = list(scenes)
        if episodes is not None:
            message["episodes"] = [int(k) for k in episodes]
        return StepResult.from_message(self.client.call("reset", message), self.arena)

    def step(self, actions: np.ndarray) -> StepResult:
        """Steps every env with one row of 6 actions in [-1, 1] (float32 or float64 ``[N, 6]``)."""
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions: np.ndarray) -> None:
        """Sends a step and returns at once: the server renders while the caller works (on
        another group's observations, say). :meth:`step_wait` gets the result; one step may
        be in flight per group."""
        self._idle("step_async")
        a = np.asarray(actions)
        if a.dtype not in (np.float32, np.float64):
            a = a.astype(np.float32)
        self._pending = self.client.send("step", {"group": self.id, "actions": wire.from_array(a)})

    def step_wait(self) -> StepResult:
        """The result of the step :meth:`step_async` sent."""
        if self._pending is None:
            raise ECMSimError(f"group {self.id}: no step in flight (call step_async first)")
        pending, self._pending = self._pending, None
        return StepResult.from_message(pending.wait(), self.arena)

    def _idle(self, what: str) -> None:
        # A second request beside a step in flight could be served before it.
        if self._pending is not None:
            raise ECMSimError(f"group {self.id}: {what} while a step is in flight (call step_wait first)")

    def expert(self) -> np.ndarray:
        """The expert policy's actions for the current poses (float32 ``[N, 6]``)."""
        self._idle("expert")
        return wire.to_array(self.client.call("expert", {"group": self.id})["actions"])

    def close(self) -> None:
        """Frees the group's envs on the server (idempotent), and its arena."""
        if not self.closed:
            self.closed = True
            try:
                if not self.client._closed:
                    try:
                        self.client.call("close", {"group": self.id})
                    except ServerError as e:
                        if e.code != "unknown_group":
                            raise
            finally:
                if self.arena is not None:
                    self.arena.close()


def discover(
    endpoints: Sequence[str] | str | None = None,
    config_file: str | Path | None = None,
    timeout: float = 3.0,
) -> list[dict]:
    """The live servers an endpoint (a router, or a server) knows of, as ``ecmsim servers`` lists
    them: one dict per server with ``namespace``, ``server_id``, ``free_envs``
    (``limits.max_envs_total − load.envs``) and its full ``info`` (splits, ``split_digests``,
    renderer, limits), sorted by namespace and id.

    A server is live while its liveliness token ``ecmsim/<namespace>/server/<server_id>`` is;
    one whose ``info`` does not come back within ``timeout`` seconds is left out. Raises
    :class:`NoServerError` when the endpoint cannot be reached.
    """
    try:
        session = zenoh.open(zenoh_config(endpoints, config_file, shared_memory=False))
    except zenoh.ZError as e:
        raise NoServerError(_unreachable(endpoints, config_file, e)) from e
    try:
        live: set[tuple[str, str]] = set()
        for reply in session.liveliness().get("ecmsim/*/server/*", timeout=timeout):
            if reply.ok is not None:
                parts = str(reply.ok.key_expr).split("/")
                if len(parts) == 4 and parts[2] == "server":
                    live.add((parts[1], parts[3]))
        found: dict[str, dict] = {}
        for ns in sorted({ns for ns, _ in live}):
            replies = session.get(f"ecmsim/{ns}/info", target=zenoh.QueryTarget.ALL, timeout=timeout)
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    info = wire.decode(reply.ok.payload.to_bytes())
                    sid = info.get("server_id")
                    if info.get("protocol_version") != PROTOCOL_VERSION or (ns, sid) not in live or sid in found:
                        continue
                    free = max(0, info["limits"]["max_envs_total"] - info["load"]["envs"])
                except (wire.WireError, AttributeError, KeyError, TypeError):
                    continue  # not a server's info: a hostile or broken peer is not listed
                found[sid] = {"namespace": ns, "server_id": sid, "free_envs": free, "info": info}
        return sorted(found.values(), key=lambda s: (s["namespace"], s["server_id"]))
    finally:
        session.close()
