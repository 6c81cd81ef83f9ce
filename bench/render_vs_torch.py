"""Times ECMSim's CPU renderer against a straightforward vectorized PyTorch z-buffer splat on the
same scene and the same poses, in one run, and prints the ratio.

The PyTorch version is what a Python user would write: project all points of all frames with one
batched matmul, then `scatter_reduce(amin)` the depths into a per-frame z-buffer, find the winning
point of each pixel with a second `scatter_reduce(amin)` over point indices, and gather colours.
It does no culling and no hole filling (both favour it: ECMSim does strictly more work per frame).

Usage (needs torch, numpy and plyfile; see bench/requirements.txt):
    python bench/render_vs_torch.py --scenes out/benchmark --batch 64 [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData


def load_points(scene: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """Returns homogeneous positions (4, N) float32 and colours (N, 3) uint8 of a scene."""
    v = PlyData.read(str(scene / "points.ply"))["vertex"]
    xyz = np.stack([v["x"], v["y"], v["z"], np.ones(len(v["x"]))]).astype(np.float32)
    rgb = np.stack([v["red"], v["green"], v["blue"]], axis=1).astype(np.uint8)
    return torch.from_numpy(xyz), torch.from_numpy(rgb)


def splat(points: torch.Tensor, colors: torch.Tensor, rows: torch.Tensor, near: torch.Tensor,
          far: torch.Tensor, width: int, height: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Renders B frames: rows (B, 3, 4) projection rows, near/far (B,). Returns rgb (B, H, W, 3)
    uint8 and depth (B, H, W) float32 (0 = empty)."""
    b, n = rows.shape[0], points.shape[1]
    proj = rows @ points  # (B, 3, N)
    w = proj[:, 2]
    u = torch.floor(proj[:, 0] / w)
    v = torch.floor(proj[:, 1] / w)
    valid = (w >= near[:, None]) & (w <= far[:, None]) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    frame = torch.arange(b).unsqueeze(1).expand(b, n)
    flat = (frame * (height * width) + v.clamp(0, height - 1).long() * width + u.clamp(0, width - 1).long())
    flat, depth_v = flat[valid], w[valid]
    zbuf = torch.full((b * height * width,), float("inf"))
    zbuf.scatter_reduce_(0, flat, depth_v, reduce="amin")
    winner_mask = depth_v == zbuf[flat]
    index = torch.arange(n).unsqueeze(0).expand(b, n)[valid][winner_mask]
    winner = torch.full((b * height * width,), n, dtype=torch.long)
    winner.scatter_reduce_(0, flat[winner_mask], index, reduce="amin")
    padded = torch.cat([colors, torch.zeros(1, 3, dtype=torch.uint8)])
    rgb = padded[winner].view(b, height, width, 3)
    depth = torch.where(torch.isinf(zbuf), torch.zeros_like(zbuf), zbuf).view(b, height, width)
    return rgb, depth


def time_torch(args: argparse.Namespace, doc: dict) -> tuple[float, torch.Tensor]:
    points, colors = load_points(Path(doc["scene"]))
    views = doc["views"][: args.batch]
    rows = torch.tensor([v["rows"] for v in views], dtype=torch.float32)
    near = torch.tensor([v["near"] for v in views])
    far = torch.tensor([v["far"] for v in views])
    w, h = doc["width"], doc["height"]
    splat(points, colors, rows, near, far, w, h)  # warm-up
    times = []
    start = time.perf_counter()
    while len(times) < 5 or time.perf_counter() - start < args.seconds:
        t = time.perf_counter()
        _, depth = splat(points, colors, rows, near, far, w, h)
        times.append(time.perf_counter() - t)
    return args.batch / statistics.median(times), depth


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=Path, required=True, help="scene set folder (manifest.toml)")
    parser.add_argument("--batch", type=int, default=64, help="frames per render call")
    parser.add_argument("--threads", type=int, default=os.cpu_count(), help="torch intra-op threads")
    parser.add_argument("--seconds", type=float, default=3.0, help="minimum seconds per measurement")
    parser.add_argument("--ecmsim", type=Path, default=Path("target/release/ecmsim"), help="ecmsim binary")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory() as tmp:
        views_path = Path(tmp) / "views.json"
        out = subprocess.run(
            [str(args.ecmsim), "bench", "render", "--scenes", str(args.scenes), "--batch", str(args.batch),
             "--renderer", "cpu", "--mixed", "1", "--seconds", str(args.seconds), "--json",
             "--export-views", str(views_path)],
            check=True, capture_output=True, text=True,
        )
        ours = json.loads(out.stdout)
        doc = json.loads(views_path.read_text())
    torch_fps, depth = time_torch(args, doc)
    ecmsim_fps = ours["one_scene"][0]["median_fps"]
    coverage = float((depth > 0).float().mean())
    result = {
        "scene": doc["scene"], "batch": args.batch, "width": doc["width"], "height": doc["height"],
        "torch_threads": args.threads, "torch_version": torch.__version__,
        "torch_fps": round(torch_fps, 1), "ecmsim_fps": round(ecmsim_fps, 1),
        "ratio": round(ecmsim_fps / torch_fps, 2), "torch_coverage": round(coverage, 4),
        "ecmsim_renderer": ours["renderer"],
    }
    print(json.dumps(result, indent=2))
    print(f"ecmsim {ecmsim_fps:.0f} frames/s vs PyTorch {torch_fps:.0f} frames/s: {ecmsim_fps / torch_fps:.1f}x",
          file=sys.stderr)


if __name__ == "__main__":
    main()
