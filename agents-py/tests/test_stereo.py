"""Stereo reconstruction end to end: ``ecmsim render --format stereo`` writes a rectified clip in
SCARED's layout, ``ecmsim-stereo`` matches it (OpenCV's SGBM), ``ecmsim reconstruct --stereo``
fuses it; depth against the renderer's own, the trajectory against ground truth with evo; and the
clips a user could get wrong, each refused with its reason and nothing written."""

import json
import shutil
import subprocess

import cv2
import numpy as np
import pytest
from evo.core import metrics
from evo.tools import file_interface

from ecmsim_agents.server import find_ecmsim
from ecmsim_stereo import MatcherConfig, StereoCalibration, StereoClip, StereoError, StereoMatcher
from ecmsim_stereo.cli import main as stereo_main


def ecmsim(*args, check=True):
    return subprocess.run([str(find_ecmsim()), *args], check=check, capture_output=True, text=True)


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    """A generated scene's expert clip as stereo pairs (clean and with image noise) and as RGB-D
    (the renderer's exact depth of the left camera, the reference)."""
    root = tmp_path_factory.mktemp("stereo")
    ecmsim("scenes", "generate", "--count", "1", "--test", "0", "--seed", "11", "--out", str(root / "set"))
    render = ["render", "--scene", str(root / "set" / "scene-000"), "--trajectory", "--width", "320"]
    render += ["--height", "256", "--renderer", "cpu"]
    ecmsim(*render, "--format", "stereo", "--out", str(root / "clean"))
    ecmsim(*render, "--format", "stereo", "--image-noise", "--out", str(root / "noisy"))
    ecmsim(*render, "--format", "tum-rgbd", "--out", str(root / "rgbd"))
    return root


def depth_errors(matched, reference):
    """Relative depth errors of the matched clip's pixels with depth, against the reference clip."""
    errors = []
    for a, b in zip(sorted((matched / "depth").iterdir()), sorted((reference / "depth").iterdir()), strict=True):
        assert a.name == b.name, "frames named by the same timestamps"
        z, truth = (cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float64) / 5.0 for p in (a, b))
        ok = (z > 0) & (truth > 0)
        assert ok.mean() > 0.5, f"{a.name}: {ok.mean():.2f} of the pixels have depth"
        errors.append(np.abs(z - truth)[ok] / truth[ok])
    return np.concatenate(errors)


@pytest.mark.parametrize("kind", ["clean", "noisy"])
def test_stereo_depth_is_within_one_percent_and_the_trajectory_within_a_millimetre(clips, tmp_path, kind):
    assert stereo_main(["depth", str(clips / kind), "--out", str(tmp_path / "rgbd")]) == 0
    summary = json.loads((tmp_path / "rgbd" / "stereo.json").read_text())
    assert summary["matched"] == summary["pairs"] > 3 and summary["vertical_disparity_px"] < 0.5
    errors = depth_errors(tmp_path / "rgbd", clips / "rgbd")
    assert np.median(errors) <= 0.01, np.median(errors)
    # The matched clip's calibration is the renderer's camera.
    k = StereoCalibration.read(clips / kind / "endoscope_calibration.yaml")
    assert (k.fx, k.width, k.height, k.baseline_mm, k.cx_offset) == (250.0, 320, 256, 5.0, 0.0)

    out = ecmsim("reconstruct", "--stereo", str(clips / kind), "--out", str(tmp_path / "scene"), "--json")
    ours = json.loads(out.stdout)
    assert ours["stereo"]["matched"] == summary["pairs"] and ours["skipped"] == 0
    assert ours["trajectory_error"]["ate_rmse_mm"] <= 1.0
    assert "reconstructed from stereo clip" in (tmp_path / "scene" / "scene.toml").read_text()
    # evo, on the TUM files: groundtruth.txt in metres, the scene's trajectory in mm.
    ref = file_interface.read_tum_trajectory_file(str(clips / kind / "groundtruth.txt"))
    ref.scale(1000.0)
    est = file_interface.read_tum_trajectory_file(str(tmp_path / "scene" / "trajectory.txt"))
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    np.testing.assert_allclose(
        ours["trajectory_error"]["ate_rmse_mm"], ape.get_statistic(metrics.StatisticsType.rmse), rtol=1e-3
    )


def test_the_matcher_keeps_what_it_can_trust():
    k = StereoCalibration(fx=250.0, fy=250.0, cx=79.5, cy=63.5, width=160, height=128, baseline_mm=5.0)
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur((rng.random((128, 240)) * 255).astype(np.uint8), (3, 3), 0)
    # A fronto-parallel plane at 50 mm: disparity 25 px everywhere.
    left = np.repeat(texture[:, 40:200, None], 3, axis=2).copy()
    right = np.repeat(texture[:, 65:225, None], 3, axis=2).copy()
    # A flat grey patch (no texture: SGM carries its border's disparity in) and a white one (a
    # highlight) in both images.
    for image, x0 in ((left, 90), (right, 65)):
        image[10:40, x0 : x0 + 30] = 128
        image[80:110, x0 : x0 + 30] = 255
    m = StereoMatcher(k, MatcherConfig(near_mm=20.0, far_mm=250.0))
    z = m.depth_mm(left, right)
    inner = z[:, m.min_disparity + m.num_disparities :]
    good = inner[inner > 0]
    assert good.size > 0.5 * inner.size
    np.testing.assert_allclose(np.median(good), 50.0, rtol=1e-3)
    flat = z[15:35, 95:115]
    assert (flat > 0).mean() > 0.9, "a uniform patch inside a surface keeps its depth"
    np.testing.assert_allclose(flat[flat > 0], 50.0, rtol=0.02, err_msg="a uniform patch gets its border's depth")
    assert np.all(z[78:112, 88:122] == 0), "saturated pixels and their neighbours have no depth"
    with pytest.raises(ValueError, match="matching range"):
        StereoMatcher(k, MatcherConfig(near_mm=300.0, far_mm=250.0))


def test_the_refinement_step_removes_the_sub_pixel_bias():
    """A smooth texture shifted by a non-integer, varying disparity: SGBM's parabola fit leaves
    errors of a tenth of a pixel, one Gauss-Newton step less than half of that."""
    k = StereoCalibration(fx=250.0, fy=250.0, cx=159.5, cy=127.5, width=320, height=256, baseline_mm=5.0)
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur((rng.random((256, 400)) * 255).astype(np.float32), (0, 0), 1.2)
    texture = (texture - texture.min()) / np.ptp(texture) * 255
    xs, ys = np.meshgrid(np.arange(320, dtype=np.float32), np.arange(256, dtype=np.float32))
    truth = (25.3 + 3 * np.sin(ys / 40)).astype(np.float32)
    left, right = (cv2.remap(texture, xs + 40 + shift, ys, cv2.INTER_CUBIC) for shift in (0, truth))
    left, right = (np.repeat(im.clip(0, 255).astype(np.uint8)[..., None], 3, axis=2) for im in (left, right))
    errors = {}
    for steps in (0, 1):
        d = StereoMatcher(k, MatcherConfig(refine_iterations=steps)).disparity(left, right)
        ok = np.isfinite(d)
        assert ok.mean() > 0.7
        errors[steps] = np.median(np.abs(d - truth)[ok])
    assert errors[0] > 0.1 and errors[1] < 0.45 * errors[0], errors


def refused(clip, tmp_path, capsys, match, *extra):
    """The matcher and `ecmsim reconstruct --stereo` both refuse the clip, and write nothing."""
    assert stereo_main(["depth", str(clip), "--out", str(tmp_path / "rgbd"), *extra]) == 2
    err = capsys.readouterr().err
    assert match in err, err
    assert not (tmp_path / "rgbd").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".rgbd.")], "no staging folder left"
    out = ecmsim("reconstruct", "--stereo", str(clip), "--out", str(tmp_path / "scene"), *extra, check=False)
    assert out.returncode != 0 and match in out.stderr, out.stderr
    assert not (tmp_path / "scene").exists()
    return err


def copy(clips, tmp_path, kind="clean"):
    dst = tmp_path / "clip"
    shutil.copytree(clips / kind, dst)
    return dst


def test_pairs_of_different_sizes_are_refused(clips, tmp_path, capsys):
    clip = copy(clips, tmp_path)
    right = clip / "data" / "right_finalpass" / "000002.png"
    cv2.imwrite(str(right), cv2.resize(cv2.imread(str(right)), (160, 128)))
    err = refused(clip, tmp_path, capsys, "must be of one size")
    assert "000002.png is 320×256" in err and "is 160×128" in err


def test_a_missing_calibration_names_the_option(clips, tmp_path, capsys):
    clip = copy(clips, tmp_path)
    (clip / "endoscope_calibration.yaml").unlink()
    refused(clip, tmp_path, capsys, "--calibration FILE")
    # Given with --calibration, the clip is matched.
    calib = str(clips / "clean" / "endoscope_calibration.yaml")
    assert stereo_main(["depth", str(clip), "--out", str(tmp_path / "rgbd"), "--calibration", calib]) == 0


def test_a_rectified_clip_of_smooth_tissue_is_not_refused(tmp_path):
    # Benchmark seed 0's val-005 at 640×512: its smooth tissue gives ORB descriptors with near
    # twins, whose cross-checked matches (tens of pixels off) once outvoted the true ones and had
    # the clip refused as 2.0 px apart vertically. Lowe's ratio test drops them.
    ecmsim(
        "scenes", "generate", "--count", "1", "--test", "0", "--val", "6", "--seed", "0", "--out", str(tmp_path / "set")
    )
    clip = tmp_path / "clip"
    ecmsim("render", "--scene", str(tmp_path / "set" / "val-005"), "--trajectory", "--width", "640", "--height",
           "512", "--renderer", "cpu", "--format", "stereo", "--out", str(clip))  # fmt: skip
    median, matches = StereoClip.open(clip).check_rectified()
    assert median <= 0.5 and matches >= 20, (median, matches)


def test_pairs_that_are_not_rectified_are_refused(clips, tmp_path, capsys):
    clip = copy(clips, tmp_path)
    # The right camera 4 px lower: every point 4 px apart vertically.
    for f in (clip / "data" / "right_finalpass").iterdir():
        cv2.imwrite(str(f), np.roll(cv2.imread(str(f)), 4, axis=0))
    err = refused(clip, tmp_path, capsys, "not rectified")
    assert "4.0 px apart vertically" in err
    # A calibration with a rotation between the cameras is not a rectified pair's either.
    clip2 = tmp_path / "rotated"
    shutil.copytree(clips / "clean", clip2)
    yaml = clip2 / "endoscope_calibration.yaml"
    text = yaml.read_text()
    start = text.index("R: !!opencv-matrix")
    yaml.write_text(text[:start] + text[start:].replace("1.000000000e0", "9.990000000e-1", 1))
    with pytest.raises(StereoError, match="R is not the identity"):
        StereoClip.open(clip2)


def test_an_unreadable_pair_is_skipped_with_its_reason_and_too_many_are_an_error(clips, tmp_path, capsys):
    clip = copy(clips, tmp_path)
    bad = clip / "data" / "left_finalpass" / "000001.png"
    bad.write_bytes(bad.read_bytes()[:100])  # truncated
    assert stereo_main(["depth", str(clip), "--out", str(tmp_path / "rgbd")]) == 0
    err = capsys.readouterr().err
    assert "pair 1 skipped" in err and "000001.png" in err
    summary = json.loads((tmp_path / "rgbd" / "stereo.json").read_text())
    assert summary["matched"] == summary["pairs"] - 1 and summary["skipped"][0]["pair"] == 1
    out = ecmsim("reconstruct", "--stereo", str(clip), "--out", str(tmp_path / "scene"), "--json")
    assert json.loads(out.stdout)["stereo"]["matched"] == summary["pairs"] - 1
    (tmp_path / "strict").mkdir()
    refused(clip, tmp_path / "strict", capsys, "more than --max-skipped", "--max-skipped", "0")
