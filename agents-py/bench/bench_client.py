"""How much the Python side adds to a step: gymnasium VectorEnv (and TorchRL env) step latency
against the Rust client's, same server, same group size, measured alternately in one run. The
TorchRL env is measured twice: as it is (same-step autoreset: ended envs restart in the step's
reply) and over a group with autoreset ``disabled`` (TorchRL's partial reset: a masked ``reset``
call and a masked merge after every step that ends an episode), the way it worked before.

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


def python_step_ms(env, seconds: float, torchrl: bool) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    lat = []
    t0 = time.perf_counter()
    td = env.reset() if torchrl else None
    if not torchrl:
        env.reset(seed=0)
    while time.perf_counter() - t0 < seconds or len(lat) < 10:
        a = rng.uniform(-0.5, 0.5, (env.num_envs if not torchrl else env.batch_size[0], 6)).astype(np.float32)
        t = time.perf_counter()
        if torchrl:
            td["action"] = torch.from_numpy(a)
            out = env.step_and_maybe_reset(td)
            td = out[1]
        else:
            env.step(a)
        lat.append((time.perf_counter() - t) * 1e3)
    return float(np.median(lat[2:])), len(lat)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--scenes", required=True)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = []
    with ServerProcess(args.scenes, args=("--renderer", "cpu")) as server:
        gym_env = ECMSimVectorEnv(args.envs, endpoint=server.endpoint)
        trl_env = ECMSimTorchEnv(args.envs, endpoint=server.endpoint)
        client = Client(server.endpoint)
        masked = client.create_group(args.envs, split="train", width=160, height=128, depth="float32",
                                     autoreset="disabled")  # fmt: skip
        trl_masked = ECMSimTorchEnv(args.envs, client=client, group=masked)
        for _ in range(args.rounds):
            rust = rust_step_ms(server.endpoint, args.envs, args.seconds)
            gym_ms, n_gym = python_step_ms(gym_env, args.seconds, torchrl=False)
            trl_ms, n_trl = python_step_ms(trl_env, args.seconds, torchrl=True)
            masked_ms, n_masked = python_step_ms(trl_masked, args.seconds, torchrl=True)
            rows.append({"rust_ms": rust, "gym_ms": gym_ms, "torchrl_ms": trl_ms, "masked_ms": masked_ms,
                         "gym_steps": n_gym, "torchrl_steps": n_trl, "masked_steps": n_masked})  # fmt: skip
        gym_env.close()
        trl_env.close()
        trl_masked.close()
        client.close()
    for r in rows:
        print(
            f"{args.envs} envs 160x128 float32: rust client p50 {r['rust_ms']:.2f} ms | gymnasium VectorEnv "
            f"{r['gym_ms']:.2f} ms (+{100 * (r['gym_ms'] / r['rust_ms'] - 1):.1f} %) | TorchRL EnvBase "
            f"{r['torchrl_ms']:.2f} ms (+{100 * (r['torchrl_ms'] / r['gym_ms'] - 1):.1f} % over VectorEnv) | "
            f"TorchRL, masked resets {r['masked_ms']:.2f} ms (+{100 * (r['masked_ms'] / r['gym_ms'] - 1):.1f} %)"
        )


if __name__ == "__main__":
    main()
