"""The server under test: `ECMSIM_ENDPOINT` (and `ECMSIM_NAMESPACE`, default `default`) when set;
otherwise an `ecmsim serve` (`ECMSIM_BIN`, default `target/release/ecmsim`) started here on a
small generated scene set and a free loopback port."""

from __future__ import annotations

import os
import socket
import subprocess
import time
from pathlib import Path

import pytest

from spec import Wire

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def endpoint(tmp_path_factory):
    given = os.environ.get("ECMSIM_ENDPOINT")
    if given:
        yield given
        return
    binary = os.environ.get("ECMSIM_BIN", str(ROOT / "target" / "release" / "ecmsim"))
    scenes = tmp_path_factory.mktemp("scenes")
    subprocess.run(
        [binary, "scenes", "generate", "--count", "4", "--test", "1", "--seed", "11", "--out", str(scenes)],
        check=True,
        capture_output=True,
    )
    ep = f"tcp/127.0.0.1:{_free_port()}"
    log = open(tmp_path_factory.mktemp("log") / "serve.log", "w")
    proc = subprocess.Popen(
        [binary, "serve", "--scenes", str(scenes), "--listen", ep, "--renderer", "cpu"], stdout=log, stderr=log
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, f"the server exited with {proc.returncode}"
            try:
                w = Wire(ep, "default", timeout_s=2.0)
                try:
                    w.call("info")
                    break
                finally:
                    w.close()
            except Exception:  # not up yet: no route, a timeout, no reply
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
        yield ep
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        log.close()


@pytest.fixture(scope="session")
def namespace() -> str:
    return os.environ.get("ECMSIM_NAMESPACE", "default")


@pytest.fixture
def wire(endpoint, namespace):
    w = Wire(endpoint, namespace)
    yield w
    w.close()


@pytest.fixture(scope="session")
def info(endpoint, namespace) -> dict:
    w = Wire(endpoint, namespace)
    try:
        return w.call("info")
    finally:
        w.close()


@pytest.fixture(scope="session")
def split(info) -> str:
    """A non-empty split to draw episodes from (`train` when the server has one)."""
    splits = {k: v for k, v in info["splits"].items() if v}
    assert splits, "the server hosts no non-empty split"
    return "train" if "train" in splits else sorted(splits)[0]
