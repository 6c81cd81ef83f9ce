"""Scale-out on one machine: env-steps/s of one trainer over a pool of 1 or 2 servers, each server
pinned to its own core with ``taskset``, behind an ``ecmsim router``; and the router's cost
against a direct connection to one server.

    python agents-py/bench/pool_scaling.py --scenes out/benchmark [--envs 32] [--steps 200]

Each configuration steps random actions (no policy: the trainer's side is only the protocol)
for ``--steps`` steps after ``--warmup``; the medians of ``--repeats`` runs are printed, with the
ratio of 2 servers to 1, measured in the same run. Needs ``taskset`` and at least 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np

from ecmsim_agents import Client, NoServerError, discover
from ecmsim_agents.pool import GroupPool
from ecmsim_agents.server import find_ecmsim, free_port


def start(cmd: list[str], core: int | None) -> subprocess.Popen:
    prefix = ["taskset", "-c", str(core)] if core is not None else []
    return subprocess.Popen(prefix + cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def wait_servers(router: str, n: int, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            if len(discover(router, timeout=1.0)) >= n:
                return
        except NoServerError:  # the router is not listening yet
            pass
        if time.monotonic() > deadline:
            raise SystemExit(f"{n} servers did not join {router}")
        time.sleep(0.3)


def steps_per_s(group, envs: int, steps: int, warmup: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    group.reset(seed=seed)
    for _ in range(warmup):
        group.step(rng.uniform(-1, 1, (envs, 6)).astype(np.float32))
    t = time.perf_counter()
    for _ in range(steps):
        group.step(rng.uniform(-1, 1, (envs, 6)).astype(np.float32))
    return envs * steps / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=Path, required=True)
    ap.add_argument("--split", default="train")
    ap.add_argument("--envs", type=int, default=32)
    ap.add_argument("--width", type=int, default=80)
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        raise SystemExit("needs at least 2 cores")
    exe = str(find_ecmsim())
    router = f"tcp/127.0.0.1:{free_port()}"
    procs = [start([exe, "router", "--listen", router], None)]
    opts = dict(width=args.width, height=args.height, depth="float32", seed=1)
    results: dict[str, list[float]] = {"1 server": [], "2 servers": [], "direct": [], "via router": []}
    try:
        direct = [f"tcp/127.0.0.1:{free_port()}" for _ in range(2)]
        for k in range(2):
            serve = [exe, "serve", "--scenes", str(args.scenes), "--listen", direct[k], "--connect", router]
            procs.append(start([*serve, "--namespace", f"s{k}", "--renderer", "cpu"], cores[k]))
        wait_servers(router, 2)
        for _ in range(args.repeats):
            # One server: a pool restricted to s0 is a plain group on it, through the router.
            with Client(router, namespace="s0") as c, c.create_group(args.envs, split=args.split, **opts) as g:
                results["1 server"].append(steps_per_s(g, args.envs, args.steps, args.warmup))
            with GroupPool(router, args.envs, split=args.split, **opts) as pool:
                assert len(pool.groups) == 2, pool.sizes
                results["2 servers"].append(steps_per_s(pool, args.envs, args.steps, args.warmup))
            with Client(direct[0], namespace="s0") as c, c.create_group(args.envs, split=args.split, **opts) as g:
                results["direct"].append(steps_per_s(g, args.envs, args.steps, args.warmup))
            with Client(router, namespace="s0") as c, c.create_group(args.envs, split=args.split, **opts) as g:
                results["via router"].append(steps_per_s(g, args.envs, args.steps, args.warmup))
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(10)
    med = {k: statistics.median(v) for k, v in results.items()}
    summary = {
        "envs": args.envs,
        "size": f"{args.width}x{args.height}",
        "env_steps_per_s_median": med,
        "runs": results,
        "two_over_one": med["2 servers"] / med["1 server"],
        "router_over_direct": med["via router"] / med["direct"],
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    print(f"{args.envs} envs at {args.width}×{args.height}, {args.steps} steps, medians of {args.repeats}:\n")
    print("| configuration | env-steps/s (median) | runs |")
    print("|---|---|---|")
    for k, v in results.items():
        print(f"| {k} | {med[k]:.0f} | {', '.join(f'{x:.0f}' for x in v)} |")
    print(f"\n2 servers / 1 server: {summary['two_over_one']:.2f}×")
    print(f"via router / direct: {summary['router_over_direct']:.2f}×")


if __name__ == "__main__":
    main()
