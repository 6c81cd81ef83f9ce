"""The adversarial rewards: AIRL (ILLC) and GAIL.

AIRL (Fu et al. 2018, paper §III-D). With ``f(s, s') = r_b(s) + γ·(1 − terminated)·h(s') − h(s)``
the discriminator is ``D = exp(f) / (exp(f) + π(a|s)) = σ(f − log π(a|s))``; it is trained with
cross-entropy, expert transitions labelled 1 and policy transitions 0 (the paper writes the same
with the opposite sign convention).

**The policy's reward is ``log D`` (≤ 0) for both AIRL and GAIL**, not AIRL's ``log D − log(1 − D)
= f − log π`` nor GAIL's ``−log(1 − D)``: episodes end at success, and a reward that can be
positive pays the agent for *not* reaching the goal. Measured with ``f − log π`` on the cpu preset:
the rollout success on the training scenes fell from 46 % to 6 % in 54 iterations while the mean
reward rose from −0.9 to +0.3 and episodes got longer. With ``log D ≤ 0`` every step costs,
ending at the goal stops the cost, and the absorbing-state rule of ``train`` makes leaving the
scene cost the worst reward for every step left (see docs/decisions.md).

**Terminals**: a success (or out-of-scene) end is a true terminal, so the potential of
the state after it is masked (``(1 − terminated)·h(s')``): a shaping term must vanish at absorbing
states, otherwise a policy is paid for ending early or late. A truncation (16 steps) is not a true
terminal and keeps ``h(s')`` (and PPO bootstraps there). The last transition of every expert
demonstration reaches the goal and counts as terminated.

GAIL (Ho & Ermon 2016): ``D(s, a) = σ(d(s, a))``, expert 1, policy 0.

Both take a ``Transitions`` batch and read what they use (AIRL: states, next states, terminals and
log π; GAIL: states and actions). ``update_discriminator`` is one iteration's training of either,
with an optional gradient penalty; ``rollout_reward`` is the policy's reward ``log D`` of a
rollout, and ``shaped_rewards`` that reward as PPO takes it (scaled, clipped, absorbing terminals).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torch import nn
from torch.nn import functional as F

from .nets import DEPTH_SCALE_MM, STATE_UNITS, ActorCritic, SmallNet


@dataclass
class Transitions:
    """A batch of transitions as the discriminators read them. ``obs``/``next_obs``: the
    observation entries (``{"rgb", "depth"}``, or ``{"state"}``); ``terminated``: bool ``[B]``
    (a true terminal, whose next state's potential is masked); ``log_pi``: log π(a|s) under the
    current policy; ``action``."""

    obs: dict
    next_obs: dict
    terminated: torch.Tensor
    log_pi: torch.Tensor
    action: torch.Tensor


def _obs(td: TensorDict, keys: tuple[str, ...]) -> dict:
    return {k: td[k] for k in keys}


def expert_transitions(e: TensorDict, net: ActorCritic) -> Transitions:
    """Expert transitions of a demonstration sample (its last one reaches the goal: terminated),
    with log π of the expert's actions under ``net``, observed as ``net`` observes."""
    with torch.no_grad():
        log_pi = net.log_prob(e, e["action"])
    keys = net.obs_keys
    return Transitions(_obs(e, keys), _obs(e["next"], keys), e["next", "done"].reshape(-1), log_pi, e["action"])


def rollout_transitions(p: TensorDict, keys: tuple[str, ...]) -> Transitions:
    """Policy transitions of a (flattened) rollout, observed by the entries ``keys``, with the
    log π recorded when they were sampled."""
    return Transitions(
        _obs(p, keys), _obs(p["next"], keys), p["next", "terminated"].reshape(-1), p["sample_log_prob"], p["action"]
    )


# What each observation entry is divided by on its way into a network (nets.obs_tensor).
INPUT_SCALE = {"rgb": 255.0, "depth": DEPTH_SCALE_MM, "state": STATE_UNITS}


def discriminator_loss(expert_logits: torch.Tensor, policy_logits: torch.Tensor) -> torch.Tensor:
    """Cross-entropy with expert → 1, policy → 0."""
    return F.binary_cross_entropy_with_logits(
        expert_logits, torch.ones_like(expert_logits)
    ) + F.binary_cross_entropy_with_logits(policy_logits, torch.zeros_like(policy_logits))


def policy_reward(logits: torch.Tensor) -> torch.Tensor:
    """``log D = log σ(logit) = −softplus(−logit)``, never positive."""
    return -F.softplus(-logits)


def gradient_penalty(disc: nn.Module, t: Transitions) -> torch.Tensor:
    """R1 (Mescheder et al. 2018): the mean over the batch of the squared norm of the logit's
    gradient with respect to the inputs, in the units the nets see (RGB / 255, depth / 100 mm,
    the state in action units), at expert transitions. Keeps the discriminator smooth where the expert
    is, so that its reward does not jump at the first pixel that tells the two apart."""
    leaves: list[torch.Tensor] = []

    def scaled(o: dict) -> dict:
        out = {}
        for k, v in o.items():
            if v is None:
                out[k] = None
                continue
            leaf = (v.float() / INPUT_SCALE[k]).requires_grad_(True)
            leaves.append(leaf)
            out[k] = leaf * INPUT_SCALE[k]
        return out

    logits = disc.logits(Transitions(scaled(t.obs), scaled(t.next_obs), t.terminated, t.log_pi, t.action))
    grads = torch.autograd.grad(logits.sum(), leaves, create_graph=True, allow_unused=True)
    sq = torch.zeros(logits.shape[0])
    for g in grads:
        if g is not None:
            sq = sq + g.pow(2).flatten(1).sum(1)
    return sq.mean()


def update_discriminator(
    disc: nn.Module,
    opt: torch.optim.Optimizer,
    sample_expert: Callable[[], Transitions],
    sample_policy: Callable[[], Transitions],
    steps: int,
    gp_coef: float = 0.0,
) -> dict:
    """``steps`` minibatches of cross-entropy (plus ``gp_coef`` × ``gradient_penalty``); returns
    the means of ``disc_loss``, ``d_expert`` and ``d_policy`` (D's mean on each) and ``grad_penalty``."""
    out = {"disc_loss": 0.0, "d_expert": 0.0, "d_policy": 0.0, "grad_penalty": 0.0}
    for _ in range(steps):
        e, p = sample_expert(), sample_policy()
        le, lp = disc.logits(e), disc.logits(p)
        loss = discriminator_loss(le, lp)
        if gp_coef > 0:
            gp = gradient_penalty(disc, e)
            loss = loss + gp_coef * gp
            out["grad_penalty"] += gp.item() / steps
        opt.zero_grad()
        loss.backward()
        opt.step()
        out["disc_loss"] += loss.item() / steps
        out["d_expert"] += torch.sigmoid(le).mean().item() / steps
        out["d_policy"] += torch.sigmoid(lp).mean().item() / steps
    return out


@torch.no_grad()
def rollout_reward(disc: nn.Module, t: Transitions, chunk: int = 1024) -> torch.Tensor:
    """The policy's reward ``log D`` of every transition of a rollout (in chunks)."""
    n = t.terminated.shape[0]

    def part(d: dict, sl: slice) -> dict:
        return {k: None if v is None else v[sl] for k, v in d.items()}

    out = []
    for i in range(0, n, chunk):
        sl = slice(i, i + chunk)
        out.append(
            disc.reward(
                Transitions(part(t.obs, sl), part(t.next_obs, sl), t.terminated[sl], t.log_pi[sl], t.action[sl])
            )  # fmt: skip
        )
    return torch.cat(out)


class RunningStd:
    """Running standard deviation of every reward seen (Welford, merged per batch)."""

    def __init__(self):
        self.n, self.mean, self.m2 = 0, 0.0, 0.0

    def update(self, x: torch.Tensor) -> None:
        """Adds a batch."""
        k, mu, var = x.numel(), float(x.mean()), float(x.var(unbiased=False))
        delta, total = mu - self.mean, self.n + k
        self.mean += delta * k / total
        self.m2 += var * k + delta**2 * self.n * k / total
        self.n = total

    @property
    def std(self) -> float:
        """The standard deviation (1 before any data)."""
        return (self.m2 / self.n) ** 0.5 + 1e-8 if self.n > 1 else 1.0

    def scale(self, norm: str) -> float:
        """What rewards are divided by: ``std``, or ``std_or_mean`` = max(std, |mean|), which stays
        finite when D is nearly constant (then ``log D`` / std sat at the clip on every step and
        the clip hid whatever D learned later; docs/experiments/2026-12-15-dagger-upper-bound.md, the β = 0 probe)."""
        if norm == "std":
            return self.std
        if norm == "std_or_mean":
            return max(self.std, abs(self.mean))  # 1 before any data, as std
        raise ValueError(f"reward_norm={norm!r}: expected 'std' or 'std_or_mean'")


def shaped_rewards(
    disc: nn.Module,
    flat: TensorDict,
    keys: tuple[str, ...],
    scale: RunningStd,
    norm: str,
    clip: float,
    max_steps: int,
) -> torch.Tensor:
    """The policy's reward of every transition of a flattened rollout, as PPO sees it.

    ``log D`` ≤ 0 under the updated discriminator (observations: the entries ``keys``), divided
    by its running scale (``norm``; not centred: its sign is what makes reaching the goal early
    worth it) and clipped at ``-clip`` (it spans orders of magnitude as D sharpens). Absorbing
    terminals: success ends the (non-positive) rewards; leaving the scene costs ``clip`` for every
    step left to ``max_steps``, so it is never a way out. ``scale`` is updated with this rollout first.
    """
    reward = rollout_reward(disc, rollout_transitions(flat, keys))
    scale.update(reward)
    reward = (reward / scale.scale(norm)).clamp(min=-clip)
    nxt = flat["next"]
    failed = nxt["terminated"].reshape(-1) & ~nxt["success"].reshape(-1)
    left = (max_steps - nxt["episode_steps"].reshape(-1)).clamp(min=0)
    return reward - clip * failed.float() * left.float()


class AIRL(nn.Module):
    """State-only AIRL discriminator: reward net ``r_b(s)`` and shaping net ``h(s)``, separate weights."""

    def __init__(
        self,
        use_depth: bool,
        gamma: float,
        size: tuple[int, int] = (128, 160),
        pool: str = "flatten",
        logpi_weight: float = 1.0,
        observation: str = "images",
    ):
        super().__init__()
        self.r_b = SmallNet(use_depth, size=size, pool=pool, observation=observation)
        self.h = SmallNet(use_depth, size=size, pool=pool, observation=observation)
        self.gamma = gamma
        self.logpi_weight = logpi_weight

    def f(self, t: Transitions) -> torch.Tensor:
        """``r_b(s) + γ (1 − terminated) h(s') − h(s)``."""
        s, s_next = t.obs, t.next_obs
        keep = 1.0 - t.terminated.float().reshape(-1)
        return self.r_b(s) + self.gamma * keep * self.h(s_next) - self.h(s)

    def logits(self, t: Transitions) -> torch.Tensor:
        """The discriminator's logit ``f − β·log π`` (D = sigmoid of it; β = 1 is AIRL)."""
        return self.f(t) - self.logpi_weight * t.log_pi

    @torch.no_grad()
    def reward(self, t: Transitions) -> torch.Tensor:
        """The policy's reward ``log D = log σ(f − log π)`` (≤ 0)."""
        return policy_reward(self.logits(t))


class GAIL(nn.Module):
    """A discriminator on (s, a)."""

    def __init__(
        self, use_depth: bool, size: tuple[int, int] = (128, 160), pool: str = "flatten", observation: str = "images"
    ):
        super().__init__()
        self.d = SmallNet(use_depth, extra=6, size=size, pool=pool, observation=observation)

    def logits(self, t: Transitions) -> torch.Tensor:
        """The logit of D(s, a)."""
        return self.d(t.obs, t.action)

    @torch.no_grad()
    def reward(self, t: Transitions) -> torch.Tensor:
        """``log D(s, a)`` (≤ 0)."""
        return policy_reward(self.logits(t))
