"""rerun recordings of what the robot sees: a scene (its coloured cloud, the raw, smoothed and
resampled expert paths, a sample of SPTA paths, the goal camera as a frustum with its RGB-D) and
evaluation rollouts (the camera at each step, its RGB and depth, the action, the reward, the
position and rotation errors, and for a learned policy its value), on a ``step`` timeline.

The paths and the goal's images come from the ``ecmsim`` binary (``plot-trajectories --tum``,
``render --trajectory --format tum-rgbd``), so they are exactly what the simulator uses.
World units are millimetres; cameras are OpenCV frames (x right, y down, z forward).
"""

from __future__ import annotations

import atexit
import ipaddress
import os
import shutil
import socket
import subprocess
import tempfile
import time
import tomllib
from pathlib import Path
from urllib.parse import quote

import numpy as np

from .server import find_ecmsim


class ViewerError(Exception):
    """A scene, recording or port that cannot be used, said in one line."""


_PLY_TYPES = {"float": "f4", "float32": "f4", "double": "f8", "float64": "f8", "uchar": "u1", "uint8": "u1",
              "char": "i1", "int8": "i1", "ushort": "u2", "uint16": "u2", "short": "i2", "int16": "i2",
              "uint": "u4", "uint32": "u4", "int": "i4", "int32": "i4"}  # fmt: skip


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """The vertices of a PLY file: float32 ``[N, 3]`` positions and uint8 ``[N, 3]`` colours
    (None without ``red``/``green``/``blue``); binary little-endian or ASCII."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise ViewerError(f"{path}: {e.strerror or e}") from e
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply") or end < 0:
        raise ViewerError(f"{path}: not a PLY file (no 'ply' ... 'end_header')")
    header = data[:end].decode("ascii", "replace").splitlines()
    fmt, count, props, current = None, 0, [], None
    for line in header:
        words = line.split()
        if words[:1] == ["format"]:
            fmt = words[1]
        elif words[:1] == ["element"]:
            current = words[1]
            if current == "vertex":
                count = int(words[2])
        elif words[:1] == ["property"] and current == "vertex":
            if words[1] == "list" or words[1] not in _PLY_TYPES:
                raise ViewerError(f"{path}: vertex property {' '.join(words[1:])} is not supported")
            props.append((words[2], _PLY_TYPES[words[1]]))
    body = data[end + len(b"end_header\n") :]
    names = [n for n, _ in props]
    if not {"x", "y", "z"} <= set(names):
        raise ViewerError(f"{path}: the vertices have no x, y, z")
    if fmt == "binary_little_endian":
        dtype = np.dtype([(n, "<" + t) for n, t in props])
        if len(body) < count * dtype.itemsize:
            raise ViewerError(f"{path}: {count} vertices announced, {len(body) // dtype.itemsize} present")
        v = np.frombuffer(body, dtype, count)
        col = lambda n: v[n]  # noqa: E731
    elif fmt == "ascii":
        rows = np.loadtxt(body.decode("ascii").splitlines()[:count], ndmin=2)
        col = lambda n: rows[:, names.index(n)]  # noqa: E731
    else:
        raise ViewerError(f"{path}: PLY format {fmt!r} is not supported (binary_little_endian, ascii)")
    xyz = np.stack([col("x"), col("y"), col("z")], axis=1).astype(np.float32)
    rgb = None
    if {"red", "green", "blue"} <= set(names):
        rgb = np.stack([col("red"), col("green"), col("blue")], axis=1).astype(np.uint8)
    return xyz, rgb


def read_tum(path: Path) -> np.ndarray:
    """The poses of a TUM file, float64 ``[N, 7]`` (tx ty tz qx qy qz qw)."""
    rows = np.loadtxt(path, comments="#", ndmin=2)
    if rows.shape[1] != 8:
        raise ViewerError(f"{path}: expected 8 columns (timestamp tx ty tz qx qy qz qw), found {rows.shape[1]}")
    return rows[:, 1:]


LOOPBACK = "127.0.0.1"


def _family(bind: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in bind else socket.AF_INET


def check_port(port: int, bind: str = LOOPBACK) -> None:
    """Raises :class:`ViewerError` naming ``port`` when it cannot be listened on at ``bind`` (in use)."""
    with socket.socket(_family(bind)) as s:
        try:
            s.bind((bind, port))
        except OSError as e:
            raise ViewerError(f"port {port} on {bind} is in use ({e.strerror}): give another with --port") from e


def _host(bind: str) -> str:
    """The host a browser reaches ``bind`` by: the address itself, or this machine's name for a
    wildcard (``0.0.0.0``, ``::``)."""
    if bind in ("0.0.0.0", "::"):
        return socket.gethostname()
    return f"[{bind}]" if ":" in bind else bind


def web_url(web_port: int, bind: str = LOOPBACK) -> str:
    """The address that opens the served recording: the web viewer on ``web_port`` with the gRPC
    proxy on the next port in its ``url`` query (the bare page shows rerun's welcome screen)."""
    proxy = f"rerun+http://{_host(bind)}:{web_port + 1}/proxy"
    return f"http://{_host(bind)}:{web_port}/?url={quote(proxy, safe='')}"


_children: list[subprocess.Popen] = []


@atexit.register
def _end_children() -> None:
    for p in _children:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def _rerun_binary() -> str:
    """The ``rerun`` binary rerun-sdk ships (its ``rerun_cli`` package), as ``rerun`` finds it."""
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / "rerun"
    if not exe.is_file():
        raise ViewerError(f"rerun-sdk's rerun binary is missing ({exe}): reinstall rerun-sdk")
    return str(exe)


def _serve_web_viewer(bind: str, port: int, proxy: str) -> None:
    """Serves rerun's bundled web viewer on ``bind:port`` with the ``rerun`` binary: the SDK's own
    ``serve_web_viewer`` binds every interface and takes no address, the binary takes ``--bind``.
    The child ends with this process (at exit, or through ``setpriv --pdeathsig`` when it dies)."""
    cmd = [_rerun_binary(), "--serve-web", "--bind", bind, "--web-viewer-port", str(port), proxy]
    if setpriv := shutil.which("setpriv"):
        cmd = [setpriv, "--pdeathsig", "TERM", "--", *cmd]
    log = tempfile.TemporaryFile()
    p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
    _children.append(p)
    probe = LOOPBACK if bind in ("0.0.0.0", "::") else bind
    deadline = time.monotonic() + 30
    while True:
        try:
            socket.create_connection((probe, port), timeout=1).close()
            return
        except OSError:
            pass
        if p.poll() is not None or time.monotonic() > deadline:
            if p.poll() is None:
                p.kill()
            log.seek(0)
            last = [line for line in log.read().decode(errors="replace").splitlines() if line.strip()][-1:]
            raise ViewerError(f"rerun's web viewer did not start on {bind}:{port}: {' '.join(last) or 'no output'}")
        time.sleep(0.1)


def open_recording(name: str, save: Path | None, web_port: int | None, bind: str = LOOPBACK):
    """A rerun recording stream saved to ``save``, or served with rerun's bundled web viewer on
    ``web_port`` and gRPC on the next port, both bound to ``bind`` (loopback unless widened, e.g.
    ``0.0.0.0``); :func:`web_url` opens it. Nothing is fetched at run time."""
    import rerun as rr

    rec = rr.RecordingStream("ecmsim", recording_id=name)
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(save)
    elif web_port is not None:
        try:
            ipaddress.ip_address(bind)
        except ValueError:
            raise ViewerError(f"--bind {bind}: give an IP address, e.g. 127.0.0.1 or 0.0.0.0") from None
        check_port(web_port, bind)
        check_port(web_port + 1, bind)
        # The viewer's gRPC-web calls carry the page's origin; the server allows localhost's, and
        # the web viewer's port on any host for a wider bind.
        sink = rr.GrpcServerSink(bind_ip=bind, port=web_port + 1, cors_allow_origin=[f"http://*:{web_port}"])
        rec.set_sinks(sink)
        _serve_web_viewer(bind, web_port, f"rerun+http://{_host(bind)}:{web_port + 1}/proxy")
    else:
        raise ViewerError("give --save FILE.rrd or --web")
    return rec


def _camera(rec, path: str, pose: np.ndarray, k: dict, size: tuple[int, int], color=None) -> None:
    """A camera at ``pose`` (TUM row) as a pinhole frustum under ``path``."""
    import rerun as rr

    rec.log(path, rr.Transform3D(translation=pose[:3], quaternion=rr.Quaternion(xyzw=pose[3:])))
    w, h = size
    mat = [[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]]
    rec.log(path + "/image", rr.Pinhole(image_from_camera=mat, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF,
                                         image_plane_distance=8.0, color=color))  # fmt: skip


def _scaled(k: dict, full: tuple[int, int], size: tuple[int, int]) -> dict:
    """Intrinsics of a ``full``-sized image at ``size`` (pixel-centre aware, as the simulator)."""
    sx, sy = size[0] / full[0], size[1] / full[1]
    return {"fx": k["fx"] * sx, "fy": k["fy"] * sy, "cx": (k["cx"] + 0.5) * sx - 0.5, "cy": (k["cy"] + 0.5) * sy - 0.5}


def _scene_blueprint(path: np.ndarray):
    """The 3-D view from beside the expert path and a little above it, looking slightly down (as
    `ecmsim plot-trajectories` draws it), beside the goal camera's RGB and depth."""
    import rerun.blueprint as rrb

    up = np.array([0.0, 0.0, 1.0])
    start, end, centre = path[0], path[-1], path.mean(axis=0)
    along = end - start
    along = along / n if (n := np.linalg.norm(along)) > 1e-6 else np.array([1.0, 0.0, 0.0])
    side = np.cross(along, up)
    side = side / n if (n := np.linalg.norm(side)) > 1e-6 else np.array([0.0, 1.0, 0.0])
    reach = max(float(np.linalg.norm(end - start)), 4.0) * 2.2 + 6.0
    eye = rrb.EyeControls3D(position=centre + side * reach + up * reach * 0.6,
                            look_target=centre - up * reach * 0.3, eye_up=up)  # fmt: skip
    return rrb.Blueprint(
        rrb.Horizontal(
            # The goal's depth stays in its 2-D view (back-projected it would hide the cloud).
            rrb.Spatial3DView(
                origin="/world",
                contents=["+ /world/**", "- /world/goal/image/depth"],
                name="scene, paths, goal camera",
                eye_controls=eye,
            ),  # fmt: skip
            rrb.Vertical(
                rrb.Spatial2DView(origin="/world/goal/image", contents="/world/goal/image/rgb", name="goal RGB"),
                rrb.Spatial2DView(origin="/world/goal/image", contents="/world/goal/image/depth", name="goal depth"),
            ),
            column_shares=[2, 1],
        ),
        collapse_panels=True,
    )


def record_scene(rec, scene: Path, rate: int = 8, seed: int = 0, size: tuple[int, int] = (160, 128)) -> dict:
    """Logs a scene: cloud, paths (``world/paths/{raw,smoothed,resampled,spta/K}``), and the goal
    camera ``world/goal`` with its RGB and depth. Returns counts of what was logged."""
    import rerun as rr
    from PIL import Image

    scene = Path(scene)
    if not (scene / "scene.toml").is_file():
        raise ViewerError(f"{scene}: not a scene folder (no scene.toml)")
    meta = tomllib.loads((scene / "scene.toml").read_text())
    k_full = meta["intrinsics"]
    full = (int(k_full["width"]), int(k_full["height"]))
    xyz, rgb = read_ply(scene / "points.ply")
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("world/cloud", rr.Points3D(xyz, colors=rgb, radii=0.15), static=True)
    exe = str(find_ecmsim())
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        cmd = [exe, "plot-trajectories", "--scene", str(scene), "--rate", str(rate), "--seed", str(seed),
               "--out", str(t / "paths.png"), "--tum", str(t / "paths")]  # fmt: skip
        for c in (cmd, [exe, "render", "--scene", str(scene), "--trajectory", "--format", "tum-rgbd",
                        "--width", str(size[0]), "--height", str(size[1]), "--out", str(t / "clip")]):  # fmt: skip
            r = subprocess.run(c, capture_output=True, text=True)
            if r.returncode:
                raise ViewerError(f"{scene}: {' '.join(c[1:3])} failed: {r.stderr.strip().splitlines()[-1:]}")
        colours = {"raw": [255, 40, 40], "smoothed": [255, 230, 0], "resampled": [40, 230, 60]}
        paths = {}
        for name, colour in colours.items():
            paths[name] = read_tum(t / "paths" / f"{name}.txt")
            rec.log(f"world/paths/{name}", rr.LineStrips3D([paths[name][:, :3]], colors=[colour], radii=0.12),
                    static=True)  # fmt: skip
        spta = sorted((t / "paths").glob("spta-*.txt"))
        for f in spta:
            rec.log(f"world/paths/spta/{f.stem[5:]}", rr.LineStrips3D([read_tum(f)[:, :3]], colors=[[70, 140, 255]],
                                                                       radii=0.06), static=True)  # fmt: skip
        clip = t / "clip"
        units = tomllib.loads((clip / "intrinsics.toml").read_text())["depth_units_per_mm"]
        last_rgb = sorted((clip / "rgb").glob("*.png"))[-1]
        last_depth = sorted((clip / "depth").glob("*.png"))[-1]
        goal_rgb = np.array(Image.open(last_rgb).convert("RGB"))
        goal_depth = np.array(Image.open(last_depth)).astype(np.float32) / units
    goal = paths["raw"][-1]
    rec.send_blueprint(_scene_blueprint(paths["raw"][:, :3]))
    _camera(rec, "world/goal", goal, _scaled(k_full, full, size), size, color=[255, 255, 255])
    rec.log("world/goal/image/rgb", rr.Image(goal_rgb), static=True)
    rec.log("world/goal/image/depth", rr.DepthImage(goal_depth, meter=1.0), static=True)
    return {"points": len(xyz), "paths": {k: len(v) for k, v in paths.items()}, "spta": len(spta)}


class EpisodeRecorder:
    """Buffers the steps of the recorded episodes and logs each one when it ends, under
    ``episodes/<scene>/<episode>-<success|failure>/`` (the outcome is part of the path), its
    steps on the ``step`` timeline: the camera frustum, RGB, depth, action, reward, Δp, Δr and
    the value and the discriminator's reward when the run has them. ``per_scene``: episodes
    0..per_scene-1 of each scene."""

    def __init__(self, rec, per_scene: int = 2):
        self.rec, self.per_scene = rec, per_scene
        self._open: dict[int, tuple[str, int, list[dict]]] = {}
        #: The entity path of every episode logged, in order.
        self.logged: list[str] = []

    def start(self, env: int, scene: str, episode: int) -> bool:
        """Env ``env`` starts ``episode`` of ``scene``; returns whether it is recorded."""
        self._open.pop(env, None)
        if episode < self.per_scene:
            self._open[env] = (scene, episode, [])
        return env in self._open

    def add(self, env: int, **step) -> None:
        """One state of env ``env`` (ignored when its episode is not recorded): ``pose`` (TUM
        row), ``rgb``, ``depth`` (mm, or None), ``intrinsics`` ``{fx, fy, cx, cy}``, and the
        scalars that apply: ``action`` [6], ``reward``, ``position_error_mm``,
        ``rotation_error_deg``, ``value``, ``disc_reward``."""
        if env in self._open:
            self._open[env][2].append(step)

    def end(self, env: int, success: bool) -> None:
        """Env ``env``'s episode ended: it is logged, its outcome in its path."""
        import rerun as rr

        if env not in self._open:
            return
        scene, episode, steps = self._open.pop(env)
        root = f"episodes/{scene}/{episode}-{'success' if success else 'failure'}"
        self.logged.append(root)
        for t, s in enumerate(steps):
            self.rec.set_time("step", sequence=t)
            size = (s["rgb"].shape[1], s["rgb"].shape[0])
            _camera(self.rec, f"{root}/camera", s["pose"], s["intrinsics"], size)
            self.rec.log(f"{root}/camera/image/rgb", rr.Image(s["rgb"]))
            if s.get("depth") is not None:
                self.rec.log(f"{root}/camera/image/depth", rr.DepthImage(s["depth"], meter=1.0))
            for name in ("reward", "position_error_mm", "rotation_error_deg", "value", "disc_reward"):
                if s.get(name) is not None:
                    self.rec.log(f"{root}/{name}", rr.Scalars(float(s[name])))
            if s.get("action") is not None:
                self.rec.log(f"{root}/action", rr.Scalars(np.asarray(s["action"], np.float64)))
        self.rec.flush()

    def close(self) -> None:
        """Writes out and ends the recording."""
        self.rec.flush()
        self.rec.disconnect()


def entities(path: Path) -> dict[str, int]:
    """Rows per entity path in a recording (``.rrd``), read back with rerun's own reader."""
    import rerun.chunk as chunk

    rows: dict[str, int] = {}
    for c in chunk.RrdReader(str(path)).stream():
        rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    return rows
