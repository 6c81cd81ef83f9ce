"""Why an AIRL discriminator goes blind: log π of the expert's own actions against log π of the
policy's own samples, under trained weights, on the expert's paths of the training scenes.

AIRL's logit is ``f − log π``; where both classes have the same log π, only ``f`` can separate
them. Usage (docs/experiments/2026-12-18-phase-discriminator-guard.md)::

    python agents-py/bench/logpi_probe.py tcp/127.0.0.1:7447 RUN:closed_loop.pt OTHER_RUN:policy.pt
"""

import argparse

import torch
from _probes import policies_on_demos

from ecmsim_agents import Client


def main() -> None:
    """Prints, per ``RUN:WEIGHTS``, the mean std, both mean log π and the action MSE of tanh(μ)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("endpoint")
    ap.add_argument("weights", nargs="+", metavar="RUN:FILE")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    client = Client(args.endpoint)
    for spec, net, _cfg, td in policies_on_demos(client, args.weights):
        with torch.no_grad():
            mu, log_std, _ = net(td)
            expert = net.log_prob(td, td["action"])
            own = net.log_prob_u(mu, log_std, mu + torch.exp(log_std) * torch.randn_like(mu))
            mse = ((torch.tanh(mu) - td["action"]) ** 2).mean()
        print(
            f"{spec}: std {log_std.exp().mean():.3f}, log pi(expert action) {expert.mean():.2f}, "
            f"log pi(own sample) {own.mean():.2f}, mse {mse:.4f}"
        )


if __name__ == "__main__":
    main()
