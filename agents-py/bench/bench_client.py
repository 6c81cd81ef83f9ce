"""How much the Python side adds to a step: gymnasium VectorEnv (and TorchRL env) step latency
against the Rust client's, same server, same group size, measured alternately in one run. The
VectorEnv and the TorchRL env are each measured with their observation arena (the default: the
frames in shared memory, PROTOCOL.md §3.8) and without (the frames in the reply, copied out of
Zenoh). The TorchRL env is measured once more over a group with autoreset ``disabled``
(TorchRL's partial reset: a masked ``reset`` call and a masked merge after every step that ends
an episode), the way it worked before same-step replies.

Usage: python agents-py/bench/bench_client.py --scenes /tmp/bench95 [--envs 64] [--seconds 5]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time

import numpy as np
import torch

from ecmsim_agents import Client, ECMSimVectorEnv
from ecmsim_agents.server import ServerProcess, find_ecmsim
from ecmsim_agents.torchrl_env import ECMSimTorchEnv


def rust_step_ms(endpoint: str, envs: int, seconds: float) -> float:
    out = subprocess.run(
        [
            str(find_ecmsim()),
            "bench",
            "step",
            "--connect",
            endpoint,
            "--envs",
            str(envs),
            "--seconds",
            str(seconds),
            "--json",
        ],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return json.loads(out)["run"]["latency_ms_p50"]


def python_step_ms(env, seconds: float, torchrl: bool) -> tuple[float, int]:
    """(p50 step latency, steps taken) of one env alone."""
    wall, _, steps = interleaved_ms([env], seconds, torchrl)[0]
    return wall, steps


def interleaved_ms(envs: list, seconds: float, torchrl: bool) -> list[tuple[float, float, int]]:
    """(p50 step latency, p50 CPU time of this process per step, steps) of each env, stepping them in
    turn (one step each, round after round), so that a machine whose load drifts weighs on all of
    them alike. The CPU time (Python and Zenoh's threads in this process) is what the client side
    costs, which the load of the machine does not inflate."""
    rng = np.random.default_rng(0)
    tds = [env.reset() if torchrl else env.reset(seed=0) for env in envs]
    lat: list[list[float]] = [[] for _ in envs]
    cpu: list[list[float]] = [[] for _ in envs]
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds or len(lat[0]) < 10:
        n = envs[0].batch_size[0] if torchrl else envs[0].num_envs
        a = rng.uniform(-0.5, 0.5, (n, 6)).astype(np.float32)
        for k, env in enumerate(envs):
            t, c = time.perf_counter(), time.process_time()
            if torchrl:
                tds[k]["action"] = torch.from_numpy(a)
                tds[k] = env.step_and_maybe_reset(tds[k])[1]
            else:
                env.step(a)
            lat[k].append((time.perf_counter() - t) * 1e3)
            cpu[k].append((time.process_time() - c) * 1e3)
    return [(float(np.median(x[2:])), float(np.median(y[2:])), len(x)) for x, y in zip(lat, cpu, strict=True)]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--scenes", required=True)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--json", action="store_true", help="also print the rows as JSON")
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = []
    with ServerProcess(args.scenes, args=("--renderer", "cpu")) as server:
        gym_env = ECMSimVectorEnv(args.envs, endpoint=server.endpoint)
        gym_plain = ECMSimVectorEnv(args.envs, endpoint=server.endpoint, arena=False)
        trl_env = ECMSimTorchEnv(args.envs, endpoint=server.endpoint)
        trl_plain = ECMSimTorchEnv(args.envs, endpoint=server.endpoint, arena=False)
        if gym_env.group.arena is None or trl_env.group.arena is None:
            raise SystemExit("no observation arena here (no writable /dev/shm?): nothing to compare")
        client = Client(server.endpoint)
        masked = client.create_group(args.envs, split="train", width=160, height=128, depth="float32",
                                     autoreset="disabled")  # fmt: skip
        trl_masked = ECMSimTorchEnv(args.envs, client=client, group=masked)
        for _ in range(args.rounds):
            rust = rust_step_ms(server.endpoint, args.envs, args.seconds)
            gym_ms, n_gym = python_step_ms(gym_env, args.seconds, torchrl=False)
            plain_ms, _ = python_step_ms(gym_plain, args.seconds, torchrl=False)
            trl_ms, n_trl = python_step_ms(trl_env, args.seconds, torchrl=True)
            trl_plain_ms, _ = python_step_ms(trl_plain, args.seconds, torchrl=True)
            masked_ms, n_masked = python_step_ms(trl_masked, args.seconds, torchrl=True)
            gym_pair = interleaved_ms([gym_env, gym_plain], args.seconds, torchrl=False)
            trl_pair = interleaved_ms([trl_env, trl_plain], args.seconds, torchrl=True)
            rows.append({"rust_ms": rust, "gym_ms": gym_ms, "gym_plain_ms": plain_ms, "torchrl_ms": trl_ms,
                         "torchrl_plain_ms": trl_plain_ms, "masked_ms": masked_ms, "gym_steps": n_gym,
                         "torchrl_steps": n_trl, "masked_steps": n_masked, "interleaved_gym_ms": gym_pair,
                         "interleaved_torchrl_ms": trl_pair})  # fmt: skip
        for env in (gym_env, gym_plain, trl_env, trl_plain, trl_masked):
            env.close()
        client.close()
    pct = lambda a, b: f"{100 * (a / b - 1):+.1f} %"  # noqa: E731
    for r in rows:
        print(
            f"{args.envs} envs 160x128 float32: rust client p50 {r['rust_ms']:.2f} ms | VectorEnv, arena "
            f"{r['gym_ms']:.2f} ms ({pct(r['gym_ms'], r['rust_ms'])} over Rust) | VectorEnv, replies "
            f"{r['gym_plain_ms']:.2f} ms ({pct(r['gym_plain_ms'], r['rust_ms'])}) | TorchRL, arena "
            f"{r['torchrl_ms']:.2f} ms ({pct(r['torchrl_ms'], r['gym_ms'])} over VectorEnv, arena) | TorchRL, "
            f"replies {r['torchrl_plain_ms']:.2f} ms ({pct(r['torchrl_plain_ms'], r['gym_plain_ms'])} over VectorEnv,"
            f" replies) | TorchRL, masked resets {r['masked_ms']:.2f} ms ({pct(r['masked_ms'], r['gym_plain_ms'])})"
        )
        (ga, gac, _), (gp, gpc, _) = r["interleaved_gym_ms"]
        (ta, tac, _), (tp, tpc, _) = r["interleaved_torchrl_ms"]
        print(
            f"  interleaved step by step, wall (client CPU): VectorEnv arena {ga:.2f} ({gac:.2f}) / replies "
            f"{gp:.2f} ({gpc:.2f}) ms, {pct(ga, gp)}; TorchRL arena {ta:.2f} ({tac:.2f}) / replies {tp:.2f} "
            f"({tpc:.2f}) ms, {pct(ta, tp)}; TorchRL arena over VectorEnv arena {pct(ta, ga)}"
        )
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
