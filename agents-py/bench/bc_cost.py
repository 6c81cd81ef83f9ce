"""Where a BC minibatch's time goes, with the cpu preset's net: the loader, the augmentation, and
the forward, backward and optimizer step (the encoder's convolutions run channels-last, nets.py).

Every closed-loop round and BC epoch is a pass of such minibatches
(docs/experiments/2026-12-18-bounded-refit.md), so this says which part a faster preset must cut.
Synthetic data of the preset's shapes; no server needed. Medians of ``--repeats`` timings, in ms per minibatch.

    python agents-py/bench/bc_cost.py [--batches 20 --repeats 5 --json out.json]
    python agents-py/bench/bc_cost.py --set 'net.channels=[16,16,32,32,32,32]'   # another net

To compare two versions of the learner, run the same script with ``PYTHONPATH`` pointing at each
one's ``agents-py/src`` (a ``git worktree``), alternately.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from ecmsim_agents.demos import DemoDataset
from ecmsim_agents.illc.augment import augment
from ecmsim_agents.illc.bc import bc_loss
from ecmsim_agents.illc.commands.common import apply_sets
from ecmsim_agents.illc.presets import preset
from ecmsim_agents.illc.train import make_net


def demos(n: int, width: int, height: int) -> DemoDataset:
    """``n`` random transitions of the preset's image size, with goal labels."""
    z = torch.zeros(n, dtype=torch.int64)
    return DemoDataset(
        torch.randint(0, 255, (n, height, width, 3), dtype=torch.uint8),
        torch.rand(n, height, width, 1) * 100,
        torch.arange(n),
        torch.arange(n),
        torch.rand(n, 6) * 2 - 1,
        torch.zeros(n, dtype=torch.bool),
        z,
        z,
        z,
        ["s"],
        torch.rand(n, 6) * 2 - 1,
    )


def median_ms(fn, batches: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean time of ``fn`` over ``batches`` calls, after one warm-up."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(batches):
            fn()
        times.append((time.perf_counter() - t) / batches * 1000)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", help="also write the figures here")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a cpu preset field")
    args = ap.parse_args()
    cfg = apply_sets(preset("cpu"), args.set)
    data = demos(cfg.batch_size * args.batches, cfg.net.width, cfg.net.height)
    loader = torch.utils.data.DataLoader(data, batch_size=cfg.batch_size, shuffle=True)
    torch.manual_seed(0)
    batch = next(iter(loader))
    labels = torch.cat([batch["action"], batch["goal"]], dim=1)
    rgb, depth, labels = augment(batch["rgb"], batch["depth"], labels, mirror=True, jitter=cfg.bc.jitter)

    def step_of(net):
        opt = torch.optim.AdamW(net.parameters(), lr=cfg.bc.lr, weight_decay=cfg.bc.weight_decay)
        net.train()

        def step():
            objective = bc_loss(
                net, {"rgb": rgb, "depth": depth}, labels[:, :6], "mse", goal=labels[:, 6:], goal_coef=1.0
            )[0]
            opt.zero_grad()
            objective.backward()
            opt.step()

        return step

    net = make_net(cfg)
    rows = {
        "threads": torch.get_num_threads(),
        "batch_size": cfg.batch_size,
        "image": f"{cfg.net.width}x{cfg.net.height}",
        "channels": list(cfg.net.channels),
        "loader_ms": median_ms(lambda: [None for _ in loader], 1, args.repeats) / args.batches,
        "augment_ms": median_ms(
            lambda: augment(batch["rgb"], batch["depth"], labels, mirror=True, jitter=cfg.bc.jitter),
            args.batches,
            args.repeats,
        ),
        "train_step_ms": median_ms(step_of(net), args.batches, args.repeats),
    }
    print(json.dumps(rows, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
