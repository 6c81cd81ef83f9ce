"""Training configs and presets: ``paper`` (the paper's sizes, for a GPU), ``cpu`` (sized for a
2-core machine), ``state`` (the state-mode sanity task beside the referee, bench/imitation/) and
``tiny`` (seconds; CI smoke runs).

A :class:`Config` is a few run-wide fields and one section per part of the learner (``net``,
``bc``, ``val``, ``rollout``, ``rounds``, ``adversarial``, ``ppo``, ``eval``); a field is named
by its path, ``bc.epochs``, on the command line (``--set bc.epochs=10``) as in :meth:`Config.updated`.
Each field the ``cpu`` preset sets, and the evidence behind it, is listed in docs/decisions.md
("Preset fields"). Runs saved with the flat config of earlier versions load through
``FLAT_NAMES``; runs that used a removed option are refused with its name.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import Any

ALGOS = ("bc", "gail", "illc", "closed-loop")
"""The methods ``illc train --algo`` runs, each named for what it does (docs/decisions.md)."""

# Removed with the options docs/experiments/ rejected; the last commit that had them is tagged
# `rejected-options-2026-12-23` (336de10).
REMOVED_ALGOS = {
    "dagger": "closed-loop (closed-loop SPTA: DAgger whose expert is SPTA planned from the learner's state)",
    "ppo": "illc --set bc.epochs=0 (the adversarial phase from random weights: Table III's w/o prior)",
}
REMOVED_FIELDS = (
    "fovea", "bc_roll_deg", "bc_average", "bc_ema_decay", "bc_swa_epochs", "bc_dart_rollouts", "bc_dart_noise",
    "bc_rollout_labels", "bc_rollout_capacity", "ppo_freeze", "disc_input", "disc_expert", "dagger_refit_samples",
    "dagger_lr_schedule", "phase_keep", "phase_snapshots", "closed_loop_rounds", "val_scenes", "val_seed",
)  # fmt: skip
REMOVED_AT = "tag rejected-options-2026-12-23 (commit 336de10)"


@dataclass
class Net:
    """The actor-critic's shape (illc/nets.py); a prior must share it with the run that loads it."""

    observation: str = "images"
    """``images`` (RGB-D, the task) or ``state`` (the goal relative to the camera, six numbers, no
    images: PROTOCOL.md §3.7, the sanity task that separates the learning algorithm from vision;
    MLPs in place of the convolutions, whose fields it ignores). A state run's evaluations say so."""
    width: int = 160
    """Image width."""
    height: int = 128
    """Image height."""
    use_depth: bool = True
    """RGB-D input (False: the "w/o depth" ablation)."""
    use_rgb: bool = True
    """The policy sees RGB (False: depth alone, which shows no tissue texture to memorize)."""
    channels: list[int] = field(default_factory=lambda: [32, 32, 64, 64, 128, 128])
    """Channels of the 6 conv layers of the shared encoder."""
    strides: list[int] = field(default_factory=list)
    """Stride of each conv layer (empty: 2, 1, 2, 1, 2, 1)."""
    hidden: int = 256
    """Width of the encoder's MLP."""
    pool: str = "flatten"
    """How conv features enter the MLPs: ``flatten`` (keeps where things are) or ``spatial``
    (spatial-softmax keypoints with their depth, and the channel means)."""
    coord_conv: bool = False
    """Add pixel-coordinate channels to the encoder's input (CoordConv)."""


@dataclass
class BC:
    """Behaviour cloning on the demonstrations: the ``bc`` method, and every other method's prior."""

    spta_rate: int = 32
    """SPTA paths per training scene in the offline demonstrations (0 = the expert's path only);
    ``closed-loop`` reads ``rounds.offline_spta`` first."""
    demo_scenes: int = 0
    """Demonstrations of the first K training scenes only (0 = all): fewer demonstrations, so that
    BC falls short of the expert (the regime where GAIL and AIRL are known to beat it). Rollouts
    still start in every training scene."""
    epochs: int = 50
    """Epochs over the demonstrations (0 = "w/o prior policy")."""
    lr: float = 3e-4
    """Learning rate."""
    loss: str = "mse"
    """``mse`` (mean action regressed, std by likelihood around it) or ``nll`` (paper Eq. 5); see bc.py."""
    goal_coef: float = 0.0
    """Weight of the auxiliary loss on the goal's pose relative to the camera (a head of its own;
    the label comes free with every demonstration state; 0 = no head)."""
    weight_decay: float = 0.0
    """AdamW weight decay (0 = Adam)."""
    mirror: bool = False
    """Mirror half of every minibatch left–right, with the action mirrored (illc/augment.py)."""
    jitter: float = 0.0
    """Colour jitter of minibatches (brightness, contrast, channel gains ±this)."""
    select: str = "validation"
    """Which epoch the prior keeps: ``validation`` (the best on ``val.split``, when there is one)
    or ``last``."""


@dataclass
class Val:
    """The validation split: what every choice inside a run reads, and nothing else does."""

    split: str = "val"
    """The split BC's epoch (``bc.select``), the adversarial phase's guard and the rounds' log
    read (never a test split). ``""`` = none (a scene set without a ``val`` split:
    ``ecmsim scenes generate --val N``)."""
    episodes: int = 20
    """Validation episodes per validation scene."""
    every: int = 10
    """Adversarial iterations between validations."""


@dataclass
class Rollout:
    """The learner's own episodes, in the closed-loop rounds and the adversarial phase."""

    num_envs: int = 64
    """Envs collecting rollouts in parallel (one server group over all training scenes)."""
    steps: int = 64
    """Steps per env per iteration or round: ``num_envs × steps`` = the rollout buffer (4096)."""


@dataclass
class Rounds:
    """``closed-loop``'s rounds: collect the learner's states, label them by SPTA, refit (dagger.py)."""

    count: int = 8
    """Rounds of collect (``rollout.num_envs × rollout.steps`` states), aggregate, refit."""
    epochs: int = 1
    """Epochs over all the data per round."""
    average_last: int = 0
    """When > 0, the run keeps the uniform mean of the last ``average_last`` rounds' weights
    (stochastic weight averaging over rounds, ``bc.RoundAverage``) instead of the best validated
    round; the rounds are then not validated one by one. The average never feeds back into the
    rollouts. 0 = keep the best validated round (the last without a ``val.split``)."""
    snapshots: list[int] = field(default_factory=list)
    """Rounds after which the weights a run of that many rounds would keep are also saved, as
    ``policy_round{R}.pt`` (with ``average_last``, the mean of the last rounds up to R): one run
    of many rounds judges fewer rounds too (on ``val``)."""
    offline_spta: int = -1
    """SPTA paths per training scene in closed-loop's offline demonstrations, in place of
    ``bc.spta_rate`` (−1 = ``bc.spta_rate``). The rounds plan SPTA from the policy's own states,
    so the offline paths can go (0: the prior learns from the expert's paths alone, and each
    round's refit costs a third as much)."""


@dataclass
class Adversarial:
    """The adversarial phase of ``illc`` (AIRL) and ``gail``: the discriminator and PPO's rewards."""

    iterations: int = 500
    """PPO iterations."""
    max_minutes: float = 0.0
    """Stop the phase after this wall time (0 = no limit)."""
    value_warmup: int = 5
    """First iterations train only the value head (the prior policy stays as it is)."""
    bc_coef: float = 0.0
    """ILLC: weight of a behaviour-cloning term (``bc.loss`` on a minibatch of the demonstrations,
    mean action only) added to every PPO minibatch, to keep the prior through the phase (0 = the
    paper; GAIL, which has no prior, never has one)."""
    airl_logpi_weight: float = 1.0
    """Weight β of ``log π`` in AIRL's logit ``f − β·log π`` (1 = AIRL)."""
    reward_norm: str = "std"
    """What ``log D`` is divided by: its running ``std``, or ``std_or_mean`` (max of its running std
    and |mean|: a nearly constant D gives a time penalty of about 1 per step, not the clip)."""
    reward_clip: float = 5.0
    """Lower clip of the (scaled) adversarial reward; also the per-step cost after leaving the scene."""
    disc_lr: float = 3e-4
    """Discriminator learning rate (paper: 3e-4)."""
    disc_steps: int = 16
    """Discriminator minibatches per iteration."""
    disc_gp: float = 0.0
    """Weight of the discriminator's R1 gradient penalty at expert transitions (0 = none)."""


@dataclass
class PPO:
    """PPO's update (illc/ppo.py)."""

    lr: float = 1e-5
    """Learning rate (paper: 1e-5)."""
    epochs: int = 10
    """Epochs per iteration."""
    clip: float = 0.2
    """Ratio clip."""
    gamma: float = 0.99
    """Discount (also AIRL's shaping)."""
    lmbda: float = 0.95
    """GAE λ."""
    value_coef: float = 0.5
    """Value loss weight."""
    entropy_coef: float = 0.0
    """Entropy bonus (AIRL's reward already carries −log π)."""
    max_grad_norm: float = 0.5
    """Gradient clipping."""
    target_kl: float = 0.0
    """Stop an iteration's epochs once the mean approximate KL of one exceeds 1.5 × this
    (0 = always ``epochs``)."""


@dataclass
class Eval:
    """How a finished run is evaluated and deployed."""

    episodes: int = 50
    """Evaluation episodes per test scene."""
    envs: int = 64
    """Envs used for evaluation (and validation)."""
    mirror_average: str = "none"
    """Whether the deployed policy (``illc eval``, plots, probes) averages its deterministic action
    with the mirrored view's, mirrored back (exactly left–right equivariant, as the generator is;
    ``ActorCritic.act``): ``none`` or ``eval``. Training and validation act with the network
    alone, so the weights are the same either way. Costs a second forward pass where it acts."""


@dataclass
class Config:
    """Everything a training run depends on (saved with the run as ``config.json``)."""

    algo: str = "illc"
    """``bc``: behaviour cloning on the SPTA-augmented demonstrations (the paper's BC). ``gail``:
    PPO against a GAIL discriminator on the same demonstrations, from random weights (the paper's
    GAIL). ``illc``: the paper's method, the BC prior as ``bc``, then PPO against AIRL (Eq. 6–7).
    ``closed-loop``: ours, beyond the paper: the BC prior refit in rounds on the states it visits,
    labelled by SPTA planned from there to the demonstration's endpoint (illc/dagger.py). None of
    the paper's three puts an expert label on a state the learner reached."""
    seed: int = 0
    """Seeds torch, the server groups and the demonstrations."""
    init_seed: int = -1
    """Seed of torch's generator at the start of a run: the network's initialization, BC's
    minibatch order and augmentation (−1: ``seed``). The data — SPTA paths, the environments —
    follow ``seed``, so that the sources of seed-to-seed spread can be told apart."""
    prior: str = ""
    """A BC prior to start from (a ``bc`` run's ``prior.pt``) instead of training one: the BC phase
    is skipped, and the file is this run's ``prior.pt``. Its network settings, seed and
    demonstrations must be this run's. Lets ILLC start from the BC baseline's own prior at the cost
    of the adversarial phase alone ("" = train the prior)."""
    batch_size: int = 64
    """Minibatch of PPO, the discriminator and BC (paper: 64)."""
    net: Net = field(default_factory=Net)
    bc: BC = field(default_factory=BC)
    val: Val = field(default_factory=Val)
    rollout: Rollout = field(default_factory=Rollout)
    rounds: Rounds = field(default_factory=Rounds)
    adversarial: Adversarial = field(default_factory=Adversarial)
    ppo: PPO = field(default_factory=PPO)
    eval: Eval = field(default_factory=Eval)

    @property
    def torch_seed(self) -> int:
        """The seed of torch's generator: ``init_seed``, or ``seed`` when it is −1."""
        return self.seed if self.init_seed < 0 else self.init_seed

    @property
    def demo_spta_rate(self) -> int:
        """SPTA paths per training scene in this run's demonstrations: ``rounds.offline_spta`` for
        ``closed-loop`` when it is set (≥ 0), else ``bc.spta_rate``."""
        if self.algo == "closed-loop" and self.rounds.offline_spta >= 0:
            return self.rounds.offline_spta
        return self.bc.spta_rate

    def get(self, path: str) -> Any:
        """The value of a field by its path (``"bc.epochs"``, ``"seed"``); KeyError if none."""
        node: Any = self
        for part in path.split("."):
            if not is_dataclass(node) or part not in {f.name for f in fields(node)}:
                raise KeyError(path)
            node = getattr(node, part)
        if is_dataclass(node):
            raise KeyError(path)  # a section, not a field
        return node

    def updated(self, changes: dict[str, Any]) -> Config:
        """A copy with fields replaced by path: ``cfg.updated({"bc.epochs": 2, "algo": "bc"})``.
        A KeyError names a path that is no field."""
        out = copy.deepcopy(self)
        for path, value in changes.items():
            self.get(path)  # exists, and is a field
            *sections, name = path.split(".")
            node = out
            for part in sections:
                node = getattr(node, part)
            setattr(node, name, value)
        return out

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> Config:
        """A config saved by ``to_dict``, or by an earlier version's flat config (its names mapped
        by ``FLAT_NAMES``). A run written before an option was removed is refused with the fields
        that no longer exist, never read without them; fields added since take their defaults; an
        unknown field is refused."""
        removed = sorted(k for k in d if k in REMOVED_FIELDS)
        if removed or d.get("algo") in REMOVED_ALGOS:
            what = ", ".join(removed + ([f"algo={d['algo']}"] if d.get("algo") in REMOVED_ALGOS else []))
            raise ValueError(
                f"{source} was written with options this version removed ({what}; {REMOVED_AT}): "
                "train it again, or check that tag out to read it"
            )
        changes: dict[str, Any] = {}
        unknown = []
        for key, value in d.items():
            if key in SECTIONS and isinstance(value, dict):
                changes.update({f"{key}.{k}": v for k, v in value.items()})
            elif key in FLAT_NAMES:
                changes[FLAT_NAMES[key]] = value
            else:
                changes[key] = value
        for path in changes:
            try:
                cls().get(path)
            except KeyError:
                unknown.append(path)
        if unknown:
            raise ValueError(f"{source}: unknown config fields {', '.join(sorted(unknown))} (illc/presets.py)")
        return cls().updated(changes)

    def to_dict(self) -> dict:
        """As a plain nested dict (saved in the run folder)."""
        return asdict(self)


SECTIONS = ("net", "bc", "val", "rollout", "rounds", "adversarial", "ppo", "eval")
"""The config's sections, in order."""


def field_paths(cfg: Config | None = None) -> list[str]:
    """Every field's path, sections' fields as ``section.field`` (what ``--set`` takes)."""
    cfg = cfg or Config()
    paths = []
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if is_dataclass(value):
            paths.extend(f"{f.name}.{g.name}" for g in fields(value))
        else:
            paths.append(f.name)
    return paths


# The flat names of the configs saved before the sections existed, and their paths now.
FLAT_NAMES = {
    **{k: f"net.{k}" for k in ("width", "height", "use_depth", "use_rgb", "channels", "strides", "hidden", "pool",
                                "coord_conv")},
    "spta_rate": "bc.spta_rate", "bc_epochs": "bc.epochs", "bc_lr": "bc.lr", "bc_loss": "bc.loss",
    "bc_goal_coef": "bc.goal_coef", "bc_weight_decay": "bc.weight_decay", "bc_mirror": "bc.mirror",
    "bc_jitter": "bc.jitter", "bc_select": "bc.select",
    "val_split": "val.split", "val_episodes": "val.episodes", "val_every": "val.every",
    "num_envs": "rollout.num_envs", "rollout_steps": "rollout.steps",
    "dagger_rounds": "rounds.count", "dagger_epochs": "rounds.epochs", "dagger_swa_rounds": "rounds.average_last",
    "dagger_snapshots": "rounds.snapshots", "closed_loop_offline_spta": "rounds.offline_spta",
    **{k: f"adversarial.{k}" for k in ("iterations", "max_minutes", "value_warmup", "bc_coef", "airl_logpi_weight",
                                        "reward_norm", "reward_clip", "disc_lr", "disc_steps", "disc_gp")},
    "ppo_lr": "ppo.lr", "ppo_epochs": "ppo.epochs",
    **{k: f"ppo.{k}" for k in ("clip", "gamma", "lmbda", "value_coef", "entropy_coef", "max_grad_norm", "target_kl")},
    "eval_episodes": "eval.episodes", "eval_envs": "eval.envs", "mirror_average": "eval.mirror_average",
}  # fmt: skip


def _preset(**changes: Any) -> Config:
    return Config().updated(changes)


# Sized for 2 cores (docs/decisions.md, "Preset fields": each field, and whether `val` chose it
# or a test split did before the val split existed, in which case it awaits its confirmation on val).
_CPU = _preset(
    **{
        "net.width": 80,
        "net.height": 64,
        "net.channels": [16, 16, 32, 32, 32, 32],
        "net.hidden": 128,
        "net.pool": "spatial",
        "net.coord_conv": True,
        "net.strides": [2, 1, 2, 1, 1, 1],
        "bc.epochs": 10,
        "bc.lr": 1e-3,
        "bc.goal_coef": 1.0,
        "bc.mirror": True,
        "bc.jitter": 0.2,
        "bc.weight_decay": 0.01,
        "bc.select": "last",
        "val.episodes": 8,
        "val.every": 10,
        "rollout.num_envs": 32,
        "rollout.steps": 32,
        "rounds.count": 32,
        "rounds.offline_spta": 0,
        "rounds.average_last": 8,
        "adversarial.iterations": 10,
        "adversarial.max_minutes": 10.0,  # a guard for slower machines: 10 iterations take ≈ 3 min alone here
        "adversarial.bc_coef": 100.0,
        "adversarial.disc_steps": 16,
        "adversarial.disc_gp": 10.0,
        "adversarial.value_warmup": 5,
        "ppo.lr": 3e-5,
        "ppo.epochs": 4,
        "ppo.target_kl": 0.02,
        "eval.episodes": 50,
        "eval.mirror_average": "eval",
    }
)  # fmt: skip

# The state-mode sanity task beside the referee (bench/imitation/, docs/experiments/
# 2026-12-24-imitation-referee.md): the cpu preset's learner on the goal-relative state, with the
# referee's demonstrations (the expert's raw paths of 4 training scenes), BC epochs, episodes
# (160×128), rollout buffer (64 envs × 64 steps = 4096) and frame budget (50 iterations = 204 800
# frames). Nothing here was chosen on a result: each value is the referee's, or says that images
# are not there (no colour jitter, no goal head: the state is the goal).
_STATE = _CPU.updated(
    {
        "net.observation": "state",
        "net.width": 160,
        "net.height": 128,
        "net.hidden": 256,
        "bc.spta_rate": 0,
        "bc.demo_scenes": 4,
        "bc.epochs": 50,
        "bc.goal_coef": 0.0,
        "bc.jitter": 0.0,
        "rollout.num_envs": 64,
        "rollout.steps": 64,
        "adversarial.iterations": 50,
        "adversarial.max_minutes": 0.0,
    }
)

PRESETS: dict[str, Config] = {
    "paper": Config(),
    "cpu": _CPU,
    "state": _STATE,
    "tiny": _preset(
        **{
            "net.width": 16,
            "net.height": 16,
            "net.channels": [8, 8, 8, 8, 8, 8],
            "net.hidden": 32,
            "bc.spta_rate": 1,
            "bc.epochs": 1,
            "batch_size": 16,
            "val.episodes": 2,
            "rollout.num_envs": 4,
            "rollout.steps": 8,
            "rounds.count": 2,
            "adversarial.iterations": 2,
            "adversarial.disc_steps": 2,
            "adversarial.value_warmup": 1,
            "ppo.epochs": 1,
            "eval.episodes": 2,
            "eval.envs": 8,
        }
    ),  # fmt: skip
}


def preset(name: str, changes: dict[str, Any] | None = None) -> Config:
    """A copy of preset ``name`` with fields replaced by path (None values are left as they are)."""
    if name not in PRESETS:
        raise KeyError(f"no preset {name!r} (have: {', '.join(PRESETS)})")
    return PRESETS[name].updated({k: v for k, v in (changes or {}).items() if v is not None})


__all__ = [
    "ALGOS", "BC", "PPO", "PRESETS", "Adversarial", "Config", "Eval", "FLAT_NAMES", "Net", "REMOVED_ALGOS",
    "REMOVED_AT", "REMOVED_FIELDS", "SECTIONS", "Rollout", "Rounds", "Val", "field_paths", "preset",
]  # fmt: skip
