"""The action of a camera motion (DESIGN.md §2), the one mapping the goal labels (``demos``) and
the image-only servo (``servo``) share: translation in the camera frame and the Euler angles of
``R = Rz(γ)·Ry(β)·Rx(α)``, each divided by its action limit."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

ACTION_LIMITS = (1.5, np.deg2rad(3.0))
"""The default action limits, mm and rad (DESIGN.md §2)."""


def motion_action(t: np.ndarray, rot: Rotation, limits: tuple[float, float] = ACTION_LIMITS) -> np.ndarray:
    """float64 ``[..., 6]``: the (unbounded) normalized action of the motion ``(t, rot)`` (mm, in
    the current camera frame), for one motion or a stack of them."""
    gamma, beta, alpha = np.moveaxis(rot.as_euler("ZYX"), -1, 0)
    angles = np.stack([alpha, beta, gamma], axis=-1)
    return np.concatenate([np.asarray(t, dtype=np.float64) / limits[0], angles / limits[1]], axis=-1)
