"""``ecmsim-stereo depth CLIP --out RGBD``: a rectified stereo clip matched into an RGB-D clip.

The output is the TUM RGB-D layout that ``ecmsim reconstruct --rgbd`` reads (docs/rgbd.md): the
left images as ``rgb/``, depth from the pair as 16-bit ``depth/`` (0 where the matcher's masks
rejected the pixel), ``rgb.txt``, ``depth.txt``, ``intrinsics.toml``, the clip's ``groundtruth.txt``
as it is, and ``stereo.json`` (the matcher's settings, per-frame valid fractions, skipped pairs,
time). ``ecmsim reconstruct --stereo CLIP`` runs this command, then reconstructs its output.

The clip is checked first (``clip.StereoClip``); a pair whose image cannot be read is skipped with
its reason, and more than ``--max-skipped`` of them is an error. Whatever fails, nothing is left
at ``--out``: the clip is written beside it and renamed into place at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from .clip import StereoClip, StereoError, StereoPair
from .matcher import MatcherConfig, StereoMatcher

#: PNG value of one millimetre of depth (TUM's 5000 per metre).
DEPTH_UNITS_PER_MM = 5.0


def _read(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        what = "missing" if not path.exists() else "not a readable image (corrupt, truncated or of another format)"
        raise OSError(f"{path}: {what}")
    return image


def match_clip(clip: StereoClip, out: Path, config: MatcherConfig, max_skipped: float, workers: int) -> dict:
    """Matches every pair of ``clip`` into the RGB-D clip ``out`` (which must not exist); returns
    the summary written to its stereo.json."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise StereoError(f"{out} exists and is not an empty folder; remove it or choose another --out")
    started = time.perf_counter()
    median_dy, matches = clip.check_rectified()
    calib = clip.calibration
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        for sub in ("rgb", "depth"):
            (staging / sub).mkdir()
        local = threading.local()

        def one(k: int, pair: StereoPair) -> tuple[int, float] | tuple[int, str]:
            matcher = getattr(local, "matcher", None)
            if matcher is None:
                matcher = local.matcher = StereoMatcher(calib, config)
            try:
                left, right = _read(pair.left), _read(pair.right)
            except OSError as e:
                return k, str(e)
            if left.shape != right.shape:
                raise StereoError(
                    f"{pair.left} is {left.shape[1]}×{left.shape[0]} but {pair.right} is "
                    f"{right.shape[1]}×{right.shape[0]}: the two images of a pair must be of one size"
                )
            if left.shape[:2] != (calib.height, calib.width):
                raise StereoError(
                    f"{pair.left} is {left.shape[1]}×{left.shape[0]} but the calibration is for "
                    f"{calib.width}×{calib.height}"
                )
            z = matcher.depth_mm(left, right)
            values = np.rint(z * DEPTH_UNITS_PER_MM)
            values[(values > 65535) | (z <= 0)] = 0
            name = f"{pair.timestamp:.6f}.png"
            if pair.left.suffix.lower() == ".png":
                shutil.copyfile(pair.left, staging / "rgb" / name)
            else:
                cv2.imwrite(str(staging / "rgb" / name), left)
            cv2.imwrite(str(staging / "depth" / name), values.astype(np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 1])
            return k, float((z > 0).mean())

        if workers > 1:
            # Pairs in parallel, one OpenCV thread each: better on few cores than threads in one match.
            cv2.setNumThreads(1)
        with ThreadPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(lambda a: one(*a), enumerate(clip.pairs)))
        kept, skipped = [], []
        for k, r in results:
            if isinstance(r, str):
                print(f"ecmsim-stereo: pair {k} skipped: {r}", file=sys.stderr)
                skipped.append({"pair": k, "message": r})
            else:
                kept.append((k, r))
        if len(skipped) > max_skipped * len(clip.pairs) or not kept:
            raise StereoError(
                f"{len(skipped)} of {len(clip.pairs)} pairs could not be read, more than --max-skipped "
                f"{max_skipped:g} of them; nothing was written"
            )
        lines = {"rgb": ["# color images", "# timestamp filename"], "depth": ["# depth maps", "# timestamp filename"]}
        for k, _ in kept:
            t = clip.pairs[k].timestamp
            for sub in ("rgb", "depth"):
                lines[sub].append(f"{t:.6f} {sub}/{t:.6f}.png")
        for sub, text in lines.items():
            (staging / f"{sub}.txt").write_text("\n".join(text) + "\n")
        if clip.groundtruth is not None:
            shutil.copyfile(clip.groundtruth, staging / "groundtruth.txt")
        (staging / "intrinsics.toml").write_text(
            "# depth_mm = depth PNG value / depth_units_per_mm; 0 = no measurement\n"
            f"depth_units_per_mm = {DEPTH_UNITS_PER_MM}\n\n[intrinsics]\n"
            f"fx = {calib.fx!r}\nfy = {calib.fy!r}\ncx = {calib.cx!r}\ncy = {calib.cy!r}\n"
            f"width = {calib.width}\nheight = {calib.height}\n"
        )
        valid = [v for _, v in kept]
        summary = {
            "clip": str(clip.dir),
            "pairs": len(clip.pairs),
            "matched": len(kept),
            "skipped": skipped,
            "baseline_mm": calib.baseline_mm,
            "vertical_disparity_px": None if median_dy != median_dy else median_dy,
            "rectification_matches": matches,
            "valid_fraction": {"median": float(np.median(valid)), "min": float(np.min(valid))},
            "matcher": {"name": "OpenCV StereoSGBM (3WAY)", "opencv": cv2.__version__, **config.as_dict()},
            "seconds": time.perf_counter() - started,
        }
        (staging / "stereo.json").write_text(json.dumps(summary, indent=2) + "\n")
        if out.exists():
            out.rmdir()
        os.replace(staging, out)
        return summary
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ecmsim-stereo``."""
    p = argparse.ArgumentParser(prog="ecmsim-stereo", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("depth", help="match a rectified stereo clip into an RGB-D clip (TUM layout)")
    d.add_argument("clip", type=Path, help="stereo clip folder (SCARED's layout, docs/rgbd.md)")
    d.add_argument("--out", type=Path, required=True, help="RGB-D clip folder to write (must not exist)")
    d.add_argument("--calibration", type=Path, help="an endoscope_calibration.yaml instead of the clip's own")
    d.add_argument("--near-mm", type=float, default=MatcherConfig.near_mm, help="nearest depth matched (mm)")
    d.add_argument("--far-mm", type=float, default=MatcherConfig.far_mm, help="farthest depth matched (mm)")
    d.add_argument("--max-skipped", type=float, default=0.2, help="fraction of pairs that may be unreadable (skipped)")
    d.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="pairs matched at once")
    d.add_argument("--json", action="store_true", help="print stereo.json's summary on stdout")
    args = p.parse_args(argv)
    try:
        if not 0.0 <= args.max_skipped <= 1.0:
            raise StereoError("--max-skipped must be a fraction in [0, 1]")
        if args.workers < 1:
            raise StereoError("--workers must be at least 1")
        clip = StereoClip.open(args.clip, args.calibration)
        config = MatcherConfig(near_mm=args.near_mm, far_mm=args.far_mm)
        StereoMatcher(clip.calibration, config)  # a bad range fails here, before any work
        summary = match_clip(clip, args.out, config, args.max_skipped, args.workers)
    except (StereoError, ValueError) as e:
        print(f"ecmsim-stereo: error: {e}", file=sys.stderr)
        return 2
    print(
        f"ecmsim-stereo: matched {summary['matched']} of {summary['pairs']} pairs in {summary['seconds']:.1f} s "
        f"({summary['matched'] / summary['seconds']:.1f} pairs/s), {100 * summary['valid_fraction']['median']:.0f} % "
        f"of pixels with depth (median) into {args.out}",
        file=sys.stderr,
    )
    if args.json:
        print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
