"""A screenshot of a page in headless Chromium (Debian's `chromium`), after waiting in real time:
the rerun web viewer needs seconds to load its WebAssembly and stream a recording, which
`chromium --screenshot` does not wait for. Drives Chromium over the DevTools protocol with a
minimal WebSocket client (the standard library only).

    python scripts/viewer_screenshot.py URL OUT.png [--wait 40] [--size 1400x900]
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import socket
import subprocess
import tempfile
import time
import urllib.request


class Socket:
    """Just enough of RFC 6455 for the DevTools protocol: masked text frames out, frames in."""

    def __init__(self, url: str):
        host, rest = url.removeprefix("ws://").split("/", 1)
        h, p = host.split(":")
        self.s = socket.create_connection((h, int(p)), timeout=120)
        key = base64.b64encode(os.urandom(16)).decode()
        self.s.sendall(f"GET /{rest} HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                       f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode())  # fmt: skip
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.s.recv(1)
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise SystemExit(f"no WebSocket upgrade: {head[:200]!r}")
        self.n = 0

    def _read(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = self.s.recv(n - len(out))
            if not chunk:
                raise SystemExit("DevTools closed the connection")
            out += chunk
        return out

    def call(self, method: str, **params) -> dict:
        """Sends one DevTools command and returns its result (events in between are skipped)."""
        self.n += 1
        data = json.dumps({"id": self.n, "method": method, "params": params}).encode()
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + n.to_bytes(2, "big"))
        self.s.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))
        while True:
            b0, b1 = self._read(2)
            size = b1 & 0x7F
            if size == 126:
                size = int.from_bytes(self._read(2), "big")
            elif size == 127:
                size = int.from_bytes(self._read(8), "big")
            payload = self._read(size)
            if b0 & 0x0F == 1:
                msg = json.loads(payload)
                if msg.get("id") == self.n:
                    if "error" in msg:
                        raise SystemExit(f"{method}: {msg['error']}")
                    return msg["result"]


def open_chromium(port: int, size: tuple[int, int], profile: str, timeout: float = 30.0):
    """Headless Chromium on a blank page with its DevTools on ``port``: ``(process, Socket)`` to the
    page, once DevTools answers (SystemExit after ``timeout`` s). The caller ends the process."""
    chrome = subprocess.Popen(
        ["chromium", "--headless=new", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
         "--ignore-gpu-blocklist", f"--window-size={size[0]},{size[1]}", f"--remote-debugging-port={port}",
         f"--user-data-dir={profile}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + timeout
    while True:
        try:
            pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2))
            page = next(p for p in pages if p["type"] == "page")
            return chrome, Socket(page["webSocketDebuggerUrl"])
        except (OSError, StopIteration):
            if time.monotonic() > deadline:
                chrome.kill()
                raise SystemExit("chromium's DevTools never answered") from None
            time.sleep(0.3)


def main() -> None:
    """Opens the page, waits, writes the screenshot."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--wait", type=float, default=40.0, help="seconds to wait after loading")
    ap.add_argument("--size", default="1400x900")
    ap.add_argument("--port", type=int, default=9333)
    a = ap.parse_args()
    w, h = (int(x) for x in a.size.split("x"))
    chrome, ws = open_chromium(a.port, (w, h), tempfile.mkdtemp())
    try:
        ws.call("Page.enable")
        ws.call(
            "Emulation.setDeviceMetricsOverride",
            width=w,
            height=h,
            deviceScaleFactor=1,
            mobile=False,
        )
        ws.call("Page.navigate", url=a.url)
        time.sleep(a.wait)
        shot = ws.call("Page.captureScreenshot", format="png")
        with open(a.out, "wb") as f:
            f.write(base64.b64decode(shot["data"]))
        print(f"wrote {a.out} ({a.url} after {a.wait:.0f} s)")
    finally:
        chrome.terminate()
        chrome.wait(10)


if __name__ == "__main__":
    main()
