"""The pipelined step against lock step: env-steps/s of a client that runs a policy, with the
server and the client each pinned to its own core (``taskset`` / ``sched_setaffinity``).

    python agents-py/bench/pipelined.py --scenes out/benchmark [--envs 32] [--steps 100]

"lock step": one group of N envs, ``step(policy(obs))`` in turn. "ping-pong": two groups of N/2
(:class:`~ecmsim_agents.pipeline.PingPong`): the policy runs on one half while the server renders
the other. The policy is the cpu preset's network (80×64 RGB-D, untrained: the cost is what
counts) on one torch thread. Medians of ``--repeats`` runs, both measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch

from ecmsim_agents import Client
from ecmsim_agents.illc.evaluate import net_policy
from ecmsim_agents.illc.presets import preset
from ecmsim_agents.illc.train import make_net
from ecmsim_agents.pipeline import PingPong
from ecmsim_agents.server import ServerProcess


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=Path, required=True)
    ap.add_argument("--envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2 or args.envs % 2:
        raise SystemExit("needs at least 2 cores and an even --envs")
    cfg = preset("cpu")
    os.sched_setaffinity(0, {cores[0]})
    torch.set_num_threads(1)
    torch.manual_seed(0)
    net = make_net(cfg).eval()
    act = net_policy(net)
    policy = lambda r: act(r, None)  # noqa: E731
    opts = dict(
        split="train", width=cfg.net.width, height=cfg.net.height, depth="float32", seed=1, autoreset="next_step"
    )
    out: dict[str, list[float]] = {"lock step": [], "ping-pong": []}
    # The server on its own core; the client (this process) on another.
    with ServerProcess(args.scenes, args=("--renderer", "cpu"), prefix=("taskset", "-c", str(cores[1]))) as server:
        n, half = args.envs, args.envs // 2
        with Client(server.endpoint) as c:
            for _ in range(args.repeats):
                with c.create_group(n, **opts) as g:
                    r = g.reset()
                    for _ in range(args.warmup):
                        r = g.step(policy(r))
                    t = time.perf_counter()
                    for _ in range(args.steps):
                        r = g.step(policy(r))
                    out["lock step"].append(n * args.steps / (time.perf_counter() - t))
                with (
                    c.create_group(half, env_offset=0, **opts) as a,
                    c.create_group(half, env_offset=half, **opts) as b,
                ):
                    for _ in PingPong((a, b), policy).run(args.warmup):
                        pass
                    t = time.perf_counter()
                    for _ in PingPong((a, b), policy).run(args.steps):
                        pass
                    out["ping-pong"].append(n * args.steps / (time.perf_counter() - t))
    med = {k: statistics.median(v) for k, v in out.items()}
    report = {"envs": args.envs, "steps": args.steps, "runs": out, "median": med,
              "ratio": med["ping-pong"] / med["lock step"]}  # fmt: skip
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for k, v in out.items():
            print(f"{k:>10}: {med[k]:8.1f} env-steps/s (runs {', '.join(f'{x:.0f}' for x in v)})")
        print(f"ping-pong / lock step: {report['ratio']:.2f}x")


if __name__ == "__main__":
    main()
