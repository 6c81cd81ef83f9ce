"""Scale-out on one machine: env-steps/s of one trainer over a pool of 1, 2, … servers, each server
pinned to a core of its own with ``taskset``, behind an ``ecmsim router``; and the router's cost
against a direct connection to one server.

    python agents-py/bench/pool_scaling.py --scenes out/benchmark [--servers 1,2] [--envs 32] [--steps 200]
    python agents-py/bench/pool_scaling.py --scenes S --servers 1,2,4,8 --envs-per-server 32   # 16 cores

Server k runs on core k. With cores to spare, the router gets the next core and the trainer (this
process) the rest, so that neither takes a server's. ``--envs`` is the pool's size whatever the
number of servers (strong scaling); ``--envs-per-server`` grows it with them (weak scaling: each
server keeps its batch). Each configuration steps random actions (no policy: the trainer's side
is only the protocol) for ``--steps`` steps after ``--warmup``; the medians of ``--repeats`` runs
are printed, with each count's ratio to one server, measured in the same run. Needs ``taskset``
and a core per server.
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
    ap.add_argument("--servers", default="1,2", help="comma-separated server counts, ascending")
    ap.add_argument("--envs", type=int, default=32, help="the pool's envs, whatever the number of servers")
    ap.add_argument("--envs-per-server", type=int, help="instead of --envs: this many envs per server")
    ap.add_argument("--width", type=int, default=80)
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    counts = sorted({int(c) for c in args.servers.split(",")})
    cores = sorted(os.sched_getaffinity(0))
    most = counts[-1]
    if counts[0] < 1 or len(cores) < max(2, most):
        raise SystemExit(f"{most} servers need {max(2, most)} cores (a core each); this process has {len(cores)}")
    spare = cores[most:]
    router_core = spare[0] if spare else None
    if len(spare) > 1:
        os.sched_setaffinity(0, spare[1:])  # the trainer off the servers' and the router's cores
    exe = str(find_ecmsim())
    router = f"tcp/127.0.0.1:{free_port()}"
    procs = [start([exe, "router", "--listen", router], router_core)]
    opts = dict(width=args.width, height=args.height, depth="float32", seed=1)
    results: dict[str, list[float]] = {f"{n} server{'s' if n > 1 else ''}": [] for n in counts}
    results.update({"direct": [], "via router": []})
    direct = f"tcp/127.0.0.1:{free_port()}"
    try:
        started = 0
        for n in counts:
            # The servers of this count join the router: server k on core k (s0 also listens directly).
            for k in range(started, n):
                serve = [exe, "serve", "--scenes", str(args.scenes), "--connect", router, "--namespace", f"s{k}"]
                serve += ["--listen", direct if k == 0 else f"tcp/127.0.0.1:{free_port()}", "--renderer", "cpu"]
                procs.append(start(serve, cores[k]))
            started = n
            wait_servers(router, n)
            envs = n * args.envs_per_server if args.envs_per_server else args.envs
            for _ in range(args.repeats):
                with GroupPool(router, envs, split=args.split, **opts) as pool:
                    assert len(pool.groups) == n, pool.sizes
                    results[f"{n} server{'s' if n > 1 else ''}"].append(
                        steps_per_s(pool, envs, args.steps, args.warmup)
                    )
            if n == counts[0]:
                # The router's cost, on s0 alone, while only the first count's servers run.
                for _ in range(args.repeats):
                    with Client(direct, namespace="s0") as c, c.create_group(args.envs, split=args.split, **opts) as g:
                        results["direct"].append(steps_per_s(g, args.envs, args.steps, args.warmup))
                    with Client(router, namespace="s0") as c, c.create_group(args.envs, split=args.split, **opts) as g:
                        results["via router"].append(steps_per_s(g, args.envs, args.steps, args.warmup))
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(10)
    med = {k: statistics.median(v) for k, v in results.items()}
    one = med[f"{counts[0]} server{'s' if counts[0] > 1 else ''}"]
    summary = {
        "envs": args.envs,
        "envs_per_server": args.envs_per_server,
        "size": f"{args.width}x{args.height}",
        "cores": len(cores),
        "env_steps_per_s_median": med,
        "runs": results,
        "over_first_count": {str(n): med[f"{n} server{'s' if n > 1 else ''}"] / one for n in counts},
        "router_over_direct": med["via router"] / med["direct"],
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    size = f"{args.envs_per_server} envs a server" if args.envs_per_server else f"{args.envs} envs"
    print(f"{size} at {args.width}×{args.height}, {args.steps} steps, medians of {args.repeats}:\n")
    print("| configuration | env-steps/s (median) | runs |")
    print("|---|---|---|")
    for k, v in results.items():
        print(f"| {k} | {med[k]:.0f} | {', '.join(f'{x:.0f}' for x in v)} |")
    for n, r in summary["over_first_count"].items():
        print(f"\n{n} server(s) / {counts[0]}: {r:.2f}×")
    print(f"via router / direct: {summary['router_over_direct']:.2f}×")


if __name__ == "__main__":
    main()
