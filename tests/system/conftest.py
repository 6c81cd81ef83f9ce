"""A cluster on loopback, from processes: `ecmsim router`, `ecmsim serve` connected to it, and
trainers (agents-py's `illc train`, or `pool_driver.py`) that find the servers through it.
`ECMSIM_BIN` (default target/release/ecmsim) is the binary; agents-py's `.venv` runs the tests."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest
from ecmsim_agents import NoServerError, discover
from ecmsim_agents.server import free_port

ROOT = Path(__file__).resolve().parents[2]
BIN = os.environ.get("ECMSIM_BIN", str(ROOT / "target" / "release" / "ecmsim"))


@pytest.fixture(scope="session")
def scenes(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("scenes")
    cmd = [BIN, "scenes", "generate", "--count", "8", "--test", "2", "--val", "2", "--seed", "21", "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True)
    return out


class Cluster:
    """A router and the servers connected to it, each a process this test may kill."""

    def __init__(self, scenes: Path, logs: Path):
        self.scenes, self.logs = scenes, logs
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.servers: dict[str, subprocess.Popen] = {}
        self.router = self._spawn("router", [BIN, "router", "--listen", self.endpoint])

    def _spawn(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "a")
        return subprocess.Popen(cmd, stdout=log, stderr=log)

    def serve(self, namespace: str, *args: str) -> None:
        """Starts a server in ``namespace`` (a restart when one ran there) and waits for it."""
        cmd = [BIN, "serve", "--scenes", str(self.scenes), "--listen", f"tcp/127.0.0.1:{free_port()}"]
        cmd += ["--connect", self.endpoint, "--namespace", namespace, "--renderer", "cpu", *args]
        self.servers[namespace] = self._spawn(f"serve-{namespace}", cmd)
        self.wait_for(namespace)

    def wait_for(self, *namespaces: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                if not set(namespaces) - {s["namespace"] for s in discover(self.endpoint, timeout=2.0)}:
                    return
            except NoServerError:  # the router is still starting
                pass
            assert time.monotonic() < deadline, f"{namespaces} never showed up behind {self.endpoint}"
            time.sleep(0.2)

    def kill(self, namespace: str) -> None:
        """Kills a server outright (SIGKILL: no goodbye to its clients)."""
        p = self.servers.pop(namespace)
        p.kill()
        p.wait(10)

    def close(self) -> None:
        for p in [*self.servers.values(), self.router]:
            p.terminate()
        for p in [*self.servers.values(), self.router]:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.fixture
def cluster(scenes, tmp_path):
    c = Cluster(scenes, tmp_path)
    try:
        yield c
    finally:
        c.close()
