"""Where does a trained policy fail? Runs it on a split and reports, for the failed episodes, the
position and rotation errors at the start, at their best point and at the end; optionally hands
the rotation (or the translation) part of every action to the expert, which shows which half of
the motion the policy has not learned (docs/experiments/2026-12-15-benchmark-v1.md, "Diagnostics").

    python agents-py/bench/diagnose.py --server tcp/127.0.0.1:7447 --run out/runs/illc-cpu-seed0 \
        --file prior.pt --split test --episodes 20 [--hybrid expert_rotation|expert_translation]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ecmsim_agents.client import Client
from ecmsim_agents.illc.evaluate import net_policy
from ecmsim_agents.illc.train import load_policy


def run(client: Client, policy, names: list[str], episodes: int, cfg, hybrid: str | None, seed: int) -> np.ndarray:
    """Rows of (start Δp, start Δr, best Δp, best Δr, end Δp, end Δr, success), one per episode."""
    rows = []
    n = min(64, len(names) * episodes)
    with client.create_group(
        n, scenes=names, width=cfg.net.width, height=cfg.net.height, depth="float32" if cfg.net.use_depth else "none"
    ) as g:
        for wave in range(-(-len(names) * episodes // n)):
            scenes = [names[(wave * n + i) % len(names)] for i in range(n)]
            r = g.reset(seed=seed + wave, scenes=scenes)
            start = np.stack([np.array(r.info["position_error_mm"]), np.array(r.info["rotation_error_deg"])], 1)
            best, best_score, end = start.copy(), np.full(n, np.inf), start.copy()
            success, active = np.zeros(n, bool), np.ones(n, bool)
            while active.any():
                a = np.array(policy(r, g), dtype=np.float32)
                if hybrid:
                    e = np.array(g.expert(), dtype=np.float32)
                    part = slice(3, 6) if hybrid == "expert_rotation" else slice(0, 3)
                    a[:, part] = e[:, part]
                a[~active] = 0.0
                r = g.step(a)
                err = np.stack([np.array(r.info["position_error_mm"]), np.array(r.info["rotation_error_deg"])], 1)
                # Closeness to the success region: the larger of Δp / 2 mm and Δr / 5°.
                score = np.maximum(err[:, 0] / 2.0, err[:, 1] / 5.0)
                better = active & (score < best_score)
                best[better], best_score[better] = err[better], score[better]
                done = active & np.array(r.terminated | r.truncated)
                end[done] = err[done]
                success[done] = np.array(r.info["success"])[done] & np.array(r.terminated)[done]
                active &= ~done
            rows.append(np.concatenate([start, best, end, success[:, None]], 1))
    return np.concatenate(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--server", required=True)
    p.add_argument("--run", required=True, type=Path)
    p.add_argument("--file", default="policy.pt", help="policy.pt, or prior.pt for the BC prior")
    p.add_argument("--split", default="test")
    p.add_argument("--episodes", type=int, default=20, help="per scene")
    p.add_argument("--hybrid", choices=["expert_rotation", "expert_translation"])
    p.add_argument("--seed", type=int, default=777)
    args = p.parse_args()
    torch.set_num_threads(2)
    net, cfg = load_policy(args.run, args.file)
    with Client(args.server) as client:
        names = client.info()["splits"][args.split]
        x = run(client, net_policy(net), names, args.episodes, cfg, args.hybrid, args.seed)
    failed = x[x[:, 6] == 0]
    med = np.median(failed, axis=0) if len(failed) else np.full(7, np.nan)
    print(
        f"{args.run}/{args.file} on {args.split} ({args.hybrid or 'policy alone'}): "
        f"{len(x)} episodes, SR {100 * x[:, 6].mean():.1f} %"
    )
    print(
        f"failed episodes ({len(failed)}), medians: start Δp {med[0]:.2f} mm Δr {med[1]:.2f}° | "
        f"best Δp {med[2]:.2f} mm Δr {med[3]:.2f}° | end Δp {med[4]:.2f} mm Δr {med[5]:.2f}°"
    )
    if len(failed):
        print(
            f"  at their best point: Δp < 2 mm in {100 * (failed[:, 2] < 2).mean():.0f} %, "
            f"Δr < 5° in {100 * (failed[:, 3] < 5).mean():.0f} %"
        )


if __name__ == "__main__":
    main()
