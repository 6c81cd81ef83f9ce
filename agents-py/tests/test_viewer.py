"""rerun recordings (`illc view`, `illc eval --record`) read back with rerun's own reader; the PLY
reader; bad input as one line."""

import socket
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

from ecmsim_agents.illc.cli import main
from ecmsim_agents.server import free_port
from ecmsim_agents.viewer import ViewerError, check_port, entities, read_ply


def test_read_ply_binary_and_ascii(tmp_path):
    head = "ply\nformat {}\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
    head += "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    dtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    v = np.array([(1, 2, 3, 10, 20, 30), (4, 5, 6, 40, 50, 60)], dtype=dtype)
    (tmp_path / "b.ply").write_bytes(head.format("binary_little_endian 1.0").encode() + v.tobytes())
    (tmp_path / "a.ply").write_text(head.format("ascii 1.0") + "1 2 3 10 20 30\n4 5 6 40 50 60\n")
    for name in ("a.ply", "b.ply"):
        xyz, rgb = read_ply(tmp_path / name)
        assert xyz.tolist() == [[1, 2, 3], [4, 5, 6]] and rgb.tolist() == [[10, 20, 30], [40, 50, 60]]
    (tmp_path / "short.ply").write_bytes(head.format("binary_little_endian 1.0").encode() + v.tobytes()[:10])
    with pytest.raises(ViewerError, match="2 vertices announced, 0 present"):
        read_ply(tmp_path / "short.ply")
    (tmp_path / "no.ply").write_text("hello")
    with pytest.raises(ViewerError, match="not a PLY file"):
        read_ply(tmp_path / "no.ply")


def test_view_records_the_scene(scene_set, tmp_path):
    out = tmp_path / "scene.rrd"
    assert main(["view", "--scene", str(scene_set / "scene-000"), "--save", str(out), "--rate", "3"]) == 0
    rows = entities(out)
    assert rows["/world/cloud"] == 1  # one static batch of every point
    for name in ("raw", "smoothed", "resampled"):
        assert rows[f"/world/paths/{name}"] == 1
    assert sorted(k for k in rows if k.startswith("/world/paths/spta/")) == [
        f"/world/paths/spta/{k:02d}" for k in (1, 2, 3)
    ]
    for e in ("/world/goal", "/world/goal/image", "/world/goal/image/rgb", "/world/goal/image/depth"):
        assert rows[e] == 1, e


def test_eval_records_episodes_with_their_outcome(server, tmp_path, capsys):
    out = tmp_path / "eval.rrd"
    argv = ["eval", "--baseline", "expert", "--split", "test", "--episodes", "3", "--preset", "tiny",
            "--server", server.endpoint, "--record", str(out), "--record-episodes", "2"]  # fmt: skip
    assert main(argv) == 0
    rows = entities(out)
    cameras = sorted(k for k in rows if k.endswith("/camera/image/rgb"))
    # 2 test scenes × 2 recorded episodes; the expert always succeeds.
    assert len(cameras) == 4 and all("-success/" in k for k in cameras), cameras
    for k in cameras:
        root = k.removesuffix("/camera/image/rgb")
        frames = rows[k]
        assert frames >= 2 and rows[root + "/camera"] == frames  # the start and each step
        assert rows[root + "/reward"] == frames - 1 and rows[root + "/action"] == frames - 1
        assert rows[root + "/position_error_mm"] == frames and rows[root + "/camera/image/depth"] == frames


def test_view_bad_input_is_one_line(tmp_path, capsys):
    assert main(["view", "--scene", str(tmp_path / "nope"), "--save", str(tmp_path / "x.rrd")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no scene.toml" in err[0]
    assert main(["view", "--scene", str(tmp_path)]) == 2
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ViewerError, match=f"port {port} on 127.0.0.1 is in use"):
            check_port(port)


def test_view_serves_the_bundled_web_viewer(scene_set):
    port = free_port()
    cmd = [sys.executable, "-m", "ecmsim_agents.illc.cli", "view", "--scene", str(scene_set / "scene-000"), "--web",
           "--port", str(port), "--rate", "1"]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        # A readiness wait, not a timing: alone the viewer answers in ≈ 30 s here (imports and the
        # scene), and on a loaded 2-core machine it took more than 60.
        deadline = time.monotonic() + 240
        while True:
            assert p.poll() is None, p.stderr.read()
            try:
                page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2).read().decode()
                break
            except OSError:
                assert time.monotonic() < deadline, "the web viewer never answered"
                time.sleep(0.3)
        assert "<html" in page.lower() and "rerun" in page.lower()
    finally:
        p.terminate()
        p.wait(10)


def test_an_illc_run_records_its_value_and_discriminator_reward(client, server, tmp_path):

    from ecmsim_agents.illc.presets import preset
    from ecmsim_agents.illc.train import train

    run = tmp_path / "run"
    train(preset("tiny").updated({"algo": "illc"}), client, run)
    out = tmp_path / "illc.rrd"
    argv = ["eval", "--run", str(run), "--split", "test", "--episodes", "1", "--server", server.endpoint,
            "--record", str(out), "--record-episodes", "1"]  # fmt: skip
    assert main(argv) == 0
    rows = entities(out)
    roots = sorted(k.removesuffix("/camera") for k in rows if k.endswith("/camera"))
    assert len(roots) == 2  # one episode of each test scene
    for root in roots:
        steps = rows[root + "/action"]
        assert rows[root + "/value"] == steps + 1 and rows[root + "/disc_reward"] == steps


def test_a_run_without_a_policy_is_one_line(tmp_path, capsys):
    for argv in (["eval", "--run", str(tmp_path), "--record", str(tmp_path / "x.rrd"), "--server", "tcp/127.0.0.1:1"],
                 ["plots", "--run", str(tmp_path), "--server", "tcp/127.0.0.1:1"]):  # fmt: skip
        assert main(argv) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "holds no trained policy (no policy.pt)" in err[0], err
