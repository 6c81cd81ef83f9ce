"""Can a discriminator tell the expert's transitions from its BC prior's, and does what it learns
carry over to scenes it never saw?

Offline, from one run's prior: expert transitions (demonstrations) and transitions of the prior's
own stochastic rollouts, on three groups of scenes — ``fit`` (the training scenes: the
discriminator trains there), ``held`` (the ``val`` split) and ``test`` (unseen). Each variant
trains on ``fit`` for ``--steps`` minibatches and reports, on each group:
- ``auc``: how well its logit ranks expert above policy transitions (0.5 = chance, < 0.5 = inverted);
- ``corr``: the Spearman correlation, over the policy's transitions, of the reward ``log D`` with
  minus the position error after the step: whether the reward tells the policy it got closer.

    python agents-py/bench/disc_probe.py --run out/v2-learning/illc-s0 --server tcp/127.0.0.1:7452
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torchrl.collectors import Collector

from ecmsim_agents.client import Client
from ecmsim_agents.demos import DemoDataset
from ecmsim_agents.illc.adversarial import (
    AIRL,
    Transitions,
    discriminator_loss,
    expert_transitions,
    gradient_penalty,
    rollout_transitions,
)
from ecmsim_agents.illc.ppo import collector_policy
from ecmsim_agents.illc.train import load_policy
from ecmsim_agents.torchrl_env import ECMSimTorchEnv


def rollouts(client, net, cfg, scenes, frames, seed):
    """``frames`` transitions of the prior's stochastic policy on ``scenes`` (flattened)."""
    n = cfg.rollout.num_envs
    env = ECMSimTorchEnv(n, client=client, split=None, scenes=scenes, width=cfg.net.width, height=cfg.net.height,
                         depth=cfg.net.use_depth, seed=seed)  # fmt: skip
    col = Collector(env, collector_policy(net), frames_per_batch=n * cfg.rollout.steps, total_frames=frames,
                    auto_register_policy_transforms=False)  # fmt: skip
    out = [td.reshape(-1) for td in col]
    col.shutdown()
    env.close()
    return torch.cat(out)


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(a random positive scores above a random negative), ties half."""
    allv = np.concatenate([pos, neg])
    ranks = allv.argsort().argsort().astype(np.float64) + 1
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = a.argsort().argsort(), b.argsort().argsort()
    return float(np.corrcoef(ra, rb)[0, 1])


@torch.no_grad()
def logits_of(disc, t: Transitions, chunk=512) -> np.ndarray:
    n = t.terminated.shape[0]
    out = []
    for i in range(0, n, chunk):
        sl = slice(i, i + chunk)
        part = lambda d, sl=sl: {k: None if v is None else v[sl] for k, v in d.items()}  # noqa: E731
        out.append(disc.logits(Transitions(part(t.obs), part(t.next_obs), t.terminated[sl], t.log_pi[sl],
                                           t.action[sl])))  # fmt: skip
    return torch.cat(out).numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True)
    ap.add_argument("--server", default="tcp/127.0.0.1:7452")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--frames", type=int, default=4096, help="policy transitions on the fit scenes")
    ap.add_argument("--variants", default="small-b0,small-b1", help="small-bβ: AIRL's pixel nets with β·log π")
    ap.add_argument("--gp", type=float, default=10.0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.manual_seed(0)
    client = Client(args.server)
    net, cfg = load_policy(args.run, "prior.pt")
    d = cfg.net.use_depth
    t0 = time.monotonic()
    train_demos = DemoDataset.from_server(
        client, split="train", rate=cfg.bc.spta_rate, seed=cfg.seed, width=cfg.net.width, height=cfg.net.height, depth=d
    )
    fit = train_demos.scenes
    val_demos = DemoDataset.from_server(
        client, split="val", rate=4, seed=98, width=cfg.net.width, height=cfg.net.height, depth=d
    )
    test_demos = DemoDataset.from_server(
        client, split="test", rate=4, seed=99, width=cfg.net.width, height=cfg.net.height, depth=d
    )
    groups = {
        "fit": (train_demos, rollouts(client, net, cfg, fit, args.frames, 1)),
        "held": (val_demos, rollouts(client, net, cfg, val_demos.scenes, 2048, 2)),
        "test": (test_demos, rollouts(client, net, cfg, test_demos.scenes, 2048, 3)),
    }
    print(f"data in {time.monotonic() - t0:.0f} s: " + ", ".join(
        f"{k} {len(e)} expert / {len(p)} policy" for k, (e, p) in groups.items()))  # fmt: skip
    expert_all = {k: expert_transitions(e.as_tensordict(), net) for k, (e, _) in groups.items()}
    policy_all = {k: rollout_transitions(p, net.obs_keys) for k, (_, p) in groups.items()}
    err = {k: -p["next", "position_error_mm"].reshape(-1).numpy() for k, (_, p) in groups.items()}
    fit_e, fit_p = groups["fit"]
    rb_e = fit_e.replay_buffer(batch_size=cfg.batch_size, seed=0)
    results = {}
    for v in args.variants.split(","):
        kind, beta = v.rsplit("-b", 1)
        if kind != "small":
            raise SystemExit(f"unknown variant {v!r}: small-bβ")
        disc = AIRL(d, cfg.ppo.gamma, (cfg.net.height, cfg.net.width), cfg.net.pool, float(beta))
        opt = torch.optim.Adam([p for p in disc.parameters() if p.requires_grad], lr=cfg.adversarial.disc_lr)
        t1 = time.monotonic()
        rows = []
        for step in range(1, args.steps + 1):
            e = expert_transitions(rb_e.sample(), net)
            p = rollout_transitions(fit_p[torch.randint(len(fit_p), (cfg.batch_size,))], net.obs_keys)
            loss = discriminator_loss(disc.logits(e), disc.logits(p))
            if args.gp > 0 and kind == "small":
                loss = loss + args.gp * gradient_penalty(disc, e)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if step in (16, 160, args.steps) or step % 500 == 0:
                row = {"variant": v, "step": step, "seconds": round(time.monotonic() - t1, 1)}
                for k in groups:
                    le, lp = logits_of(disc, expert_all[k]), logits_of(disc, policy_all[k])
                    row[f"{k}_auc"] = round(auc(le, lp), 3)
                    row[f"{k}_corr"] = round(spearman(-np.logaddexp(0, -lp), err[k]), 3)
                rows.append(row)
                print(json.dumps(row), flush=True)
        results[v] = rows
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
