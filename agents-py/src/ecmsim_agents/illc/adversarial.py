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
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .nets import SmallNet


def discriminator_loss(expert_logits: torch.Tensor, policy_logits: torch.Tensor) -> torch.Tensor:
    """Cross-entropy with expert → 1, policy → 0."""
    return F.binary_cross_entropy_with_logits(
        expert_logits, torch.ones_like(expert_logits)
    ) + F.binary_cross_entropy_with_logits(policy_logits, torch.zeros_like(policy_logits))


def policy_reward(logits: torch.Tensor) -> torch.Tensor:
    """``log D = log σ(logit) = −softplus(−logit)``, never positive."""
    return -F.softplus(-logits)


class AIRL(nn.Module):
    """State-only AIRL discriminator: reward net ``r_b(s)`` and shaping net ``h(s)``, separate weights."""

    def __init__(
        self,
        use_depth: bool,
        gamma: float,
        size: tuple[int, int] = (128, 160),
        pool: str = "flatten",
        logpi_weight: float = 1.0,
    ):
        super().__init__()
        self.r_b = SmallNet(use_depth, size=size, pool=pool)
        self.h = SmallNet(use_depth, size=size, pool=pool)
        self.gamma = gamma
        self.logpi_weight = logpi_weight

    def f(self, s: dict, s_next: dict, terminated: torch.Tensor) -> torch.Tensor:
        """``r_b(s) + γ (1 − terminated) h(s') − h(s)``."""
        keep = 1.0 - terminated.float().reshape(-1)
        return (
            self.r_b(s["rgb"], s.get("depth"))
            + self.gamma * keep * self.h(s_next["rgb"], s_next.get("depth"))
            - self.h(s["rgb"], s.get("depth"))
        )

    def logits(self, s, s_next, terminated, log_pi: torch.Tensor) -> torch.Tensor:
        """The discriminator's logit ``f − β·log π`` (D = sigmoid of it; β = 1 is AIRL)."""
        return self.f(s, s_next, terminated) - self.logpi_weight * log_pi

    @torch.no_grad()
    def reward(self, s, s_next, terminated, log_pi: torch.Tensor) -> torch.Tensor:
        """The policy's reward ``log D = log σ(f − log π)`` (≤ 0)."""
        return policy_reward(self.logits(s, s_next, terminated, log_pi))


class GAIL(nn.Module):
    """A discriminator on (s, a)."""

    def __init__(self, use_depth: bool, size: tuple[int, int] = (128, 160), pool: str = "flatten"):
        super().__init__()
        self.d = SmallNet(use_depth, extra=6, size=size, pool=pool)

    def logits(self, s, s_next, terminated, log_pi, actions: torch.Tensor) -> torch.Tensor:
        """The logit of D(s, a)."""
        return self.d(s["rgb"], s.get("depth"), actions)

    @torch.no_grad()
    def reward(self, s, s_next, terminated, log_pi, actions: torch.Tensor) -> torch.Tensor:
        """``log D(s, a)`` (≤ 0)."""
        return policy_reward(self.logits(s, s_next, terminated, log_pi, actions))
