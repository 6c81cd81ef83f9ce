"""PPO on TorchRL: rollouts from a ``Collector`` over the server's TorchRL env (one group over all
training scenes), advantages by TorchRL's GAE, and one fused clipped loss for the shared-encoder
actor-critic (TorchRL's ``ClipPPOLoss`` would run the shared encoder twice per minibatch)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives.value.functional import generalized_advantage_estimate

from .nets import ActorCritic


class _Act(nn.Module):
    """The actor-critic as a collector policy: samples ``action`` and records what PPO needs."""

    def __init__(self, net: ActorCritic):
        super().__init__()
        self.net = net

    def forward(self, *obs):
        """Samples an action for the observation entries of ``net.obs_keys``, in order."""
        return self.net.act(dict(zip(self.net.obs_keys, obs, strict=True)))


def collector_policy(net: ActorCritic) -> TensorDictModule:
    """The observation (``net.obs_keys``) → ``action``, ``u`` (pre-tanh), ``sample_log_prob``,
    ``state_value``."""
    return TensorDictModule(
        _Act(net), in_keys=list(net.obs_keys), out_keys=["action", "u", "sample_log_prob", "state_value"]
    )


def gae(
    reward: torch.Tensor,
    value: torch.Tensor,
    next_value: torch.Tensor,
    done: torch.Tensor,
    terminated: torch.Tensor,
    gamma: float,
    lmbda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and value targets for ``[N, T]`` rollouts (TorchRL's GAE).

    At a terminated step nothing is bootstrapped; at a truncated one (done but not terminated) the
    value of the final observation is (``next_value`` is computed on it, before the reset).
    """

    def col(x):
        return x.reshape(*reward.shape[:2], 1)

    adv, target = generalized_advantage_estimate(
        gamma, lmbda, col(value), col(next_value), col(reward), col(done).bool(), col(terminated).bool()
    )
    return adv.squeeze(-1), target.squeeze(-1)


@torch.no_grad()
def set_advantages(
    net: ActorCritic,
    flat: TensorDict,
    reward: torch.Tensor,
    shape: tuple[int, int],
    gamma: float,
    lmbda: float,
) -> None:
    """Writes ``advantage`` and ``value_target`` into a flattened ``[N·T]`` rollout of ``shape``
    ``(N, T)`` with its ``reward``, bootstrapping from ``net``'s value of each next state."""
    n, t = shape
    next_value = net(flat["next"])[2]
    adv, target = gae(
        reward.view(n, t),
        flat["state_value"].view(n, t),
        next_value.view(n, t),
        flat["next", "done"].view(n, t),
        flat["next", "terminated"].view(n, t),
        gamma,
        lmbda,
    )
    flat["advantage"], flat["value_target"] = adv.reshape(-1), target.reshape(-1)


def ppo_loss(net: ActorCritic, batch: TensorDict, cfg, value_only: bool = False):
    """The clipped surrogate + value loss (+ entropy bonus) of one minibatch; returns (loss, stats)."""
    mu, log_std, v = net(batch)
    logp = net.log_prob_u(mu, log_std, batch["u"])
    ratio = torch.exp(logp - batch["sample_log_prob"])
    adv = batch["advantage"]
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    surrogate = torch.min(ratio * adv, ratio.clamp(1 - cfg.ppo.clip, 1 + cfg.ppo.clip) * adv).mean()
    value_loss = 0.5 * ((v - batch["value_target"]) ** 2).mean()
    # A sample-based entropy estimate (the tanh-Gaussian has no closed form).
    entropy = -logp.mean()
    loss = cfg.ppo.value_coef * value_loss
    if not value_only:
        loss = loss - surrogate - cfg.ppo.entropy_coef * entropy
    with torch.no_grad():
        stats = {
            "value_loss": float(value_loss),
            "approx_kl": float((batch["sample_log_prob"] - logp).mean()),
            "clip_frac": float(((ratio - 1).abs() > cfg.ppo.clip).float().mean()),
        }
    return loss, stats


def ppo_update(
    net: ActorCritic,
    opt: torch.optim.Optimizer,
    flat: TensorDict,
    cfg,
    value_only: bool = False,
    extra_loss: Callable[[], tuple[torch.Tensor, dict]] | None = None,
) -> dict:
    """``cfg.ppo.epochs`` epochs of minibatches over a rollout with ``advantage`` and
    ``value_target``; ``extra_loss()`` (e.g. the BC term) is added to every minibatch's loss when
    the policy trains. With ``cfg.ppo.target_kl`` > 0 the epochs stop once an epoch's mean approximate
    KL exceeds 1.5 × the target (the policy has moved far enough on this data). Returns the mean
    of each statistic and ``ppo_epochs_run``."""
    sums: dict[str, float] = {}
    batches = epochs_run = 0
    for _ in range(cfg.ppo.epochs):
        kl_sum, kl_n = 0.0, 0
        for idx in torch.randperm(len(flat)).split(cfg.batch_size):
            loss, stats = ppo_loss(net, flat[idx], cfg, value_only=value_only)
            if extra_loss is not None and not value_only:
                extra, extra_stats = extra_loss()
                loss = loss + extra
                stats.update(extra_stats)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.ppo.max_grad_norm)
            opt.step()
            for k, v in stats.items():
                sums[k] = sums.get(k, 0.0) + v
            batches += 1
            kl_sum, kl_n = kl_sum + stats["approx_kl"], kl_n + 1
        epochs_run += 1
        if cfg.ppo.target_kl > 0 and not value_only and kl_sum / max(kl_n, 1) > 1.5 * cfg.ppo.target_kl:
            break
    out = {k: v / max(batches, 1) for k, v in sums.items()}
    out["ppo_epochs_run"] = epochs_run
    return out
