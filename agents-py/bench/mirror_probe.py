"""Why averaging with the mirrored view helps: on the expert's states of unseen scenes, the action
error of the network alone, of the mirrored view's action mirrored back, and of their mean, with
how far the two views disagree. If the two views' errors were the same, the mean would not help;
the less they are correlated, the closer the mean's squared error comes to half of one view's.
Usage (docs/experiments/2026-12-18-mirror-average.md)::

    python agents-py/bench/mirror_probe.py tcp/127.0.0.1:7447 RUN:prior.pt RUN:closed_loop.pt --split test-large
"""

import argparse

import torch
from _probes import policies_on_demos

from ecmsim_agents import Client
from ecmsim_agents.illc.augment import mirror_action


def main() -> None:
    """Prints, per ``RUN:WEIGHTS``, the action MSE (action units) of each view and of their mean,
    the correlation of the two views' errors, and their mean squared disagreement."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("endpoint")
    ap.add_argument("weights", nargs="+", metavar="RUN:FILE")
    ap.add_argument("--split", default="test-large")
    ap.add_argument("--rate", type=int, default=0, help="SPTA paths per expert path (0: the expert's own)")
    args = ap.parse_args()
    client = Client(args.endpoint)
    for spec, net, cfg, td in policies_on_demos(client, args.weights, args.split, args.rate):
        rgb, depth, expert = td["rgb"], td["depth"] if cfg.net.use_depth else None, td["action"]
        with torch.no_grad():
            a = torch.tanh(net(rgb, depth)[0])
            b = mirror_action(torch.tanh(net(rgb.flip(2), None if depth is None else depth.flip(2))[0]))
        ea, eb = a - expert, b - expert
        corr = (ea * eb).sum() / (ea.norm() * eb.norm())
        mse = lambda e: (e**2).mean().item()  # noqa: E731
        print(
            f"{spec} on {args.split} ({len(expert)} states): MSE view {mse(ea):.4f}, mirrored view {mse(eb):.4f}, "
            f"mean {mse((ea + eb) / 2):.4f}; error correlation {corr.item():.2f}; disagreement {mse(a - b):.4f}"
        )


if __name__ == "__main__":
    main()
