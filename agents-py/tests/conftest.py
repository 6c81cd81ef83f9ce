"""Fixtures: a small generated scene set and a real ``ecmsim serve`` on a free loopback port."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from ecmsim_agents import Client
from ecmsim_agents.server import ServerProcess, find_ecmsim


@pytest.fixture(scope="session")
def scene_set(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("scenes")
    subprocess.run(
        [
            str(find_ecmsim()),
            "scenes",
            "generate",
            "--count",
            "8",
            "--test",
            "2",
            "--val",
            "2",
            "--seed",
            "7",
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
    )
    return out


@pytest.fixture(scope="session")
def server(scene_set, tmp_path_factory):
    log = tmp_path_factory.mktemp("log") / "serve.log"
    with ServerProcess(scene_set, args=("--renderer", "cpu"), log=log) as s:
        yield s


@pytest.fixture
def client(server):
    with Client(server.endpoint, timeout=20.0) as c:
        yield c
