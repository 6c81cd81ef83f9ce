"""The device check's dry run (issue 16): `bench/gpu_check.sh` stages 1–2 on this machine's Vulkan
(lavapipe in CI) and its cores, with the local release binary in place of the packed one and this
interpreter for the scale-out. Stage 3 (the paper preset's training) needs minutes of CPU;
docs/benchmarks.md records its dry run."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from conftest import BIN, ROOT


def test_the_gpu_check_runs_here_and_its_parity_holds(tmp_path):
    env = {**os.environ, "ECMSIM_BIN": BIN, "OUT": str(tmp_path), "GPU_CHECK_BATCHES": "16", "GPU_CHECK_STAGES": "2"}
    # Stage 2's scale-out on this machine's two cores, a few steps a configuration.
    env.update(GPU_CHECK_PYTHON=sys.executable, GPU_CHECK_SERVERS="1,2", GPU_CHECK_SCALING_STEPS="20")
    done = subprocess.run(
        ["bash", str(ROOT / "bench" / "gpu_check.sh")], env=env, cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    wgpu = json.loads((tmp_path / "wgpu.json").read_text())
    cpu = json.loads((tmp_path / "cpu.json").read_text())
    assert wgpu["renderer"].startswith("wgpu") and cpu["renderer"].startswith("cpu")
    # The CPU/wgpu parity that --check-parity enforces, at each detail level, and LOD's bounds.
    assert wgpu["parity"]["failures"] == [] and wgpu["parity"]["frames"] == 16
    details = {d["detail"]: d for d in wgpu["details"]}
    assert set(details) == {"exact", "lod"}
    assert all(d["parity"]["failures"] == [] for d in details.values())
    assert details["lod"]["quality"]["failures"] == [] and 0 < details["lod"]["drawn_fraction"] <= 1
    for run in (wgpu, cpu):
        assert [r["batch"] for r in run["one_scene"]] and all(r["median_fps"] > 0 for r in run["one_scene"])
    scaling = json.loads((tmp_path / "scaling.json").read_text())
    assert set(scaling["over_first_count"]) == {"1", "2"} and scaling["envs_per_server"] == 32
    assert all(v > 0 for v in scaling["env_steps_per_s_median"].values())
    assert not (tmp_path / "paper-train.txt").exists(), "stage 3 is off"
