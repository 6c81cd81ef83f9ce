"""A trainer's loop over a pool, reduced to what the system tests check: it steps ``--envs`` envs
spread over the servers behind a router with zero actions (episodes that never end on their own)
and writes one JSON line per step: each env's server and group, pose, and the ``server_lost`` /
``moved`` / ``reset`` flags. It stops when the file ``--stop`` appears, or after ``--seconds``."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from ecmsim_agents.pool import GroupPool


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("router")
    p.add_argument("--envs", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stop", type=Path, required=True)
    p.add_argument("--seconds", type=float, default=180.0)
    a = p.parse_args()
    opts = dict(width=16, height=16, seed=a.seed, autoreset="next_step", max_steps=1024)
    log = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
    with GroupPool(a.router, a.envs, split="train", grace=60, rebalance_every=0.5, log=log, **opts) as pool:
        r = pool.reset()
        zero = np.zeros((a.envs, 6), np.float32)
        t0, step = time.monotonic(), 0
        while not a.stop.exists() and time.monotonic() - t0 < a.seconds:
            where = []
            for k, g in enumerate(pool.groups):
                s = pool.servers[k]
                where += [[s["namespace"], s["server_id"], None if g is None else g.id]] * pool.sizes[k]
            line = {
                "step": step,
                "where": where,
                "pose": np.round(r.info["pose"], 6).tolist(),
                **{k: r.info[k].tolist() for k in ("server_lost", "moved", "reset")},
            }
            print(json.dumps(line), flush=True)
            r = pool.step(zero)
            step += 1
        print(json.dumps({"done": True, "lost": pool.lost_servers, "moves": pool.moves}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
