"""The image-only visual servo: the benchmark's proof that the view determines the goal.

It sees what a policy sees, rendered RGB-D frames and the pinhole intrinsics, and nothing else
(no poses, no scene files, no expert). From each frame it reads the goal the benchmark's view rule
defines (``ecmsim/src/view_goal.rs``, whose steps this module repeats in numpy; scenes/README.md
states the rule) and steps towards it within the action limits:

1. instrument pixels: valid depth and chroma ``max(rgb) - min(rgb) <= CHROMA_MAX``; 4-connected
   regions with at least ``MIN_INSTRUMENT_PIXELS`` interior pixels, the two largest;
2. per instrument, from its interior pixels (all four neighbours grey): the shaft direction (the
   principal axis, pointing towards the camera) and the tip (points weighted by
   ``exp(-s / TIP_SCALE_MM)`` along the shaft);
3. the tissue normal: a plane fitted to the tissue pixels around the tips' mean, Gaussian weights
   of sigma ``PLANE_SIGMA_MM`` cut at ``PLANE_RADIUS_MM``;
4. the goal: optical axis against the normal, image down along the shafts' sum, the tips' mean on
   the axis at ``WORKING_DISTANCE_MM``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation

from .motion import motion_action

CHROMA_MAX = 16
MIN_INSTRUMENT_PIXELS = 30
TIP_SCALE_MM = 1.5
PLANE_SIGMA_MM = 10.0
PLANE_RADIUS_MM = 2.5 * PLANE_SIGMA_MM
MIN_PLANE_POINTS = 100
WORKING_DISTANCE_MM = 45.0
MIN_HORIZON_NORM = 0.2
_FOUR = ndimage.generate_binary_structure(2, 1)


class NoGoal(ValueError):
    """The view does not determine the goal (no instrument, too little tissue, no horizon)."""


@dataclass
class GoalEstimate:
    """What the rule reads from one view, in that camera's frame (OpenCV, mm)."""

    #: 4×4 ``camera_from_goal``.
    camera_from_goal: np.ndarray
    #: Tips, largest instrument first, ``[k, 3]``.
    tips: np.ndarray
    #: Unit shaft directions towards the ports, ``[k, 3]``.
    shafts: np.ndarray
    #: Unit tissue normal facing the camera.
    normal: np.ndarray


def _principal_axes(points: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Eigenvectors (columns, ascending eigenvalues) of the (weighted) covariance."""
    w = np.ones(len(points)) if weights is None else weights
    mean = (points * w[:, None]).sum(0) / w.sum()
    d = points - mean
    cov = (d * w[:, None]).T @ d / w.sum()
    _, vectors = np.linalg.eigh(cov)
    return vectors


def estimate_goal(rgb: np.ndarray, depth: np.ndarray, k: dict) -> GoalEstimate:
    """Applies the view rule to one frame.

    Args:
        rgb: ``[H, W, 3]`` uint8.
        depth: ``[H, W]`` float depth in mm (0 = no point).
        k: Intrinsics ``{fx, fy, cx, cy}`` at this image size (``Group.intrinsics``).

    Raises:
        NoGoal: When the view does not determine the goal.
    """
    rgb = np.asarray(rgb)
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    valid = depth > 0
    chroma = rgb.max(-1).astype(np.int16) - rgb.min(-1).astype(np.int16)
    grey = valid & (chroma <= CHROMA_MAX)
    v, u = np.mgrid[0:h, 0:w]
    cloud = np.stack([(u - k["cx"]) / k["fx"] * depth, (v - k["cy"]) / k["fy"] * depth, depth], -1)

    # Interior pixels (all four neighbours grey): the renderer's silhouette pixels carry a
    # neighbour's depth.
    padded = np.pad(grey, 1)
    interior = grey & padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    interior[0, :] = interior[-1, :] = interior[:, 0] = interior[:, -1] = False
    labels, count = ndimage.label(grey, structure=_FOUR)
    sizes = np.bincount(labels.ravel(), minlength=count + 1)[1:]
    inner = np.bincount(labels[interior], minlength=count + 1)[1:]
    # Largest first; ties by the first pixel in scan order (as the Rust rule).
    first = ndimage.minimum(np.arange(h * w).reshape(h, w), labels, np.arange(1, count + 1)) if count else []
    order = sorted((i for i in range(count) if inner[i] >= MIN_INSTRUMENT_PIXELS), key=lambda i: (-sizes[i], first[i]))
    if not order:
        raise NoGoal("no instrument in view")

    tips, shafts = [], []
    for i in order[:2]:
        pts = cloud[(labels == i + 1) & interior]
        axis = _principal_axes(pts)[:, 2]
        if axis[2] > 0:
            axis = -axis
        s = pts @ axis
        weights = np.exp(-(s - s.min()) / TIP_SCALE_MM)
        tips.append((pts * weights[:, None]).sum(0) / weights.sum())
        shafts.append(axis)
    tips, shafts = np.array(tips), np.array(shafts)
    aim = tips.mean(0)

    tissue = cloud[valid & (chroma > CHROMA_MAX)]
    tissue = tissue[np.linalg.norm(tissue - aim, axis=1) <= PLANE_RADIUS_MM]
    if len(tissue) < MIN_PLANE_POINTS:
        raise NoGoal(f"only {len(tissue)} tissue points around the tips")
    weights = np.exp(-((tissue - aim) ** 2).sum(1) / (2 * PLANE_SIGMA_MM**2))
    normal = _principal_axes(tissue, weights)[:, 0]
    if normal[2] > 0:
        normal = -normal

    z = -normal
    total = shafts.sum(0)
    down = total - z * (total @ z)
    if np.linalg.norm(down) < MIN_HORIZON_NORM:
        raise NoGoal("the shafts do not fix the horizon")
    y = down / np.linalg.norm(down)
    x = np.cross(y, z)
    t = np.eye(4)
    t[:3, :3] = np.stack([x, y, z], 1)
    t[:3, 3] = aim - z * WORKING_DISTANCE_MM
    return GoalEstimate(camera_from_goal=t, tips=tips, shafts=shafts, normal=normal)


def servo_action(estimate: GoalEstimate | None, translation_mm: float = 1.5, rotation_deg: float = 3.0) -> np.ndarray:
    """The step towards the estimated goal: the whole motion scaled down until every component is
    within [-1, 1] (a straight step); without an estimate, back off along the optical axis."""
    if estimate is None:
        return np.array([0, 0, -1, 0, 0, 0], dtype=np.float64)
    rot = np.deg2rad(rotation_deg)
    t = estimate.camera_from_goal[:3, 3]
    rotvec = Rotation.from_matrix(estimate.camera_from_goal[:3, :3]).as_rotvec()
    full = motion_action(t, Rotation.from_rotvec(rotvec), (translation_mm, rot))
    largest = np.abs(full).max()
    if largest <= 1.0:
        return np.clip(full, -1, 1)
    return np.clip(motion_action(t / largest, Rotation.from_rotvec(rotvec / largest), (translation_mm, rot)), -1, 1)


def servo_policy(client):
    """An ``evaluate`` policy over ``client``'s server: one servo step per env from its latest
    frame and its scene's intrinsics (the group needs depth)."""
    action = client.info()["action"]
    limits = (float(action["translation_mm"]), float(action["rotation_deg"]))

    def act(result, group) -> np.ndarray:
        if result.depth is None:
            raise ValueError("the servo needs depth: create the group with depth on")
        if not group.intrinsics:
            raise ValueError("the server sent no intrinsics (an ecmsim older than the v2 benchmark)")
        rgb, depth = np.asarray(result.rgb), np.asarray(result.depth)
        scene = np.asarray(result.info["scene"])
        actions = np.zeros((group.num_envs, 6), dtype=np.float32)
        for i in range(group.num_envs):
            try:
                estimate = estimate_goal(rgb[i], depth[i], group.intrinsics[int(scene[i])])
            except NoGoal:
                estimate = None
            actions[i] = servo_action(estimate, *limits)
        return actions

    return act
