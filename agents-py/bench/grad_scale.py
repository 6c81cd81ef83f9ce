"""How large is a BC term's gradient next to PPO's? Loads a run's prior and, on minibatches of
expert transitions, compares the gradient norms (policy head and encoder) of PPO's loss
(``ppo.ppo_loss``: the policy's own samples, unit-normal advantages, ratio 1 as at an iteration's
first step; the value loss trains only the detached value head, left out of the norm) and of
the BC terms ``mse`` and ``nll`` (illc/bc.py). Their ratio sizes ``bc_coef`` (docs/decisions.md).

    python agents-py/bench/grad_scale.py --server tcp/127.0.0.1:7447 --run out/runs/illc-cpu-seed0
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import torch
from tensordict import TensorDict

from ecmsim_agents.client import Client
from ecmsim_agents.illc.bc import bc_loss
from ecmsim_agents.illc.ppo import ppo_loss
from ecmsim_agents.illc.train import load_demos, load_policy


def main() -> None:
    """Prints the median gradient norm of each term over ``--batches`` minibatches."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--server", required=True)
    p.add_argument("--run", type=Path, required=True)
    p.add_argument("--file", default="prior.pt")
    p.add_argument("--batches", type=int, default=11)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    net, cfg = load_policy(args.run, args.file)
    # The expert's own paths (rate 1): enough states, a fraction of the rendering.
    demos = load_demos(Client(args.server), cfg.updated({"bc.spta_rate": 1}))
    params = [p for name, p in net.named_parameters() if not name.startswith("value")]
    torch.manual_seed(args.seed)

    def norm(loss: torch.Tensor) -> float:
        net.zero_grad()
        loss.backward()
        return float(torch.sqrt(sum((p.grad**2).sum() for p in params if p.grad is not None)))

    norms: dict[str, list[float]] = {"ppo surrogate": [], "bc mse": [], "bc nll": []}
    for _ in range(args.batches):
        b = demos[torch.randint(len(demos), (cfg.batch_size,))]
        rgb, depth, action = b["rgb"], b.get("depth") if cfg.net.use_depth else None, b["action"]
        obs = {"rgb": rgb, "depth": depth}
        with torch.no_grad():
            _, u, logp_old, value = net.act(obs)
        n = len(u)
        batch = TensorDict(
            {"rgb": rgb, "u": u, "sample_log_prob": logp_old, "advantage": torch.randn(n), "value_target": value},
            batch_size=[n],
        )
        if depth is not None:
            batch["depth"] = depth
        norms["ppo surrogate"].append(norm(ppo_loss(net, batch, cfg)[0]))
        norms["bc mse"].append(norm(bc_loss(net, obs, action, "mse", fit_std=False)[0]))
        norms["bc nll"].append(norm(bc_loss(net, obs, action, "nll")[0]))
    base = statistics.median(norms["ppo surrogate"])
    for name, v in norms.items():
        m = statistics.median(v)
        print(f"{name:14s} median gradient norm {m:9.4f}  ({m / base:.4f}× PPO's)")


if __name__ == "__main__":
    main()
