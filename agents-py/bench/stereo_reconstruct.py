"""Issue 43's stereo targets on a split: each scene's expert clip rendered as a rectified pair
(``ecmsim render --format stereo``, clean or ``--image-noise``) and as RGB-D (the renderer's exact
left depth, the reference), matched (``ecmsim-stereo depth``), and reconstructed
(``ecmsim reconstruct --stereo``, timed end to end, ``--repeat`` times: the median).

    python agents-py/bench/stereo_reconstruct.py --scenes out/benchmark --split test [--noise] [--out DIR]

Per scene and as medians: the depth error relative to depth (median, 90th percentile) on the pixels
the matcher kept, the fraction kept, the ATE of ``reconstruct`` and evo's on the same files, and
frames/s of the whole command (Python's start, matching, ICP and fusion). ``--out`` keeps the
reconstructed scenes and a manifest.toml, a scene set to serve (``bench/reconstructed_set.sh``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import cv2
import numpy as np
from evo.core import metrics
from evo.tools import file_interface

from ecmsim_agents.server import find_ecmsim


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(find_ecmsim()), *args], check=True, capture_output=True, text=True)


def depth_errors(matched: Path, reference: Path) -> tuple[np.ndarray, float]:
    errors, kept = [], []
    for a, b in zip(sorted((matched / "depth").iterdir()), sorted((reference / "depth").iterdir()), strict=True):
        z, truth = (cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float64) / 5.0 for p in (a, b))
        ok = (z > 0) & (truth > 0)
        errors.append(np.abs(z - truth)[ok] / truth[ok])
        kept.append(ok.sum() / max((truth > 0).sum(), 1))
    return np.concatenate(errors), float(np.mean(kept))


def evo_ate(groundtruth: Path, trajectory: Path) -> float:
    ref = file_interface.read_tum_trajectory_file(str(groundtruth))
    ref.scale(1000.0)  # TUM's metres; the scene's trajectory is in mm
    est = file_interface.read_tum_trajectory_file(str(trajectory))
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=Path, default=Path("out/benchmark"))
    p.add_argument("--split", default="test")
    p.add_argument("--noise", action="store_true", help="sensor noise and specular highlights")
    p.add_argument("--baseline-mm", type=float, default=5.0)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--out", type=Path, help="keep the reconstructed scenes here, as a scene set")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    names = tomllib.loads((args.scenes / "manifest.toml").read_text())["splits"][args.split]
    rows = []
    with tempfile.TemporaryDirectory(prefix="stereo-bench-") as tmp:
        tmp = Path(tmp)
        for name in names:
            render = ["render", "--scene", str(args.scenes / name), "--trajectory", "--width", "320"]
            render += ["--height", "256", "--renderer", "cpu"]
            stereo, reference = tmp / f"{name}-stereo", tmp / f"{name}-rgbd"
            noise = ["--image-noise"] if args.noise else []
            run(*render, "--format", "stereo", "--baseline-mm", str(args.baseline_mm), *noise, "--out", str(stereo))
            run(*render, "--format", "tum-rgbd", "--out", str(reference))
            matched = tmp / f"{name}-matched"
            matcher = str(Path(sys.executable).parent / "ecmsim-stereo")
            subprocess.run([matcher, "depth", str(stereo), "--out", str(matched)], check=True, capture_output=True)
            errors, kept = depth_errors(matched, reference)
            seconds, summary = [], None
            scene = (args.out or tmp) / name
            for _ in range(args.repeat):
                shutil.rmtree(scene, ignore_errors=True)
                t = time.perf_counter()
                out = run("reconstruct", "--stereo", str(stereo), "--out", str(scene), "--json")
                seconds.append(time.perf_counter() - t)
                summary = json.loads(out.stdout)
            frames = len(summary["frames"])
            rows.append(
                {
                    "scene": name,
                    "frames": frames,
                    "depth_error_median": float(np.median(errors)),
                    "depth_error_p90": float(np.percentile(errors, 90)),
                    "kept": kept,
                    "ate_mm": summary["trajectory_error"]["ate_rmse_mm"],
                    "evo_ate_mm": evo_ate(stereo / "groundtruth.txt", scene / "trajectory.txt"),
                    "frames_per_s": frames / statistics.median(seconds),
                    "matching_pairs_per_s": summary["stereo"]["matched"] / summary["stereo"]["seconds"],
                }
            )
            r = rows[-1]
            print(
                f"| {name} | {frames} | {100 * r['depth_error_median']:.2f} | {100 * r['depth_error_p90']:.2f} | "
                f"{100 * kept:.0f} | {r['ate_mm']:.3f} | {r['evo_ate_mm']:.3f} | {r['frames_per_s']:.1f} |",
                flush=True,
            )
    if args.out:
        listed = ", ".join(f'"{n}"' for n in names)
        manifest = f"format = 2\nscenes = [{listed}]\n\n[splits]\n{args.split} = [{listed}]\n"
        (args.out / "manifest.toml").write_text(manifest)
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0] if k != "scene"}
    total = sum(r["frames"] for r in rows) / sum(r["frames"] / r["frames_per_s"] for r in rows)
    print(
        f"| **median** | {med['frames']:.0f} | {100 * med['depth_error_median']:.2f} | "
        f"{100 * med['depth_error_p90']:.2f} | {100 * med['kept']:.0f} | {med['ate_mm']:.3f} | "
        f"{med['evo_ate_mm']:.3f} | {med['frames_per_s']:.1f} |"
    )
    print(f"all frames over all time: {total:.1f} frames/s; matching alone: {med['matching_pairs_per_s']:.1f} pairs/s")
    if args.json:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
