"""The prior policy: behaviour cloning on the (SPTA-augmented) demonstrations, with Adam,
label-preserving augmentation (``augment``) and, optionally, the epoch chosen by a validation score.

Two losses (docs/decisions.md):

* ``nll``: maximum likelihood of the tanh-Gaussian, ``φ_init = argmax Π π_φ(a_i | s_i)`` (paper
  Eq. 5). With a state-dependent σ the likelihood of any training point the network fits grows
  without bound as its σ shrinks, so the fit pays most for memorizing (NLL −7 to −10 after 10
  epochs; on the benchmark 7–8 % success on unseen scenes against 12–14 % for ``mse``, cpu preset;
  equal on another set of 80 scenes, docs/results.md).
* ``mse`` (default): the mean action ``tanh(μ)`` regresses the expert action (squared error), and
  the log-std head is then fitted by maximum likelihood around that mean on the same features
  without training them, so that the prior is still a calibrated stochastic policy for PPO.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch

from ..demos import DemoDataset
from .augment import augment
from .nets import ActorCritic
from .progress import bar


def bc_loss(
    net: ActorCritic,
    rgb: torch.Tensor,
    depth: torch.Tensor | None,
    action: torch.Tensor,
    loss: str = "mse",
    fit_std: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(objective, mse, nll)`` of one batch of expert transitions under ``loss``.

    ``mse`` is that of the mean action ``tanh(μ)`` (mean over dimensions), ``nll`` that of the
    expert actions under the tanh-Gaussian. With ``loss="mse"`` the objective is the MSE plus, if
    ``fit_std``, the NLL of the std head on detached features and mean; with ``nll`` it is the NLL.
    """
    z = net.features(rgb, depth)
    mu = net.mu(z)
    u = net.u_of_action(action)
    mse = ((torch.tanh(mu) - action) ** 2).mean()
    if loss == "nll":
        nll = -net.log_prob_u(mu, net.bounded_log_std(z), u).mean()
        return nll, mse, nll
    nll = -net.log_prob_u(mu.detach(), net.bounded_log_std(z.detach()), u).mean()
    return (mse + nll if fit_std else mse), mse, nll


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
    loss: str = "mse",
) -> list[dict]:
    """Fits the policy head and encoder to the expert actions with ``loss`` (``mse`` or ``nll``).

    ``validate(net)`` (higher is better) runs after every epoch; the best epoch's weights are kept.
    Returns one row per epoch: ``epoch``, ``nll`` (of the expert actions under the tanh-Gaussian)
    and ``mse`` (of the mean action), averaged over the epoch, and ``val`` when validating.
    """
    if loss not in ("mse", "nll"):
        raise ValueError(f"unknown BC loss {loss!r} (mse, nll)")
    if epochs <= 0:
        return []
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    std_params = set(net.log_std.parameters()) if loss == "mse" else set()
    clipped = [p for p in net.parameters() if p not in std_params]
    loader = torch.utils.data.DataLoader(demos, batch_size=batch_size, shuffle=True, drop_last=len(demos) > batch_size)
    history: list[dict] = []
    best = (float("-inf"), None)
    progress = bar(epochs * len(loader), "bc", "batch")
    for epoch in range(epochs):
        net.train()
        sums, n = {"nll": 0.0, "mse": 0.0}, 0
        for batch in loader:
            depth = batch.get("depth") if net.use_depth else None
            rgb, depth, action = augment(batch["rgb"], depth, batch["action"], mirror=mirror, jitter=jitter)
            objective, mse, nll = bc_loss(net, rgb, depth, action, loss)
            opt.zero_grad()
            objective.backward()
            # The std head's likelihood gradients are large while σ settles; kept out of the clip
            # so that they do not scale down the mean's.
            torch.nn.utils.clip_grad_norm_(clipped, 1.0)
            opt.step()
            sums["nll"] += nll.item() * len(action)
            sums["mse"] += mse.item() * len(action)
            n += len(action)
            progress.update()
        row = {"epoch": epoch + 1, **{k: v / max(n, 1) for k, v in sums.items()}}
        msg = f"bc epoch {epoch + 1}/{epochs}: mse {row['mse']:.4f}, nll {row['nll']:.3f}"
        if validate is not None:
            net.eval()
            row["val"] = float(validate(net))
            msg += f", validation {row['val']:.2f}"
            if row["val"] > best[0]:
                best = (row["val"], copy.deepcopy(net.state_dict()))
        history.append(row)
        if log:
            log(msg)
    progress.close()
    if best[1] is not None:
        net.load_state_dict(best[1])
        if log:
            log(f"bc: kept epoch {max(history, key=lambda r: r['val'])['epoch']} (validation {best[0]:.2f})")
    net.eval()
    return history
