"""Training presets: ``paper`` (the paper's sizes, for a GPU), ``cpu`` (sized for a 2-core machine)
and ``tiny`` (seconds; CI smoke runs). Every field can be overridden from the CLI."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace


@dataclass
class Config:
    """Everything a training run depends on (saved with the run)."""

    algo: str = "illc"
    """illc (BC prior + PPO/AIRL), bc, gail (PPO + GAIL reward), ppo (PPO/AIRL without the prior),
    dagger (the BC prior refit on states its rollouts visit, labelled by the served expert, which
    is SPTA planned from those states: closed-loop SPTA; illc/dagger.py)."""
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
    fovea: bool = False
    """Foveated input: rendered at ``width × height``, the encoder sees the whole view at half that
    size and its centre half at full resolution, each through a conv stack of its own
    (``nets.fovea_views``): the resolution where the goal's instruments are, at twice the cost
    of the half-size input rather than four times."""
    channels: list[int] = field(default_factory=lambda: [32, 32, 64, 64, 128, 128])
    """Channels of the 6 conv layers of the shared encoder."""
    hidden: int = 256
    """Width of the encoder's MLP."""
    pool: str = "flatten"
    """How conv features enter the MLPs: ``flatten`` (keeps where things are) or ``mean`` (global
    average pooling, position-blind; the first version's choice, kept for comparison)."""
    coord_conv: bool = False
    """Add pixel-coordinate channels to the encoder's input (CoordConv)."""
    strides: list[int] = field(default_factory=list)
    """Stride of each conv layer (empty: 2, 1, 2, 1, 2, 1)."""
    bc_loss: str = "mse"
    """``mse`` (mean action regressed, std by likelihood around it) or ``nll`` (paper Eq. 5); see bc.py."""
    bc_goal_coef: float = 0.0
    """Weight of the auxiliary loss on the goal's pose relative to the camera (a head of its own;
    the label comes free with every demonstration state; 0 = no head)."""
    bc_roll_deg: float = 0.0
    """Roll half of each BC minibatch about the optical axis by up to ± this (degrees), with the
    goal label rolled exactly; those samples train the goal head only (needs ``bc_goal_coef``)."""
    bc_weight_decay: float = 0.0
    """AdamW weight decay of behaviour cloning (0 = Adam)."""
    val_scenes: int = 0
    """Training scenes held out as validation (never trained on): BC keeps its best epoch on them,
    and the adversarial phase is watched on them (0 = none)."""
    val_episodes: int = 20
    """Validation episodes per held-out scene."""
    bc_select: str = "validation"
    """Which BC epoch the prior keeps: ``validation`` (the best on the held-out scenes, when there
    are any) or ``last``. Validation over 8 scenes × 20 episodes is noisy enough to pick a worse
    epoch (docs/results.md, "Learning v2"); the held-out scenes still guard the adversarial phase."""
    bc_average: str = "none"
    """Weights the prior keeps instead of an epoch's: ``none``, ``ema`` (an exponential moving
    average over the optimizer steps) or ``swa`` (the mean of the last ``bc_swa_epochs`` epochs'
    ends); see ``bc.WeightAverages``. Every BC run also writes both as ``prior_ema.pt`` and
    ``prior_swa.pt``, so that the choice can be judged without a second run."""
    bc_ema_decay: float = 0.999
    """Decay of the EMA per optimizer step (0.999: a horizon of about 1000 steps, 3 epochs of the
    cpu preset)."""
    bc_swa_epochs: int = 5
    """Epochs whose final weights SWA averages (the last ones)."""
    val_every: int = 10
    """Adversarial iterations between validations."""
    bc_mirror: bool = False
    """Mirror half of every BC minibatch left–right, with the action mirrored (illc/augment.py)."""
    bc_jitter: float = 0.0
    """Colour jitter of BC minibatches (brightness, contrast, channel gains ±this)."""
    bc_dart_rollouts: int = 0
    """BC: rollouts of the served expert acting with Gaussian noise (DART, Laskey et al. 2017) on
    the training scenes, each ``num_envs × rollout_steps`` states labelled with the expert's action
    there (closed-loop SPTA, the rule of ``closed_loop_rounds``), added to BC's data alone: the
    states beside the expert's paths that a learner drifts into, with no learner in the loop. The
    discriminator and the closed-loop rounds keep the demonstrations; a run whose rounds replace
    the offline augmentation has none (``demo_dart_rollouts``). 0 = none."""
    bc_dart_noise: float = 0.5
    """BC: the standard deviation of the noise added to the expert's normalized action when it acts
    in ``bc_dart_rollouts`` (clipped to ±1; the label stays the expert's action)."""
    mirror_average: str = "none"
    """Where the deterministic policy averages its action with the mirrored view's, mirrored back
    (exactly left–right equivariant, as the generator is; ``ActorCritic.act``): ``none``, ``eval``
    (the policy a finished run deploys: ``illc eval``, plots, probes; training acts with the network
    alone, so the weights are those of ``none``) or ``all`` (also the validation and the closed-loop
    rounds' rollouts during training). Costs a second forward pass where it acts. Older runs saved
    a bool, read as ``all`` / ``none``."""
    airl_logpi_weight: float = 1.0
    """Weight β of ``log π`` in AIRL's logit ``f − β·log π`` (1 = AIRL)."""
    bc_coef: float = 0.0
    """Weight of a behaviour-cloning term (``bc_loss`` on an expert minibatch, mean action only)
    added to every PPO minibatch, to keep the prior through the adversarial phase (0 = the paper)."""
    bc_rollout_labels: bool = False
    """DAgger inside PPO: every state the adversarial phase's rollouts visit is labelled with the
    served expert's action (closed-loop SPTA, as in ``closed_loop_rounds``), and the BC term
    (``bc_coef``) averages its loss on demonstrations with its loss on those states, so the policy
    is held on the states it reaches, not only on the expert's."""
    bc_rollout_capacity: int = 16384
    """States the phase's labelled-state buffer keeps (the oldest go first)."""
    ppo_freeze: str = "none"
    """What of the prior the adversarial phase leaves as it is: ``none``, ``conv`` (the conv stack
    and keypoints: PPO moves the MLP and the heads) or ``encoder`` (only the heads move)."""
    init_seed: int = -1
    """Seed of torch's generator at the start of a run: the network's initialization, BC's
    minibatch order and augmentation (−1: ``seed``). The data — SPTA paths, the environments, and
    the held-out scenes unless ``val_seed`` says otherwise — follow ``seed``, so that the sources of
    seed-to-seed spread can be told apart."""
    val_seed: int = -1
    """Seed of the draw of the held-out validation scenes (−1: ``seed``), to tell the held-out
    scenes' share of the seed-to-seed spread from the SPTA paths'."""
    prior: str = ""
    """A BC prior to start from (a run's ``prior.pt``) instead of training one: the BC phase is
    skipped, and the file is this run's ``prior.pt``. Its network settings must be this run's, and
    with validation scenes so must its seed and ``val_scenes`` (the scenes it never saw). Lets
    every adversarial-phase variant, GAIL included, start from the same prior at the cost of the
    adversarial phase alone ("" = train the prior as ``algo`` says)."""
    spta_rate: int = 32
    """SPTA paths per training scene in the offline demonstrations (0 = the expert's path only);
    a run that refines its prior in closed-loop rounds reads ``closed_loop_offline_spta`` first."""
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
    disc_input: str = "pixels"
    """What AIRL's ``r_b`` and ``h`` read: ``pixels`` (the paper's small CNNs) or ``prior`` (MLPs on a
    frozen copy of the BC prior's features and goal prediction; ``PriorFeatureAIRL``)."""
    disc_expert: str = "demos"
    """The discriminator's expert transitions: ``demos`` (the BC data: the expert's paths and their
    SPTA augmentations) or ``paths`` (the expert's own paths alone, path 0 of each scene)."""
    disc_lr: float = 3e-4
    """Discriminator learning rate (paper: 3e-4)."""
    disc_steps: int = 16
    """Discriminator minibatches per iteration."""
    dagger_rounds: int = 8
    """DAgger: rounds of collect (``num_envs × rollout_steps`` states), aggregate, refit."""
    dagger_epochs: int = 1
    """DAgger: epochs over all the data per round."""
    dagger_refit_samples: int = 0
    """DAgger: when > 0, each round's refit is ``dagger_epochs`` passes over that many samples drawn
    uniformly (without repeats) from all the data, instead of over all of it, so that a round costs
    the same however much data the rounds have added. 0 = all the data."""
    dagger_lr_schedule: str = "constant"
    """DAgger: the learning rate within each round's refit: ``constant`` (``bc_lr`` throughout) or
    ``cosine`` (from ``bc_lr`` to 0 over the refit's steps, restarting each round, as SGDR does), so
    that each round ends where its minibatches' noise has been annealed out."""
    dagger_swa_rounds: int = 0
    """DAgger: when > 0, the rounds keep the uniform mean of the last ``dagger_swa_rounds`` rounds'
    weights (stochastic weight averaging over rounds, ``bc.WeightAverages``) instead of the best
    validated round, and also write the best validated round (``closed_loop_best.pt``, or
    ``policy_best.pt`` for DAgger alone) so that the old rule is judged without a second run. The
    average never feeds back into the rollouts. 0 = keep the best validated round (the last without
    validation scenes)."""
    dagger_snapshots: list[int] = field(default_factory=list)
    """DAgger: rounds after which the weights kept so far (the best validated round up to there) are
    also saved, as ``policy_round{R}.pt`` (``closed_loop_round{R}.pt`` inside ILLC): one run of many
    rounds judges fewer rounds too."""
    phase_keep: str = "validation"
    """Which adversarial-phase weights the run keeps, when it has validation scenes: ``validation``
    (the best validated iterate, the prior counting as iteration 0) or ``last`` (the last iterate).
    Either way the last iterate is also saved as ``policy_last.pt``."""
    phase_snapshots: list[int] = field(default_factory=list)
    """Adversarial-phase iterations after which the weights kept so far (the best validated iterate
    up to there, the prior included) are also saved, as ``policy_iter{N}.pt``: one run judges shorter
    phases too. Each must be a validation point (a multiple of ``val_every``) below ``iterations``,
    and the run needs validation scenes."""
    closed_loop_rounds: int = 0
    """illc (and gail, ppo from a given ``prior``): DAgger rounds (``dagger_epochs`` each) between
    the prior and the adversarial phase, whose labels are SPTA paths planned from the policy's own states
    (closed-loop SPTA; docs/decisions.md). The run keeps the refined prior as
    ``closed_loop.pt``; ``prior.pt`` stays the BC prior. 0 = none, the paper's ILLC."""
    closed_loop_offline_spta: int = -1
    """SPTA paths per training scene in the demonstrations of a run that refines its prior in
    closed-loop rounds (``refines_prior``), in place of ``spta_rate``: −1 = ``spta_rate``. The
    rounds plan SPTA from the policy's own states, so the offline paths can go (0: the prior
    learns from the expert's paths alone, and each round's refit costs a third as much). BC,
    DAgger alone and runs without rounds keep ``spta_rate``."""
    eval_episodes: int = 50
    """Evaluation episodes per test scene."""
    eval_envs: int = 64
    """Envs used for evaluation."""

    @property
    def torch_seed(self) -> int:
        """The seed of torch's generator: ``init_seed``, or ``seed`` when it is −1."""
        return self.seed if self.init_seed < 0 else self.init_seed

    @property
    def held_out_seed(self) -> int:
        """The seed of the held-out scenes' draw: ``val_seed``, or ``seed`` when it is −1."""
        return self.seed if self.val_seed < 0 else self.val_seed

    @property
    def refines_prior(self) -> bool:
        """Whether closed-loop rounds refine the prior before the adversarial phase: ILLC's, or a
        ``prior`` given to GAIL or PPO (from scratch those stay the baselines they are)."""
        return self.closed_loop_rounds > 0 and (self.algo == "illc" or bool(self.prior))

    @property
    def rounds_replace_offline(self) -> bool:
        """Whether the closed-loop rounds replace the offline augmentation (SPTA paths and DART's
        states): the run refines its prior and sets ``closed_loop_offline_spta`` (≥ 0)."""
        return self.refines_prior and self.closed_loop_offline_spta >= 0

    @property
    def demo_spta_rate(self) -> int:
        """SPTA paths per training scene in this run's demonstrations: ``closed_loop_offline_spta``
        where the rounds replace the offline augmentation, else ``spta_rate``."""
        return self.closed_loop_offline_spta if self.rounds_replace_offline else self.spta_rate

    @property
    def demo_dart_rollouts(self) -> int:
        """DART rollouts in this run's BC data: none where the closed-loop rounds replace the
        offline augmentation (they are DART's on-policy counterpart), else ``bc_dart_rollouts``."""
        return 0 if self.rounds_replace_offline else self.bc_dart_rollouts

    def __post_init__(self):
        # Session 19's first runs saved mirror_average as a bool, which acted everywhere.
        if isinstance(self.mirror_average, bool):
            self.mirror_average = "all" if self.mirror_average else "none"

    def to_dict(self) -> dict:
        """As a plain dict (saved in the run folder)."""
        return asdict(self)


PRESETS: dict[str, Config] = {
    "paper": Config(),
    # Learning v2 (docs/results.md "What each lever did"): a position-aware encoder at 80×64
    # (spatial-softmax keypoints with their depth, CoordConv, two stride-2 layers), the auxiliary
    # goal head, mirror and colour augmentation and weight decay, 8 training scenes held out
    # for validation (the adversarial phase's iterate is chosen there; BC keeps its last epoch,
    # which beat the validation-chosen one in 9 of 10 seed-and-split pairs: docs/results.md),
    # and an adversarial phase with a BC term, R1 on the discriminator and a target KL.
    # Session 17: the last two conv layers at 32 channels (a 1.57× cheaper train step, bc_cost.py) and a 10-iteration
    # phase bring training from 33 to ≈ 18 min alone, at no measured SR cost (docs/results.md).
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
        mirror_average="eval",  # the same weights +6.3 points on test-large, 4 seeds (docs/results.md, session 19)
        bc_weight_decay=0.01,
        # Sessions 25–26: DART's states (the expert acting with noise) in BC's data, each doubling
        # a gain on test-large over 5 seeds: 16 rollouts +5.4 [1.5, 9.3] points, 32 a further
        # +11.4 [7.2, 15.7], 64 a further +15.9 [10.9, 20.9], to 55.6 % (docs/results.md, "more
        # DART states"). ILLC's prior has none: its rounds replace the offline augmentation
        # (Config.demo_dart_rollouts).
        bc_dart_rollouts=64,
        bc_dart_noise=0.25,
        val_scenes=8,
        val_episodes=20,
        val_every=10,
        bc_select="last",
        # Session 23: the rounds without offline SPTA cost a third as much, so 32 of them fit where
        # 16 did (docs/results.md, "closed-loop SPTA alone"); 16 against 8 was +16.8 points (session 14).
        closed_loop_rounds=32,
        closed_loop_offline_spta=0,
        # Session 24: the mean of the last 8 rounds' weights instead of the best validated round,
        # whose validation is the maximum of 32 noisy values (docs/results.md, "the closed-loop
        # rounds' weights averaged over the last 8 rounds").
        dagger_swa_rounds=8,
        num_envs=32,
        rollout_steps=32,
        iterations=10,
        max_minutes=10.0,  # a guard for slower machines: 10 iterations take ≈ 3 min alone here
        ppo_lr=3e-5,
        ppo_epochs=4,
        target_kl=0.02,
        bc_coef=100.0,
        bc_rollout_labels=True,  # the phase stops eroding the prior: 2 of 3 seeds gain, 1 keeps it (docs/results.md)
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
        eval_episodes=2,
        eval_envs=8,
    ),
}


def preset(name: str, **overrides) -> Config:
    """A preset with some fields replaced."""
    if name not in PRESETS:
        raise KeyError(f"no preset {name!r} (have: {', '.join(PRESETS)})")
    return replace(PRESETS[name], **{k: v for k, v in overrides.items() if v is not None})
