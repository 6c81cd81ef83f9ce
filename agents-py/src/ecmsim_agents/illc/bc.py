"""The prior policy: maximum-likelihood behaviour cloning on the (SPTA-augmented) demonstrations,
``φ_init = argmax Π π_φ(a_i | s_i)`` (paper Eq. 5), with Adam."""

from __future__ import annotations

import torch

from ..demos import DemoDataset
from .nets import ActorCritic


def train_bc(net: ActorCritic, demos: DemoDataset, epochs: int, lr: float, batch_size: int, log=None) -> list[float]:
    """Fits the policy head and encoder to the expert actions; returns the mean NLL per epoch."""
    if epochs <= 0:
        return []
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    loader = torch.utils.data.DataLoader(demos, batch_size=batch_size, shuffle=True, drop_last=len(demos) > batch_size)
    history = []
    for epoch in range(epochs):
        total, n = 0.0, 0
        for batch in loader:
            nll = -net.log_prob(batch["rgb"], batch.get("depth") if net.use_depth else None, batch["action"]).mean()
            opt.zero_grad()
            nll.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            total += nll.item() * len(batch["action"])
            n += len(batch["action"])
        history.append(total / max(n, 1))
        if log:
            log(f"bc epoch {epoch + 1}/{epochs}: nll {history[-1]:.3f}")
    return history
