"""The prior policy: behaviour cloning on the (SPTA-augmented) demonstrations, with Adam,
label-preserving augmentation (``augment``) and, optionally, the epoch chosen by a validation score
or an average of the weights over the run (``WeightAverages``: EMA, or SWA over the last epochs).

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
import math
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch.nn import functional as F

from ..demos import DemoDataset
from .augment import augment, roll_goal, roll_images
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
    rgb: torch.Tensor,
    depth: torch.Tensor | None,
    action: torch.Tensor,
    loss: str = "mse",
    fit_std: bool = True,
    goal: torch.Tensor | None = None,
    goal_coef: float = 0.0,
    action_rows: torch.Tensor | None = None,
) -> BCLoss:
    """``(objective, mse, nll, goal)`` of one batch of expert transitions under ``loss``.

    ``mse`` is that of the mean action ``tanh(μ)`` (mean over dimensions), ``nll`` that of the
    expert actions under the tanh-Gaussian. With ``loss="mse"`` the objective is the MSE plus, if
    ``fit_std``, the NLL of the std head on detached features and mean; with ``nll`` it is the NLL.
    With ``goal`` labels and a goal head, ``goal_coef`` × ``goal_loss`` is added (``goal`` is 0
    otherwise). ``action_rows`` (bool ``[B]``): the rows whose action label holds (the others,
    e.g. rolled images, train the goal head only).
    """
    z_all = net.features(rgb, depth)
    aux = goal_loss(net, z_all, goal) if goal is not None and net.goal is not None and goal_coef else torch.zeros(())
    z = z_all if action_rows is None else z_all[action_rows]
    action = action if action_rows is None else action[action_rows]
    mu = net.mu(z)
    u = net.u_of_action(action)
    mse = ((torch.tanh(mu) - action) ** 2).mean()
    if loss == "nll":
        nll = -net.log_prob_u(mu, net.bounded_log_std(z), u).mean()
        return BCLoss(nll + goal_coef * aux, mse, nll, aux)
    nll = -net.log_prob_u(mu.detach(), net.bounded_log_std(z.detach()), u).mean()
    return BCLoss((mse + nll if fit_std else mse) + goal_coef * aux, mse, nll, aux)


class WeightAverages:
    """Averages of a net's weights along a BC run, tracked beside it.

    They never feed back into training, so a run that tracks them follows the same trajectory as
    one that does not:

    * ``ema``: an exponential moving average updated after every optimizer step, with decay
      ``min(decay, (1 + t) / (10 + t))`` at step ``t`` so that the random initialization is
      forgotten within the first few hundred steps;
    * ``swa``: the uniform mean of the weights at the ends of the last ``swa_epochs`` epochs
      (stochastic weight averaging at the run's own learning rate). The nets have no batch-norm,
      so the average needs no recomputed statistics.

    Integer buffers are copied, not averaged.
    """

    def __init__(self, net: torch.nn.Module, decay: float, epochs: int, swa_epochs: int):
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"EMA decay {decay} outside [0, 1)")
        if swa_epochs < 1:
            raise ValueError(f"swa_epochs={swa_epochs}: expected ≥ 1")
        self.decay, self.steps = decay, 0
        self.swa_from = max(1, epochs - swa_epochs + 1)
        self.ema = {k: v.detach().clone() for k, v in net.state_dict().items()}
        self.swa: dict[str, torch.Tensor] | None = None
        self.swa_count = 0

    @torch.no_grad()
    def step(self, net: torch.nn.Module) -> None:
        """After an optimizer step: moves the EMA towards the current weights."""
        self.steps += 1
        keep = min(self.decay, (1 + self.steps) / (10 + self.steps))
        for k, v in net.state_dict().items():
            if v.is_floating_point():
                self.ema[k].lerp_(v, 1.0 - keep)
            else:
                self.ema[k].copy_(v)

    @torch.no_grad()
    def epoch_end(self, net: torch.nn.Module, epoch: int) -> None:
        """At the end of epoch ``epoch`` (1-based): adds the weights to the SWA mean once the last
        ``swa_epochs`` epochs have begun."""
        if epoch < self.swa_from:
            return
        state = net.state_dict()
        if self.swa is None:
            self.swa = {k: v.detach().clone() for k, v in state.items()}
            self.swa_count = 1
            return
        self.swa_count += 1
        for k, v in state.items():
            if v.is_floating_point():
                self.swa[k] += (v - self.swa[k]) / self.swa_count
            else:
                self.swa[k].copy_(v)

    def state(self, which: str) -> dict[str, torch.Tensor]:
        """A copy of the ``ema`` or ``swa`` weights (SWA before its first epoch: the EMA's)."""
        if which not in ("ema", "swa"):
            raise ValueError(f"unknown weight average {which!r} (ema, swa)")
        chosen = self.swa if which == "swa" and self.swa is not None else self.ema
        return copy.deepcopy(chosen)


AVERAGES = ("none", "ema", "swa")
SCHEDULES = ("constant", "cosine")


def lr_schedule(opt: torch.optim.Optimizer, name: str, steps: int) -> torch.optim.lr_scheduler.LRScheduler | None:
    """The per-step learning-rate schedule ``name`` of ``SCHEDULES`` over ``steps`` optimizer steps:
    None for ``constant``; for ``cosine`` a factor ``(1 + cos(π t / steps)) / 2`` on the base rate,
    1 at the first step and 0 after the last."""
    if name not in SCHEDULES:
        raise ValueError(f"unknown learning-rate schedule {name!r} ({', '.join(SCHEDULES)})")
    if name == "constant":
        return None
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda t: 0.5 * (1.0 + math.cos(math.pi * min(t, steps) / steps)))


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
    roll_deg: float = 0.0,
    last_state: dict | None = None,
    average: str = "none",
    ema_decay: float = 0.999,
    swa_epochs: int = 5,
    averages: dict | None = None,
    samples: int = 0,
    schedule: str = "constant",
) -> list[dict]:
    """Fits the policy head and encoder to the expert actions with ``loss`` (``mse`` or ``nll``).

    ``validate(net)`` (higher is better) runs after every epoch; the best epoch's weights are kept.
    ``goal_coef`` weighs the auxiliary goal loss (the net needs a goal head, the demos goal labels);
    ``weight_decay`` > 0 makes the optimizer AdamW. ``roll_deg`` > 0 (with the goal loss): half of
    each minibatch is rolled by up to ± that many degrees (``augment.roll_images``), its goal label
    rolled with it, and trains the goal head only. Returns one row per epoch: ``epoch``, ``nll``
    (of the expert actions under the tanh-Gaussian), ``mse`` (of the mean action) and ``goal`` (the
    auxiliary loss, 0 without it), averaged over the epoch, and ``val`` when validating.
    ``last_state``, when given, receives the last epoch's weights (whichever epoch is kept), so that
    the selection rule can be judged without a second run. ``samples`` > 0 makes each epoch a pass
    over that many items drawn uniformly without repeats (all of them when there are fewer).
    ``schedule`` (``lr_schedule``): the learning rate over the run's steps, ``constant`` or ``cosine``.

    ``average`` (``none``, ``ema`` or ``swa``; ``WeightAverages`` with ``ema_decay`` and
    ``swa_epochs``): the net keeps that average of its weights instead of an epoch's (the
    validation score is then only logged). ``averages``, when given, receives both averages as
    ``{"ema": state, "swa": state}`` whichever is kept, for the same reason as ``last_state``.
    """
    if loss not in ("mse", "nll"):
        raise ValueError(f"unknown BC loss {loss!r} (mse, nll)")
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown learning-rate schedule {schedule!r} ({', '.join(SCHEDULES)})")
    if average not in AVERAGES:
        raise ValueError(f"unknown BC weight average {average!r} ({', '.join(AVERAGES)})")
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
    per_epoch = min(samples, len(demos)) if samples > 0 else len(demos)
    # Without `num_samples` the sampler is the one `shuffle=True` makes: the same torch draws.
    sampler = torch.utils.data.RandomSampler(demos, num_samples=per_epoch if per_epoch < len(demos) else None)
    loader = torch.utils.data.DataLoader(
        demos, batch_size=batch_size, sampler=sampler, drop_last=per_epoch > batch_size
    )
    # The schedule draws nothing, so `constant` runs follow the same trajectory as before it existed.
    scheduler = lr_schedule(opt, schedule, max(1, epochs * len(loader)))
    history: list[dict] = []
    best = (float("-inf"), None)
    tracked = WeightAverages(net, ema_decay, epochs, swa_epochs) if average != "none" or averages is not None else None
    progress = bar(epochs * len(loader), "bc", "batch")
    for epoch in range(epochs):
        net.train()
        sums, n = {"nll": 0.0, "mse": 0.0, "goal": 0.0}, 0
        for batch in loader:
            depth = batch.get("depth") if net.use_depth else None
            # The goal label is mirrored with the action (the same units).
            labels = torch.cat([batch["action"], batch["goal"]], dim=1) if use_goal else batch["action"]
            rgb, depth, labels = augment(batch["rgb"], depth, labels, mirror=mirror, jitter=jitter)
            action, goal = labels[:, :6], (labels[:, 6:] if use_goal else None)
            rows = None
            if use_goal and roll_deg > 0:
                rolled = torch.rand(len(action)) < 0.5
                theta = torch.where(rolled, (2 * torch.rand(len(action)) - 1) * math.radians(roll_deg), 0.0)
                rgb, depth = roll_images(rgb.float(), depth, theta)
                goal, rows = roll_goal(goal, theta), ~rolled
            objective, mse, nll, aux = bc_loss(
                net, rgb, depth, action, loss, goal=goal, goal_coef=goal_coef, action_rows=rows
            )
            sums["goal"] += aux.item() * len(action)
            opt.zero_grad()
            objective.backward()
            # The std head's likelihood gradients are large while σ settles; kept out of the clip
            # so that they do not scale down the mean's.
            torch.nn.utils.clip_grad_norm_(clipped, 1.0)
            opt.step()
            if scheduler is not None:
                scheduler.step()
            if tracked is not None:
                tracked.step(net)
            sums["nll"] += nll.item() * len(action)
            sums["mse"] += mse.item() * len(action)
            n += len(action)
            progress.update()
        if tracked is not None:
            tracked.epoch_end(net, epoch + 1)
        row = {"epoch": epoch + 1, **{k: v / max(n, 1) for k, v in sums.items()}}
        msg = f"bc epoch {epoch + 1}/{epochs}: mse {row['mse']:.4f}, nll {row['nll']:.3f}"
        if use_goal:
            msg += f", goal {row['goal']:.4f}"
        if validate is not None:
            net.eval()
            row["val"] = float(validate(net))
            msg += f", validation {row['val']:.2f}"
            if row["val"] > best[0] and average == "none":
                best = (row["val"], copy.deepcopy(net.state_dict()))
        history.append(row)
        if log:
            log(msg)
    progress.close()
    if last_state is not None:
        last_state.update(copy.deepcopy(net.state_dict()))
    if averages is not None and tracked is not None:
        averages.update({"ema": tracked.state("ema"), "swa": tracked.state("swa")})
    if tracked is not None and average != "none":
        net.load_state_dict(tracked.state(average))
        if log:
            log(f"bc: kept the {average.upper()} of the weights")
    elif best[1] is not None:
        net.load_state_dict(best[1])
        if log:
            log(f"bc: kept epoch {max(history, key=lambda r: r['val'])['epoch']} (validation {best[0]:.2f})")
    net.eval()
    return history
