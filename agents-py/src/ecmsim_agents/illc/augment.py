"""Label-preserving augmentation of demonstration minibatches (behaviour cloning).

With 80 training scenes a CNN memorizes each scene's look instead of learning where the goal view
is (docs/experiments/2026-12-15-benchmark-v1.md: with the NLL loss, 85 % success on training
scenes, 5–7 % on unseen ones). Two augmentations keep the expert's action exactly right:

* **Mirror** (left–right): the generator is symmetric under x → −x (instruments enter from either
  side, tips and tissue are placed symmetrically), and reflecting the image reflects the camera's
  x axis. A motion ``(x, y, z, α, β, γ)`` with ``R = Rz(γ)·Ry(β)·Rx(α)`` becomes, conjugated by
  ``S = diag(−1, 1, 1)``, ``(−x, y, z, α, −β, −γ)``: ``S·Rx(α)·S = Rx(α)``, ``S·Ry(β)·S = Ry(−β)``,
  ``S·Rz(γ)·S = Rz(−γ)``.
* **Colour jitter**: per-image brightness, contrast and channel gains. Where the goal is depends
  on geometry (tips centred at the working distance), not on the tissue's colour, which is what
  tells scenes apart. Depth is left as it is: it is the geometry.
"""

from __future__ import annotations

import torch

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


def augment_state(state: torch.Tensor, action: torch.Tensor, mirror: bool = True, generator=None):
    """:func:`augment` for state observations ``[B, 6]`` (the goal relative to the camera, in action
    units): half of the samples mirrored with their actions, the state as the motion it is. States
    have no colour to jitter. Returns the states and actions."""
    if not mirror:
        return state, action
    flip = torch.rand(state.shape[0], generator=generator) < 0.5
    return (
        torch.where(flip[:, None], mirror_action(state), state),
        torch.where(flip[:, None], mirror_action(action), action),
    )
