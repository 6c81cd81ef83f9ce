"""The prior policy: maximum-likelihood behaviour cloning on the (SPTA-augmented) demonstrations,
``φ_init = argmax Π π_φ(a_i | s_i)`` (paper Eq. 5), with Adam, label-preserving augmentation
(``augment``) and, optionally, the epoch chosen on held-out training scenes."""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch

from ..demos import DemoDataset
from .augment import augment
from .nets import ActorCritic


def train_bc(
    net: ActorCritic,
    demos: DemoDataset,
    epochs: int,
    lr: float,
    batch_size: int,
    log=None,
    mirror: bool = False,
    jitter: float = 0.0,
    validate: Callable[[ActorCritic], float] | None = None,
) -> list[dict]:
    """Fits the policy head and encoder to the expert actions.

    ``validate(net)`` (higher is better) runs after every epoch; the best epoch's weights are kept.
    Returns one row per epoch: ``epoch``, ``nll`` (mean over the epoch) and ``val`` when validating.
    """
    if epochs <= 0:
        return []
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    loader = torch.utils.data.DataLoader(demos, batch_size=batch_size, shuffle=True, drop_last=len(demos) > batch_size)
    history: list[dict] = []
    best = (float("-inf"), None)
    for epoch in range(epochs):
        net.train()
        total, n = 0.0, 0
        for batch in loader:
            depth = batch.get("depth") if net.use_depth else None
            rgb, depth, action = augment(batch["rgb"], depth, batch["action"], mirror=mirror, jitter=jitter)
            nll = -net.log_prob(rgb, depth, action).mean()
            opt.zero_grad()
            nll.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            total += nll.item() * len(action)
            n += len(action)
        row = {"epoch": epoch + 1, "nll": total / max(n, 1)}
        msg = f"bc epoch {epoch + 1}/{epochs}: nll {row['nll']:.3f}"
        if validate is not None:
            net.eval()
            row["val"] = float(validate(net))
            msg += f", validation {row['val']:.2f}"
            if row["val"] > best[0]:
                best = (row["val"], copy.deepcopy(net.state_dict()))
        history.append(row)
        if log:
            log(msg)
    if best[1] is not None:
        net.load_state_dict(best[1])
        if log:
            log(f"bc: kept epoch {max(history, key=lambda r: r['val'])['epoch']} (validation {best[0]:.2f})")
    net.eval()
    return history
