"""``ecmsim reconstruct``'s trajectory error, cross-checked with evo (a maintained trajectory
tool) on the TUM files themselves, so that the number is not only our own arithmetic."""

import json
import subprocess

import numpy as np
import pytest
from evo.core import metrics
from evo.tools import file_interface

from ecmsim_agents.server import find_ecmsim


@pytest.mark.parametrize("noise", [False, True])
def test_reconstruction_ate_agrees_with_evo(tmp_path, noise):
    ecmsim = str(find_ecmsim())
    run = lambda *a: subprocess.run([ecmsim, *a], check=True, capture_output=True, text=True)  # noqa: E731
    run("scenes", "generate", "--count", "1", "--test", "0", "--seed", "11", "--out", str(tmp_path / "set"))
    clip, scene = tmp_path / "clip", tmp_path / "rebuilt"
    args = ["render", "--scene", str(tmp_path / "set" / "scene-000"), "--trajectory", "--format", "tum-rgbd"]
    args += ["--width", "320", "--height", "256", "--renderer", "cpu", "--out", str(clip)]
    run(*args, *(["--depth-noise"] if noise else []))
    ours = json.loads(run("reconstruct", "--rgbd", str(clip), "--out", str(scene), "--json").stdout)
    ours_ate = ours["trajectory_error"]["ate_rmse_mm"]
    assert ours_ate <= (2.0 if noise else 0.5)

    # groundtruth.txt is in metres, as TUM defines it; a scene's trajectory.txt is in mm.
    ref = file_interface.read_tum_trajectory_file(str(clip / "groundtruth.txt"))
    ref.scale(1000.0)
    est = file_interface.read_tum_trajectory_file(str(scene / "trajectory.txt"))
    assert est.num_poses == ref.num_poses
    est.align(ref, correct_scale=False)  # Umeyama, as `evo_ape tum … --align`
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    evo_ate = ape.get_statistic(metrics.StatisticsType.rmse)
    np.testing.assert_allclose(ours_ate, evo_ate, rtol=1e-3, atol=1e-5)
