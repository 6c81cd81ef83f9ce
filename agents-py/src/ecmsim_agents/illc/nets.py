"""Networks: the shared-encoder actor-critic (tanh-squashed Gaussian policy head of 6, value head),
AIRL's reward ``r_b(s)`` and shaping ``h(s)`` nets, and a GAIL discriminator on (s, a).

Every network takes an observation as a mapping (a dict, a TensorDict, a batch of the
demonstrations) and reads the keys of its ``obs_keys`` from it:

* ``images``: ``rgb`` uint8 ``[B, H, W, 3]`` and ``depth`` float32 mm ``[B, H, W, 1]``, which become
  a ``[B, 4, H, W]`` float tensor (RGB / 255, depth / 100 mm), or ``[B, 3, H, W]`` without depth
  (the "w/o depth" ablation);
* ``state``: ``state`` float32 ``[B, 6]``, the goal relative to the camera (mm, rad: a state
  group's observation, PROTOCOL.md §3.7), divided by ``STATE_UNITS`` and read by MLPs in place of
  the convolutions: the sanity task that separates the learning algorithm from vision.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ..motion import ACTION_LIMITS
from .augment import mirror_action

DEPTH_SCALE_MM = 100.0
OBSERVATIONS = ("images", "state")
"""What a network sees (``net.observation``)."""
STATE_SIZE = 6
"""Numbers in a state observation."""
STATE_UNITS = torch.tensor([ACTION_LIMITS[0]] * 3 + [ACTION_LIMITS[1]] * 3, dtype=torch.float32)
"""What a state (mm, rad, as the server sends it) is divided by on its way in: the action limits,
so that the input is the goal in action units (a step's worth is 1)."""
LOG_STD_MIN, LOG_STD_MAX = -5.0, 1.0
# An action on a ±1 limit (a split expert step; rare: waypoints are 1 mm apart, two thirds of a
# step) has an infinite pre-tanh value: it is taken at ±(1 − ACTION_EPS) so that its
# log-likelihood stays finite.
ACTION_EPS = 1e-3


def obs_tensor(
    rgb: torch.Tensor, depth: torch.Tensor | None, use_depth: bool = True, use_rgb: bool = True
) -> torch.Tensor:
    """``[B, C, H, W]`` float input from uint8 RGB ``[B, H, W, 3]`` and depth mm ``[B, H, W, 1]``
    (RGB channels first; ``use_rgb=False`` leaves them out: depth alone)."""
    parts = [rgb.permute(0, 3, 1, 2).float() / 255.0] if use_rgb else []
    if use_depth:
        if depth is None:
            raise ValueError("this network takes depth, and the observation has none")
        parts.append(depth.permute(0, 3, 1, 2).float() / DEPTH_SCALE_MM)
    if not parts:
        raise ValueError("a network needs RGB, depth or both")
    return torch.cat(parts, dim=1) if len(parts) > 1 else parts[0]


def obs_keys(observation: str, use_depth: bool = True) -> tuple[str, ...]:
    """The observation keys a network of ``observation`` reads (``rgb`` alone without depth)."""
    if observation == "state":
        return ("state",)
    if observation != "images":
        raise ValueError(f"observation {observation!r}: expected one of {', '.join(OBSERVATIONS)}")
    return ("rgb", "depth") if use_depth else ("rgb",)


def state_input(state: torch.Tensor) -> torch.Tensor:
    """A state (mm, rad) as the networks read it: in action units."""
    return state.float() / STATE_UNITS


def mirrored(obs, keys: tuple[str, ...]) -> dict:
    """The left–right mirror of an observation (illc/augment.py): images flipped along their width,
    a state mirrored as the motion it is (``mirror_action``)."""
    out = {}
    for k in keys:
        out[k] = mirror_action(obs[k]) if k == "state" else obs[k].flip(2)
    return out


def mlp(sizes: list[int], last_relu: bool = True) -> nn.Sequential:
    """Linear layers of ``sizes`` with ReLU between them (and after the last, when ``last_relu``)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if last_relu or i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


POOLS = ("flatten", "spatial")


def _conv_stack(in_ch: int, channels: list[int], strides: list[int] | None = None) -> nn.Sequential:
    """3×3 convolutions with ReLU; by default stride 2 on every other layer (the image shrinks by
    2**(len/2))."""
    strides = strides or [2 if i % 2 == 0 else 1 for i in range(len(channels))]
    if len(strides) != len(channels):
        raise ValueError(f"{len(strides)} strides for {len(channels)} conv layers")
    layers: list[nn.Module] = []
    c = in_ch
    for out, stride in zip(channels, strides, strict=True):
        layers += [nn.Conv2d(c, out, 3, stride=stride, padding=1), nn.ReLU()]
        c = out
    return nn.Sequential(*layers)


def coord_channels(x: torch.Tensor) -> torch.Tensor:
    """``x`` with two more channels, the pixel's column and row in [-1, 1] (CoordConv, Liu et al.
    2018): a convolution is translation-invariant, and the task is about where things are."""
    b, _, h, w = x.shape
    ys = torch.linspace(-1.0, 1.0, h, dtype=x.dtype).view(1, 1, h, 1).expand(b, 1, h, w)
    xs = torch.linspace(-1.0, 1.0, w, dtype=x.dtype).view(1, 1, 1, w).expand(b, 1, h, w)
    return torch.cat([x, xs, ys], dim=1)


class SpatialSoftmax(nn.Module):
    """Keypoints of a feature map (Levine et al. 2016; robomimic's visual encoder): per channel, a
    softmax over the image (learned temperature) and the expected column and row in [-1, 1] under
    it, plus the expected value of a ``[B, 1, H, W]`` map (the depth) there: where each feature is,
    and how far, in a few numbers that do not depend on which pixel it sits on."""

    def __init__(self):
        super().__init__()
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, x: torch.Tensor, value: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, C, h, w]`` → ``[B, 2C]`` (x, y of each channel) or ``[B, 3C]`` with ``value``."""
        b, c, h, w = x.shape
        att = torch.softmax(x.flatten(2) / self.log_temperature.exp(), dim=-1)  # [B, C, hw]
        ys = torch.linspace(-1.0, 1.0, h, dtype=x.dtype).view(h, 1).expand(h, w).reshape(-1)
        xs = torch.linspace(-1.0, 1.0, w, dtype=x.dtype).view(1, w).expand(h, w).reshape(-1)
        out = [att @ xs, att @ ys]
        if value is not None:
            v = nn.functional.adaptive_avg_pool2d(value, (h, w)).flatten(2)  # [B, 1, hw]
            out.append((att * v).sum(-1))
        return torch.cat(out, dim=-1)


def _pooled_size(conv: nn.Module, in_ch: int, size: tuple[int, int], pool: str) -> int:
    """Length of the conv features after pooling, for a ``(height, width)`` input."""
    if pool == "spatial":
        # Keypoints (x, y, depth) and the mean of each channel.
        return 4 * [m for m in conv if isinstance(m, nn.Conv2d)][-1].out_channels
    with torch.no_grad():
        return _pool(conv(torch.zeros(1, in_ch, *size)), pool).shape[-1]


def _pool(x: torch.Tensor, pool: str) -> torch.Tensor:
    """``[B, C, h, w]`` conv features → ``[B, F]``: ``flatten`` keeps where things are in the image."""
    if pool == "flatten":
        return x.flatten(1)
    raise ValueError(f"unknown pooling {pool!r} ({', '.join(POOLS)})")


def _pooled(
    h: torch.Tensor, x: torch.Tensor, pool: str, keypoints: SpatialSoftmax | None, depth_channel: int | None
) -> torch.Tensor:
    """Conv features ``h`` of the input ``x`` pooled to ``[B, F]``; ``spatial``: the keypoints
    (with the depth of channel ``depth_channel`` of ``x`` there, 0 without depth) and the channel
    means."""
    if keypoints is None:
        return _pool(h, pool)
    depth = x[:, depth_channel : depth_channel + 1] if depth_channel is not None else None
    kp = keypoints(h, depth)
    if depth is None:
        kp = torch.cat([kp, torch.zeros_like(kp[:, : h.shape[1]])], dim=-1)
    return torch.cat([kp, h.mean(dim=(2, 3))], dim=-1)


class Encoder(nn.Module):
    """The shared 6-layer CNN (paper Fig. 2b), its feature map pooled, then an MLP.

    ``pool``: ``flatten`` (the map as it is: every image position has its own weights) or
    ``spatial`` (``SpatialSoftmax`` keypoints with their depth, and the channel means).
    ``coord_conv`` adds pixel-coordinate input channels; ``strides`` sets each layer's stride
    (default 2, 1, 2, 1, 2, 1).
    """

    def __init__(
        self,
        in_ch: int,
        channels: list[int],
        hidden: int,
        size: tuple[int, int],
        pool: str = "flatten",
        coord_conv: bool = False,
        strides: list[int] | None = None,
        depth_channel: int | None = 3,
    ):
        super().__init__()
        assert len(channels) == 6, "the paper's encoder has 6 conv layers"
        self.depth_channel = depth_channel
        if pool not in POOLS:
            raise ValueError(f"unknown pooling {pool!r} ({', '.join(POOLS)})")
        self.pool = pool
        self.coord_conv = coord_conv
        c0 = in_ch + (2 if coord_conv else 0)
        # Channels-last (NHWC) weights and input: a training step is 1.10x faster with oneDNN's CPU
        # convolutions in that layout (docs/benchmarks.md, "The train step's memory format").
        self.conv = _conv_stack(c0, channels, strides).to(memory_format=torch.channels_last)
        self.keypoints = SpatialSoftmax() if pool == "spatial" else None
        n = _pooled_size(self.conv, c0, size, pool)
        self.mlp = mlp([n, hidden, hidden])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Features of a ``[B, C, H, W]`` input (depth, if any, is channel ``depth_channel``)."""
        x_in = coord_channels(x) if self.coord_conv else x
        h = self.conv(x_in.contiguous(memory_format=torch.channels_last))
        return self.mlp(_pooled(h, x, self.pool, self.keypoints, self.depth_channel))


class StateEncoder(nn.Module):
    """The state observation's encoder: an MLP of two ``hidden`` layers over its 6 numbers, in
    place of the convolutions (the same heads follow)."""

    def __init__(self, hidden: int):
        super().__init__()
        self.mlp = mlp([STATE_SIZE, hidden, hidden])

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """Features of a ``[B, 6]`` state."""
        return self.mlp(state_input(state))


class ActorCritic(nn.Module):
    """Policy and value over one shared encoder.

    The policy is a Gaussian over pre-tanh actions ``u`` with state-dependent mean and std; the
    action is ``tanh(u)`` in [-1, 1] (the server scales it to 1.5 mm / 3°). Observations are
    mappings holding ``obs_keys`` (the module's docstring).
    """

    def __init__(
        self,
        use_depth: bool = True,
        channels: list[int] | None = None,
        hidden: int = 256,
        detach_value: bool = True,
        size: tuple[int, int] = (128, 160),
        pool: str = "flatten",
        coord_conv: bool = False,
        strides: list[int] | None = None,
        goal_head: bool = False,
        use_rgb: bool = True,
        mirror_average: bool = False,
        observation: str = "images",
    ):
        super().__init__()
        self.observation = observation
        self.obs_keys = obs_keys(observation, use_depth)
        self.use_depth = use_depth and observation == "images"
        self.mirror_average = mirror_average
        self.use_rgb = use_rgb
        # The critic reads the shared features but does not train them (docs/decisions.md): the
        # encoder is the prior's, and value gradients from the first, noisy adversarial returns
        # overwrote it (rollout SR 46 % → 0 % in 3 value-only iterations when they flowed).
        self.detach_value = detach_value
        if observation == "state":
            self.encoder: nn.Module = StateEncoder(hidden)
        else:
            in_ch = 3 * use_rgb + use_depth
            depth_channel = (3 if use_rgb else 0) if use_depth else None
            self.encoder = Encoder(
                in_ch, channels or [32, 32, 64, 64, 128, 128], hidden, size, pool, coord_conv, strides, depth_channel
            )
        self.mu = nn.Linear(hidden, 6)
        self.log_std = nn.Linear(hidden, 6)
        self.value = nn.Linear(hidden, 1)
        # The auxiliary head: the goal's pose relative to the camera, in action units (bc.py).
        self.goal = nn.Linear(hidden, 6) if goal_head else None

    def features(self, obs) -> torch.Tensor:
        """The last shared layer's features (t-SNE, Fig. 6a)."""
        if self.observation == "state":
            return self.encoder(obs["state"])
        depth = obs["depth"] if self.use_depth else None
        return self.encoder(obs_tensor(obs["rgb"], depth, self.use_depth, self.use_rgb))

    def bounded_log_std(self, z: torch.Tensor) -> torch.Tensor:
        """The log-std head squashed smoothly into [LOG_STD_MIN, LOG_STD_MAX], 0 at a raw 0.

        Not a hard clamp: a clamped output gets no gradient, and a std stuck at the floor while
        the mean still moves makes the likelihood explode (seen when fitting the std in BC).
        """
        span = LOG_STD_MAX - LOG_STD_MIN
        return LOG_STD_MIN + span * torch.sigmoid(self.log_std(z) + math.log(-LOG_STD_MIN / LOG_STD_MAX))

    def forward(self, obs):
        """Returns ``(mu, log_std, value)`` of pre-tanh actions."""
        z = self.features(obs)
        log_std = self.bounded_log_std(z)
        v = self.value(z.detach() if self.detach_value else z).squeeze(-1)
        return self.mu(z), log_std, v

    @staticmethod
    def log_prob_u(mu, log_std, u) -> torch.Tensor:
        """Log π(tanh(u) | s): the Gaussian density of ``u`` with the tanh change of variables."""
        var = torch.exp(2 * log_std)
        gauss = -((u - mu) ** 2) / (2 * var) - log_std - 0.5 * math.log(2 * math.pi)
        # log |d tanh(u)/du| = log(1 - tanh(u)^2), in a numerically stable form.
        jac = 2 * (math.log(2.0) - u - nn.functional.softplus(-2 * u))
        return (gauss - jac).sum(-1)

    @staticmethod
    def u_of_action(a: torch.Tensor) -> torch.Tensor:
        """Pre-tanh value of an action in [-1, 1] (clamped inside the open interval)."""
        return torch.atanh(a.clamp(-1 + ACTION_EPS, 1 - ACTION_EPS))

    def log_prob(self, obs, actions) -> torch.Tensor:
        """Log π(a | s) of given actions (e.g. expert ones)."""
        mu, log_std, _ = self(obs)
        return self.log_prob_u(mu, log_std, self.u_of_action(actions))

    @torch.no_grad()
    def act(self, obs, deterministic: bool = False):
        """Samples actions; returns ``(action, u, log_prob, value)``.

        With ``mirror_average`` the deterministic action is the mean of ``tanh(μ)`` on the
        observation and of the mirrored one's ``tanh(μ)`` mirrored back (``mirrored``,
        ``augment.mirror_action``): a policy that is exactly left–right equivariant, as the task
        is, at twice the forward cost. Sampled actions (PPO's rollouts) are left as they are, so
        that their log-probabilities stay the network's own."""
        mu, log_std, v = self(obs)
        if deterministic and self.mirror_average:
            mu_m, _, _ = self(mirrored(obs, self.obs_keys))
            a = 0.5 * (torch.tanh(mu) + mirror_action(torch.tanh(mu_m)))
            u = self.u_of_action(a)
            return a, u, self.log_prob_u(mu, log_std, u), v
        u = mu if deterministic else mu + torch.exp(log_std) * torch.randn_like(mu)
        return torch.tanh(u), u, self.log_prob_u(mu, log_std, u), v


class SmallNet(nn.Module):
    """2 conv layers followed by an MLP [32, 32, 1] (the paper's r_b and h); ``extra`` inputs (the
    action, for GAIL) join after the convolutions. A ``state`` observation goes straight into the
    MLP."""

    def __init__(
        self,
        use_depth: bool = True,
        channels: tuple[int, int] = (16, 32),
        extra: int = 0,
        size: tuple[int, int] = (128, 160),
        pool: str = "flatten",
        observation: str = "images",
    ):
        super().__init__()
        self.observation = observation
        self.use_depth = use_depth and observation == "images"
        self.pool = pool
        if observation == "state":
            self.conv = None
            self.keypoints = None
            n = STATE_SIZE
        else:
            obs_keys(observation)  # refuses an unknown one
            c0 = 4 if use_depth else 3
            self.conv = nn.Sequential(
                nn.Conv2d(c0, channels[0], 5, stride=2, padding=2),
                nn.ReLU(),
                nn.Conv2d(channels[0], channels[1], 5, stride=2, padding=2),
                nn.ReLU(),
            )
            self.keypoints = SpatialSoftmax() if pool == "spatial" else None
            n = _pooled_size(self.conv, c0, size, pool)
        self.mlp = mlp([n + extra, 32, 32, 1], last_relu=False)

    def forward(self, obs, extra: torch.Tensor | None = None) -> torch.Tensor:
        """One scalar per observation."""
        if self.conv is None:
            z = state_input(obs["state"])
        else:
            x = obs_tensor(obs["rgb"], obs["depth"] if self.use_depth else None, self.use_depth)
            z = _pooled(self.conv(x), x, self.pool, self.keypoints, 3 if self.use_depth else None)
        if extra is not None:
            z = torch.cat([z, extra], dim=-1)
        return self.mlp(z).squeeze(-1)
