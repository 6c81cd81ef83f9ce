"""Label-preserving augmentation of demonstration minibatches (behaviour cloning).

With 80 training scenes a CNN memorizes each scene's look instead of learning where the goal view
is (docs/results.md: with the NLL loss, 85 % success on training scenes, 5–7 % on unseen ones). Two augmentations keep
the expert's action exactly right:

* **Mirror** (left–right): the generator is symmetric under x → −x (instruments enter from either
  side, tips and tissue are placed symmetrically), and reflecting the image reflects the camera's
  x axis. A motion ``(x, y, z, α, β, γ)`` with ``R = Rz(γ)·Ry(β)·Rx(α)`` becomes, conjugated by
  ``S = diag(−1, 1, 1)``, ``(−x, y, z, α, −β, −γ)``: ``S·Rx(α)·S = Rx(α)``, ``S·Ry(β)·S = Ry(−β)``,
  ``S·Rz(γ)·S = Rz(−γ)``.
* **Roll** (``roll_images``, for the goal label only): an image turned about its centre by θ is
  what a camera rolled by θ about its optical axis sees (square pixels, principal point at the
  centre: the generator's cameras; depth along the axis is unchanged). The goal is a pose in the
  world, so its label relative to the rolled camera is exact: ``Rz(−θ)·(t, R)``. The expert's next
  action there is not (it follows a path from the unrolled pose), so rolled samples train the
  goal head only.
* **Colour jitter**: per-image brightness, contrast and channel gains. Where the goal is depends
  on geometry (tips centred at the working distance), not on the tissue's colour, which is what
  tells scenes apart. Depth is left as it is: it is the geometry.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from ..motion import ACTION_LIMITS

# Action components whose sign flips under the left–right mirror: x, β (about y), γ (about z).
MIRROR_SIGNS = torch.tensor([-1.0, 1.0, 1.0, 1.0, -1.0, -1.0])


def mirror_action(action: torch.Tensor) -> torch.Tensor:
    """The mirrored image's action: ``(x, y, z, α, β, γ) → (−x, y, z, α, −β, −γ)`` (each of several
    actions side by side in a ``[B, 6k]`` tensor, e.g. an action and the goal label)."""
    return action * MIRROR_SIGNS.to(action).repeat(action.shape[-1] // 6)


def augment(
    rgb: torch.Tensor,
    depth: torch.Tensor | None,
    action: torch.Tensor,
    mirror: bool = True,
    jitter: float = 0.2,
    generator: torch.Generator | None = None,
):
    """Augments a ``[B, H, W, 3]`` uint8 batch (and depth ``[B, H, W, 1]``, actions ``[B, 6k]``).

    Half of the samples are mirrored (when ``mirror``); every sample gets a brightness ×(1 ± j),
    contrast ×(1 ± j) and channel gains ×(1 ± j/2) with ``j = jitter``. Returns float RGB in
    [0, 255], depth and actions.
    """
    b = rgb.shape[0]
    x = rgb.float()
    if mirror:
        flip = torch.rand(b, generator=generator) < 0.5
        x = torch.where(flip[:, None, None, None], x.flip(2), x)
        if depth is not None:
            depth = torch.where(flip[:, None, None, None], depth.flip(2), depth)
        action = torch.where(flip[:, None], mirror_action(action), action)
    if jitter > 0:

        def u(*shape):
            return 1.0 + jitter * (2 * torch.rand(*shape, generator=generator) - 1)

        mean = x.mean(dim=(1, 2, 3), keepdim=True)
        x = (x - mean) * u(b, 1, 1, 1) + mean
        x = x * u(b, 1, 1, 1) * (1.0 + 0.5 * (u(b, 1, 1, 3) - 1.0))
        x = x.clamp(0.0, 255.0)
    return x, depth, action


def euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """``[B, 3]`` (α, β, γ) → ``[B, 3, 3]`` ``R = Rz(γ)·Ry(β)·Rx(α)`` (DESIGN.md §2)."""
    a, b, g = angles.unbind(-1)
    ca, sa, cb, sb, cg, sg = a.cos(), a.sin(), b.cos(), b.sin(), g.cos(), g.sin()
    return torch.stack(
        [
            torch.stack([cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa], -1),
            torch.stack([sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa], -1),
            torch.stack([-sb, cb * sa, cb * ca], -1),
        ],
        -2,
    )


def matrix_to_euler(r: torch.Tensor) -> torch.Tensor:
    """``[B, 3, 3]`` → ``[B, 3]`` (α, β, γ) of ``R = Rz(γ)·Ry(β)·Rx(α)`` (|β| < 90°)."""
    beta = torch.asin((-r[:, 2, 0]).clamp(-1.0, 1.0))
    alpha = torch.atan2(r[:, 2, 1], r[:, 2, 2])
    gamma = torch.atan2(r[:, 1, 0], r[:, 0, 0])
    return torch.stack([alpha, beta, gamma], -1)


def roll_goal(goal: torch.Tensor, theta: torch.Tensor, limits: tuple[float, float] = ACTION_LIMITS) -> torch.Tensor:
    """The goal label (``demos.goal_action``, ``[B, 6]``) seen from the camera rolled by ``theta``
    (rad, ``[B]``) about its optical axis: ``Rz(−θ)`` applied to the translation and the rotation."""
    c, s = theta.cos(), theta.sin()
    zeros, ones = torch.zeros_like(c), torch.ones_like(c)
    rz_inv = torch.stack(
        [torch.stack([c, s, zeros], -1), torch.stack([-s, c, zeros], -1), torch.stack([zeros, zeros, ones], -1)], -2
    )
    t = goal[:, :3] * limits[0]
    r = euler_to_matrix(goal[:, 3:] * limits[1])
    t2 = (rz_inv @ t.unsqueeze(-1)).squeeze(-1)
    r2 = rz_inv @ r
    return torch.cat([t2 / limits[0], matrix_to_euler(r2) / limits[1]], dim=1)


def roll_images(rgb: torch.Tensor, depth: torch.Tensor | None, theta: torch.Tensor):
    """``[B, H, W, 3]`` float RGB and ``[B, H, W, 1]`` depth as a camera rolled by ``theta`` (rad,
    ``[B]``, +z forward, so positive θ turns the camera clockwise as seen from behind) sees them:
    each output pixel samples the input at its position turned by θ about the image centre (RGB
    bilinear, depth nearest so that no depth is invented between surfaces; outside: black, empty)."""
    b, h, w, _ = rgb.shape
    c, s = theta.cos(), theta.sin()
    # Pixel offsets from the centre (square pixels): x' = c·x − s·y, y' = s·x + c·y, in the
    # normalized coordinates of grid_sample (scaled by the half sizes).
    ys, xs = torch.meshgrid(
        torch.linspace(-(h - 1) / 2, (h - 1) / 2, h), torch.linspace(-(w - 1) / 2, (w - 1) / 2, w), indexing="ij"
    )
    x = c.view(b, 1, 1) * xs - s.view(b, 1, 1) * ys
    y = s.view(b, 1, 1) * xs + c.view(b, 1, 1) * ys
    grid = torch.stack([x / ((w - 1) / 2), y / ((h - 1) / 2)], dim=-1)
    out = F.grid_sample(rgb.permute(0, 3, 1, 2), grid, mode="bilinear", align_corners=True).permute(0, 2, 3, 1)
    if depth is not None:
        depth = F.grid_sample(depth.permute(0, 3, 1, 2), grid, mode="nearest", align_corners=True).permute(0, 2, 3, 1)
    return out, depth
