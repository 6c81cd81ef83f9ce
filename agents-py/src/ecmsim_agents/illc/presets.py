"""Training presets: ``paper`` (the paper's sizes, for a GPU), ``cpu`` (sized for a 2-core machine)
and ``tiny`` (seconds; CI smoke runs). Every field can be overridden from the CLI. Each field the
``cpu`` preset sets, and the evidence behind it, is listed in docs/decisions.md ("Preset fields").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

ALGOS = ("bc", "gail", "illc", "closed-loop")
"""The methods ``illc train --algo`` runs, each named for what it does (docs/decisions.md)."""

# Removed with the options docs/results.md rejected; the last commit that had them is tagged
# `rejected-options-2026-12-23` (336de10).
REMOVED_ALGOS = {
    "dagger": "closed-loop (closed-loop SPTA: DAgger whose expert is SPTA planned from the learner's state)",
    "ppo": "illc --set bc_epochs=0 (the adversarial phase from random weights: Table III's w/o prior)",
}
REMOVED_FIELDS = (
    "fovea", "bc_roll_deg", "bc_average", "bc_ema_decay", "bc_swa_epochs", "bc_dart_rollouts", "bc_dart_noise",
    "bc_rollout_labels", "bc_rollout_capacity", "ppo_freeze", "disc_input", "disc_expert", "dagger_refit_samples",
    "dagger_lr_schedule", "phase_keep", "phase_snapshots", "closed_loop_rounds", "val_scenes", "val_seed",
)  # fmt: skip
REMOVED_AT = "tag rejected-options-2026-12-23 (commit 336de10)"


@dataclass
class Config:
    """Everything a training run depends on (saved with the run)."""

    algo: str = "illc"
    """``bc``: behaviour cloning on the SPTA-augmented demonstrations (the paper's BC). ``gail``:
    PPO against a GAIL discriminator on the same demonstrations, from random weights (the paper's
    GAIL). ``illc``: the paper's method, the BC prior as ``bc``, then PPO against AIRL (Eq. 6–7).
    ``closed-loop``: ours, beyond the paper: the BC prior refit in rounds on the states it visits,
    labelled by SPTA planned from there to the demonstration's endpoint (illc/dagger.py). None of
    the paper's three puts an expert label on a state the learner reached."""
    seed: int = 0
    """Seeds torch, the server groups and the demonstrations."""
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
    hidden: int = 256
    """Width of the encoder's MLP."""
    pool: str = "flatten"
    """How conv features enter the MLPs: ``flatten`` (keeps where things are) or ``spatial``
    (spatial-softmax keypoints with their depth, and the channel means)."""
    coord_conv: bool = False
    """Add pixel-coordinate channels to the encoder's input (CoordConv)."""
    strides: list[int] = field(default_factory=list)
    """Stride of each conv layer (empty: 2, 1, 2, 1, 2, 1)."""
    bc_loss: str = "mse"
    """``mse`` (mean action regressed, std by likelihood around it) or ``nll`` (paper Eq. 5); see bc.py."""
    bc_goal_coef: float = 0.0
    """Weight of the auxiliary loss on the goal's pose relative to the camera (a head of its own;
    the label comes free with every demonstration state; 0 = no head)."""
    bc_weight_decay: float = 0.0
    """AdamW weight decay of behaviour cloning (0 = Adam)."""
    val_split: str = "val"
    """The split every choice inside a run reads, and nothing else does (never a test split): BC's
    epoch (``bc_select``), the adversarial phase's guard and the rounds' log. ``""`` = none (a
    scene set without a ``val`` split: ``ecmsim scenes generate --val N``)."""
    val_episodes: int = 20
    """Validation episodes per validation scene."""
    bc_select: str = "validation"
    """Which BC epoch the prior keeps: ``validation`` (the best on ``val_split``, when there is
    one) or ``last``."""
    val_every: int = 10
    """Adversarial iterations between validations."""
    bc_mirror: bool = False
    """Mirror half of every BC minibatch left–right, with the action mirrored (illc/augment.py)."""
    bc_jitter: float = 0.0
    """Colour jitter of BC minibatches (brightness, contrast, channel gains ±this)."""
    mirror_average: str = "none"
    """Whether the deployed policy (``illc eval``, plots, probes) averages its deterministic action
    with the mirrored view's, mirrored back (exactly left–right equivariant, as the generator is;
    ``ActorCritic.act``): ``none`` or ``eval``. Training and validation act with the network alone,
    so the weights are the same either way. Costs a second forward pass where it acts."""
    airl_logpi_weight: float = 1.0
    """Weight β of ``log π`` in AIRL's logit ``f − β·log π`` (1 = AIRL)."""
    bc_coef: float = 0.0
    """ILLC: weight of a behaviour-cloning term (``bc_loss`` on a minibatch of the demonstrations,
    mean action only) added to every PPO minibatch, to keep the prior through the adversarial phase
    (0 = the paper; GAIL, which has no prior, never has one)."""
    init_seed: int = -1
    """Seed of torch's generator at the start of a run: the network's initialization, BC's
    minibatch order and augmentation (−1: ``seed``). The data — SPTA paths, the environments —
    follow ``seed``, so that the sources of seed-to-seed spread can be told apart."""
    prior: str = ""
    """A BC prior to start from (a ``bc`` run's ``prior.pt``) instead of training one: the BC phase
    is skipped, and the file is this run's ``prior.pt``. Its network settings, seed and
    demonstrations must be this run's. Lets ILLC start from the BC baseline's own prior at the cost
    of the adversarial phase alone ("" = train the prior)."""
    spta_rate: int = 32
    """SPTA paths per training scene in the offline demonstrations (0 = the expert's path only);
    ``closed-loop`` reads ``closed_loop_offline_spta`` first."""
    bc_epochs: int = 50
    """Behaviour-cloning epochs over the demonstrations (the prior; 0 = "w/o prior policy")."""
    bc_lr: float = 3e-4
    """Behaviour-cloning learning rate."""
    num_envs: int = 64
    """Envs collecting rollouts in parallel (one server group over all training scenes)."""
    rollout_steps: int = 64
    """Steps per env per iteration: num_envs × rollout_steps = the rollout buffer (4096)."""
    iterations: int = 500
    """PPO iterations."""
    max_minutes: float = 0.0
    """Stop the adversarial phase after this wall time (0 = no limit)."""
    ppo_lr: float = 1e-5
    """PPO learning rate (paper: 1e-5)."""
    ppo_epochs: int = 10
    """PPO epochs per iteration."""
    batch_size: int = 64
    """Minibatch of PPO, the discriminator and BC (paper: 64)."""
    clip: float = 0.2
    """PPO ratio clip."""
    gamma: float = 0.99
    """Discount."""
    lmbda: float = 0.95
    """GAE λ."""
    value_coef: float = 0.5
    """Value loss weight."""
    entropy_coef: float = 0.0
    """Entropy bonus (AIRL's reward already carries −log π)."""
    reward_norm: str = "std"
    """What ``log D`` is divided by: its running ``std``, or ``std_or_mean`` (max of its running std
    and |mean|: a nearly constant D gives a time penalty of about 1 per step, not the clip)."""
    reward_clip: float = 5.0
    """Lower clip of the (scaled) adversarial reward; also the per-step cost after leaving the scene."""
    max_grad_norm: float = 0.5
    """Gradient clipping."""
    value_warmup: int = 5
    """First iterations train only the value head (the prior policy stays as it is)."""
    target_kl: float = 0.0
    """Stop an iteration's PPO epochs once the mean approximate KL of one exceeds 1.5 × this
    (0 = always ``ppo_epochs``)."""
    disc_gp: float = 0.0
    """Weight of the discriminator's R1 gradient penalty at expert transitions (0 = none)."""
    disc_lr: float = 3e-4
    """Discriminator learning rate (paper: 3e-4)."""
    disc_steps: int = 16
    """Discriminator minibatches per iteration."""
    dagger_rounds: int = 8
    """closed-loop: rounds of collect (``num_envs × rollout_steps`` states), aggregate, refit."""
    dagger_epochs: int = 1
    """closed-loop: epochs over all the data per round."""
    dagger_swa_rounds: int = 0
    """closed-loop: when > 0, the run keeps the uniform mean of the last ``dagger_swa_rounds``
    rounds' weights (stochastic weight averaging over rounds, ``bc.RoundAverage``) instead of the
    best validated round; the rounds are then not validated one by one. The average never feeds
    back into the rollouts. 0 = keep the best validated round (the last without a ``val_split``)."""
    dagger_snapshots: list[int] = field(default_factory=list)
    """closed-loop: rounds after which the weights kept so far are also saved, as
    ``policy_round{R}.pt``: one run of many rounds judges fewer rounds too (on ``val``)."""
    closed_loop_offline_spta: int = -1
    """closed-loop: SPTA paths per training scene in its offline demonstrations, in place of
    ``spta_rate`` (−1 = ``spta_rate``). The rounds plan SPTA from the policy's own states, so the
    offline paths can go (0: the prior learns from the expert's paths alone, and each round's refit
    costs a third as much)."""
    eval_episodes: int = 50
    """Evaluation episodes per test scene."""
    eval_envs: int = 64
    """Envs used for evaluation."""

    @property
    def torch_seed(self) -> int:
        """The seed of torch's generator: ``init_seed``, or ``seed`` when it is −1."""
        return self.seed if self.init_seed < 0 else self.init_seed

    @property
    def demo_spta_rate(self) -> int:
        """SPTA paths per training scene in this run's demonstrations: ``closed_loop_offline_spta``
        for ``closed-loop`` when it is set (≥ 0), else ``spta_rate``."""
        if self.algo == "closed-loop" and self.closed_loop_offline_spta >= 0:
            return self.closed_loop_offline_spta
        return self.spta_rate

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> Config:
        """A config saved by ``to_dict``. A run written before an option was removed is refused
        with the fields that no longer exist, never read without them; fields added since take
        their defaults."""
        names = {f.name for f in fields(cls)}
        gone = sorted(k for k in d if k not in names)
        if gone or d.get("algo") in REMOVED_ALGOS:
            what = ", ".join(gone + ([f"algo={d['algo']}"] if d.get("algo") in REMOVED_ALGOS else []))
            raise ValueError(
                f"{source} was written with options this version removed ({what}; {REMOVED_AT}): "
                "train it again, or check that tag out to read it"
            )
        return cls(**d)

    def to_dict(self) -> dict:
        """As a plain dict (saved in the run folder)."""
        return asdict(self)


PRESETS: dict[str, Config] = {
    "paper": Config(),
    # Sized for 2 cores (docs/decisions.md, "Preset fields": each field, and whether `val`
    # chose it or a test split did before the val split existed, in which case it awaits its
    # confirmation on val).
    "cpu": Config(
        width=80,
        height=64,
        channels=[16, 16, 32, 32, 32, 32],
        hidden=128,
        pool="spatial",
        coord_conv=True,
        strides=[2, 1, 2, 1, 1, 1],
        bc_epochs=10,
        bc_lr=1e-3,
        bc_goal_coef=1.0,
        bc_mirror=True,
        bc_jitter=0.2,
        mirror_average="eval",
        bc_weight_decay=0.01,
        val_episodes=8,
        val_every=10,
        bc_select="last",
        dagger_rounds=32,
        closed_loop_offline_spta=0,
        dagger_swa_rounds=8,
        num_envs=32,
        rollout_steps=32,
        iterations=10,
        max_minutes=10.0,  # a guard for slower machines: 10 iterations take ≈ 3 min alone here
        ppo_lr=3e-5,
        ppo_epochs=4,
        target_kl=0.02,
        bc_coef=100.0,
        disc_steps=16,
        disc_gp=10.0,
        value_warmup=5,
        eval_episodes=50,
    ),
    "tiny": Config(
        width=16,
        height=16,
        channels=[8, 8, 8, 8, 8, 8],
        hidden=32,
        spta_rate=1,
        bc_epochs=1,
        num_envs=4,
        rollout_steps=8,
        iterations=2,
        ppo_epochs=1,
        batch_size=16,
        disc_steps=2,
        value_warmup=1,
        val_episodes=2,
        dagger_rounds=2,
        eval_episodes=2,
        eval_envs=8,
    ),
}


def preset(name: str, **overrides) -> Config:
    """A preset with some fields replaced."""
    if name not in PRESETS:
        raise KeyError(f"no preset {name!r} (have: {', '.join(PRESETS)})")
    return replace(PRESETS[name], **{k: v for k, v in overrides.items() if v is not None})
