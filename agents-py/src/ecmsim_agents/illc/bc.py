"""The prior policy: behaviour cloning on the (SPTA-augmented) demonstrations, with Adam,
label-preserving augmentation (``augment``) and, optionally, the epoch chosen by a validation score.
``RoundAverage``: the mean of the last rounds' weights, which the closed-loop rounds keep.

Two losses (docs/decisions.md):

* ``nll``: maximum likelihood of the tanh-Gaussian, ``φ_init = argmax Π π_φ(a_i | s_i)`` (paper
  Eq. 5). With a state-dependent σ the likelihood of any training point the network fits grows
  without bound as its σ shrinks, so the fit pays most for memorizing (NLL −7 to −10 after 10
  epochs; on the benchmark 7–8 % success on unseen scenes against 12–14 % for ``mse``, cpu preset;
  equal on another set of 80 scenes, docs/experiments/2026-12-15-benchmark-v1.md).
* ``mse`` (default): the mean action ``tanh(μ)`` regresses the expert action (squared error), and
  the log-std head is then fitted by maximum likelihood around that mean on the same features
  without training them, so that the prior is still a calibrated stochastic policy for PPO.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch.nn import functional as F

from ..demos import DemoDataset
from .augment import augment, augment_state
from .nets import ActorCritic
from .progress import bar


class BCLoss(NamedTuple):
    """One batch's behaviour-cloning objective and its parts."""

    objective: torch.Tensor
    mse: torch.Tensor
    nll: torch.Tensor
    goal: torch.Tensor


def goal_loss(net: ActorCritic, z: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """The auxiliary loss: Huber (δ = 1 action unit) of the goal head's prediction of the goal
    relative to the camera (``demos.goal_action``), mean over dimensions."""
    return F.smooth_l1_loss(net.goal(z), goal)


def bc_loss(
    net: ActorCritic,
    obs,
    action: torch.Tensor,
    loss: str = "mse",
    fit_std: bool = True,
    goal: torch.Tensor | None = None,
    goal_coef: float = 0.0,
) -> BCLoss:
    """``(objective, mse, nll, goal)`` of one batch of expert transitions (observations ``obs``, a
    mapping the net reads its ``obs_keys`` from) under ``loss``.

    ``mse`` is that of the mean action ``tanh(μ)`` (mean over dimensions), ``nll`` that of the
    expert actions under the tanh-Gaussian. With ``loss="mse"`` the objective is the MSE plus, if
    ``fit_std``, the NLL of the std head on detached features and mean; with ``nll`` it is the NLL.
    With ``goal`` labels and a goal head, ``goal_coef`` × ``goal_loss`` is added (``goal`` is 0
    otherwise).
    """
    z = net.features(obs)
    aux = goal_loss(net, z, goal) if goal is not None and net.goal is not None and goal_coef else torch.zeros(())
    mu = net.mu(z)
    u = net.u_of_action(action)
    mse = ((torch.tanh(mu) - action) ** 2).mean()
    if loss == "nll":
        nll = -net.log_prob_u(mu, net.bounded_log_std(z), u).mean()
        return BCLoss(nll + goal_coef * aux, mse, nll, aux)
    nll = -net.log_prob_u(mu.detach(), net.bounded_log_std(z.detach()), u).mean()
    return BCLoss((mse + nll if fit_std else mse) + goal_coef * aux, mse, nll, aux)


class RoundAverage:
    """The uniform mean of a net's weights at the ends of the last ``last`` of ``total`` rounds
    (stochastic weight averaging at the rounds' own learning rate). It never feeds back into
    training, and the nets have no batch-norm, so the mean needs no recomputed statistics. Integer
    buffers are copied, not averaged."""

    def __init__(self, total: int, last: int):
        if last < 1:
            raise ValueError(f"rounds_average={last}: expected ≥ 1")
        self.first = max(1, total - last + 1)
        self.mean: dict[str, torch.Tensor] | None = None
        self.count = 0

    @torch.no_grad()
    def add(self, net: torch.nn.Module, index: int) -> None:
        """At the end of round ``index`` (1-based): adds the weights once the last rounds have begun."""
        if index < self.first:
            return
        self.count += 1
        if self.mean is None:
            self.mean = {k: v.detach().clone() for k, v in net.state_dict().items()}
            return
        for k, v in net.state_dict().items():
            if v.is_floating_point():
                self.mean[k] += (v - self.mean[k]) / self.count
            else:
                self.mean[k].copy_(v)

    def state(self) -> dict[str, torch.Tensor]:
        """A copy of the mean (None before its first round)."""
        return copy.deepcopy(self.mean)


@torch.no_grad()
def mean_state(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The uniform mean of weight dicts, accumulated in order as :class:`RoundAverage` does (so
    the mean of the same rounds is the same to the bit); integer buffers are the last one's."""
    mean = {k: v.detach().clone() for k, v in states[0].items()}
    for count, state in enumerate(states[1:], start=2):
        for k, v in state.items():
            if v.is_floating_point():
                mean[k] += (v - mean[k]) / count
            else:
                mean[k].copy_(v)
    return mean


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
    goal_coef: float = 0.0,
    weight_decay: float = 0.0,
    last_state: dict | None = None,
) -> list[dict]:
    """Fits the policy head and encoder to the expert actions with ``loss`` (``mse`` or ``nll``).

    ``validate(net)`` (higher is better) runs after every epoch; the best epoch's weights are kept.
    ``goal_coef`` weighs the auxiliary goal loss (the net needs a goal head, the demos goal labels);
    ``weight_decay`` > 0 makes the optimizer AdamW. Returns one row per epoch: ``epoch``, ``nll``
    (of the expert actions under the tanh-Gaussian), ``mse`` (of the mean action) and ``goal`` (the
    auxiliary loss, 0 without it), averaged over the epoch, and ``val`` when validating.
    ``last_state``, when given, receives the last epoch's weights (whichever epoch is kept), so that
    the selection rule can be judged without a second run.
    """
    if loss not in ("mse", "nll"):
        raise ValueError(f"unknown BC loss {loss!r} (mse, nll)")
    if epochs <= 0:
        return []
    use_goal = goal_coef > 0
    if use_goal and (net.goal is None or demos.goal is None):
        raise ValueError("the goal loss needs a net with a goal head and demonstrations with goal labels")
    opt = (
        torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
        if weight_decay > 0
        else torch.optim.Adam(net.parameters(), lr=lr)
    )
    std_params = set(net.log_std.parameters()) if loss == "mse" else set()
    clipped = [p for p in net.parameters() if p not in std_params]
    loader = torch.utils.data.DataLoader(demos, batch_size=batch_size, shuffle=True, drop_last=len(demos) > batch_size)
    history: list[dict] = []
    best = (float("-inf"), None)
    progress = bar(epochs * len(loader), "bc", "batch")
    for epoch in range(epochs):
        net.train()
        sums, n = {"nll": 0.0, "mse": 0.0, "goal": 0.0}, 0
        for batch in loader:
            # The goal label is mirrored with the action (the same units).
            labels = torch.cat([batch["action"], batch["goal"]], dim=1) if use_goal else batch["action"]
            if net.observation == "state":
                state, labels = augment_state(batch["state"], labels, mirror=mirror)
                obs = {"state": state}
            else:
                depth = batch.get("depth") if net.use_depth else None
                rgb, depth, labels = augment(batch["rgb"], depth, labels, mirror=mirror, jitter=jitter)
                obs = {"rgb": rgb, "depth": depth}
            action, goal = labels[:, :6], (labels[:, 6:] if use_goal else None)
            objective, mse, nll, aux = bc_loss(net, obs, action, loss, goal=goal, goal_coef=goal_coef)
            sums["goal"] += aux.item() * len(action)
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
        if use_goal:
            msg += f", goal {row['goal']:.4f}"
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
    if last_state is not None:
        last_state.update(copy.deepcopy(net.state_dict()))
    if best[1] is not None:
        net.load_state_dict(best[1])
        if log:
            log(f"bc: kept epoch {max(history, key=lambda r: r['val'])['epoch']} (validation {best[0]:.2f})")
    net.eval()
    return history
