"""`illc view --web` in a real browser: the printed URL, loaded in headless Chromium (Debian's
`chromium`, installed by scripts/setup.sh), shows the scene's entities, read back from the page's
own viewer; both ports listen on loopback unless widened."""

import base64
import importlib.util
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
import pytest

from ecmsim_agents.server import free_port
from ecmsim_agents.viewer import ViewerError, entities, open_recording, web_url

# The DevTools client of the screenshot script (docs/figures/viewer.png), reused.
_spec = importlib.util.spec_from_file_location(
    "viewer_screenshot", Path(__file__).resolve().parents[2] / "scripts" / "viewer_screenshot.py"
)
viewer_screenshot = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(viewer_screenshot)

# The page keeps rerun's WebHandle as window._handle once the viewer runs; save_recording() is the
# recording it shows, as RRD bytes (it throws while the welcome screen shows no recording).
_SAVE_RECORDING = """(() => {
  const h = window._handle;
  if (!h) return "";
  let b;
  try { b = h.save_recording(); } catch (e) { return "!" + e; }
  let s = "";
  for (let i = 0; i < b.length; i += 0x8000) s += String.fromCharCode.apply(null, b.subarray(i, i + 0x8000));
  return btoa(s);
})()"""

SCENE_ENTITIES = {"/world/cloud", "/world/paths/raw", "/world/paths/smoothed", "/world/paths/resampled",
                  "/world/goal", "/world/goal/image", "/world/goal/image/rgb", "/world/goal/image/depth"}  # fmt: skip


def _listening(pid: int) -> dict[int, set[str]]:
    """Listening TCP ports of process ``pid`` and its children, each with its addresses."""
    out: dict[int, set[str]] = {}
    proc = psutil.Process(pid)
    for p in [proc, *proc.children(recursive=True)]:
        try:
            conns = p.net_connections(kind="tcp")
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        for c in conns:
            if c.status == psutil.CONN_LISTEN:
                out.setdefault(c.laddr.port, set()).add(c.laddr.ip)
    return out


def _other_addresses() -> list[str]:
    """This machine's IPv4 addresses other than loopback."""
    return [a.address for addrs in psutil.net_if_addrs().values() for a in addrs
            if a.family == socket.AF_INET and not a.address.startswith("127.")]  # fmt: skip


def _wait_for_line(log: Path, proc: subprocess.Popen, pattern: str, timeout: float) -> re.Match:
    deadline = time.monotonic() + timeout
    while not (m := re.search(pattern, log.read_text())):
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, f"no line matching {pattern!r}: {log.read_text()}"
        time.sleep(0.3)
    return m


def _wait_until_closed(port: int) -> None:
    """The web viewer's process (a child) ends with the command's: ``port`` is free again."""
    deadline = time.monotonic() + 15
    while any(c.laddr.port == port and c.status == psutil.CONN_LISTEN for c in psutil.net_connections(kind="tcp")):
        assert time.monotonic() < deadline, f"port {port} is still listened on after the viewer ended"
        time.sleep(0.2)


def _recording_in_browser(url: str, timeout: float) -> dict[str, int]:
    """Opens ``url`` in headless Chromium and returns the entities (rows per path) of the recording
    its viewer holds, once it holds the scene's, or the last seen when ``timeout`` passes."""
    assert shutil.which("chromium"), "chromium is missing: scripts/setup.sh installs it"
    with tempfile.TemporaryDirectory() as profile, tempfile.TemporaryDirectory() as tmp:
        chrome, ws = viewer_screenshot.open_chromium(free_port(), (1200, 800), profile, timeout=60)
        try:
            ws.call("Page.enable")
            ws.call("Page.navigate", url=url)
            # A readiness wait: the WebAssembly viewer loads and streams in seconds alone, far more
            # on a loaded 2-core machine.
            deadline = time.monotonic() + timeout
            rows: dict[str, int] = {}
            while time.monotonic() < deadline:
                got = ws.call("Runtime.evaluate", expression=_SAVE_RECORDING, returnByValue=True)["result"]
                data = got.get("value") or ""
                if data and not data.startswith("!"):
                    rrd = Path(tmp) / "shown.rrd"
                    rrd.write_bytes(base64.b64decode(data))
                    try:
                        rows = entities(rrd)
                    except ValueError:  # "no recording store" while the stream starts
                        rows = {}
                    if SCENE_ENTITIES <= set(rows):
                        break
                time.sleep(1.0)
            return rows
        finally:
            chrome.terminate()
            chrome.wait(10)


def test_the_printed_url_opens_the_scene_on_loopback(scene_set, tmp_path):
    port = free_port()
    log = tmp_path / "view.log"
    cmd = [sys.executable, "-m", "ecmsim_agents.illc.cli", "view", "--scene", str(scene_set / "scene-000"), "--web",
           "--port", str(port), "--rate", "2"]  # fmt: skip
    with log.open("w") as err:
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env={**os.environ, "TQDM_DISABLE": "1"})
    try:
        url = _wait_for_line(log, p, r"web viewer on (\S+)", 240)[1]
        assert url.startswith(f"http://127.0.0.1:{port}/?url=")
        # Both ports (web viewer and gRPC) listen on loopback only.
        ports = _listening(p.pid)
        assert ports.get(port) == {"127.0.0.1"} and ports.get(port + 1) == {"127.0.0.1"}, ports
        for address in _other_addresses():
            for q in (port, port + 1):
                with pytest.raises(OSError), socket.create_connection((address, q), timeout=2):
                    pass
        rows = _recording_in_browser(url, timeout=240)
        assert SCENE_ENTITIES <= set(rows), f"the page shows {sorted(rows)}"
        assert any(k.startswith("/world/paths/spta/") for k in rows)
    finally:
        p.terminate()
        p.wait(10)
    _wait_until_closed(port)


def test_bind_widens_both_ports(tmp_path):
    port = free_port()
    script = (
        "import sys, time\n"
        "from ecmsim_agents.viewer import open_recording, web_url\n"
        f"rec = open_recording('bind', None, {port}, bind='0.0.0.0')\n"
        f"print(web_url({port}, '0.0.0.0'), flush=True)\n"
        "time.sleep(600)\n"
    )
    log = tmp_path / "bind.log"
    with log.open("w") as out:
        p = subprocess.Popen([sys.executable, "-c", script], stdout=out, stderr=subprocess.STDOUT)
    try:
        url = _wait_for_line(log, p, r"(http://\S+)", 120)[1]
        host = socket.gethostname()
        assert url.startswith(f"http://{host}:{port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A{port + 1}%2Fproxy"), url
        ports = _listening(p.pid)
        assert ports.get(port) == {"0.0.0.0"} and ports.get(port + 1) == {"0.0.0.0"}, ports
    finally:
        p.terminate()
        p.wait(10)
    _wait_until_closed(port)


def test_the_url_names_the_proxy_and_bind_takes_an_address():
    assert web_url(9090) == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9091%2Fproxy"
    assert web_url(9090, "::1").startswith("http://[::1]:9090/?url=rerun%2Bhttp%3A%2F%2F%5B%3A%3A1%5D%3A9091")
    with pytest.raises(ViewerError, match="--bind localhost: give an IP address"):
        open_recording("bad", None, free_port(), bind="localhost")
