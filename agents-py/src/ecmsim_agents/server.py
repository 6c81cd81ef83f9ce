"""Start an ``ecmsim serve`` process on a free loopback port (tests, benchmarks, the main job)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

from .client import Client, ECMSimError


def find_ecmsim() -> Path:
    """The ``ecmsim`` binary: ``$ECMSIM_BIN``, the repository's release build, or ``PATH``."""
    if os.environ.get("ECMSIM_BIN"):
        return Path(os.environ["ECMSIM_BIN"])
    repo = Path(__file__).resolve().parents[3]
    built = repo / "target" / "release" / "ecmsim"
    if built.exists():
        return built
    found = shutil.which("ecmsim")
    if found:
        return Path(found)
    raise FileNotFoundError("no ecmsim binary: build it (cargo build --release) or set ECMSIM_BIN")


def free_port() -> int:
    """A loopback TCP port nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """``ecmsim serve`` as a child process; a context manager that stops it.

    Args:
        scenes: Scene set folder.
        port: Loopback port (default: a free one).
        args: Extra ``ecmsim serve`` arguments.
        log: File for the server's log (default: discarded).
        prefix: A command the server runs under, e.g. ``("taskset", "-c", "1")`` to pin it.
    """

    def __init__(
        self,
        scenes: str | Path,
        port: int | None = None,
        args: tuple[str, ...] = (),
        log: Path | None = None,
        prefix: tuple[str, ...] = (),
    ):
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        # The namespace it serves (`--namespace` among the args), which readiness is checked on.
        self.namespace = args[args.index("--namespace") + 1] if "--namespace" in args[:-1] else "default"
        self._log = open(log, "w") if log else subprocess.DEVNULL
        cmd = [*prefix, str(find_ecmsim()), "serve", "--scenes", str(scenes), "--listen", self.endpoint, *args]
        self.process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self._log)
        try:
            self.wait_ready()
        except BaseException:
            self.stop()  # a server that never answered is not left running
            raise

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Waits until the server answers ``ping``."""
        deadline = time.monotonic() + timeout
        while True:
            if self.process.poll() is not None:
                raise ECMSimError(f"ecmsim serve exited with {self.process.returncode}")
            try:
                with Client(self.endpoint, namespace=self.namespace, timeout=2.0) as c:
                    c.ping()
                    return
            except ECMSimError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 10 s."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self._log is not subprocess.DEVNULL:
            self._log.close()

    def __enter__(self) -> "ServerProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
