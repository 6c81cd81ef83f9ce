"""The referee's observations: a state group's states (PROTOCOL.md §3.7) in action units, and a
demonstration pose's state computed as the server computes it; and the server's ``demos`` read
page by page. Needs numpy, scipy and agents-py's motion convention only, so that agents-py's
tests check it against a real server, and both venvs (ours.py's and the referee's) import it."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from ecmsim_agents.motion import ACTION_LIMITS, motion_action

ACTION_UNITS = np.array([ACTION_LIMITS[0]] * 3 + [ACTION_LIMITS[1]] * 3, dtype=np.float32)
"""What a state (mm, rad) is divided by: the goal in action units (1.5 mm, 3°)."""


def observe(state: np.ndarray) -> np.ndarray:
    """A state group's ``[N, 6]`` states (mm, rad) as the referee's observations."""
    return (np.asarray(state, np.float32) / ACTION_UNITS).astype(np.float32)


def path_states(poses: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The referee's observation ``[T, 6]`` at each TUM pose ``[T, 7]`` (world_from_camera, mm) of
    a path whose goal is the TUM pose ``goal``: the motion from the camera to the goal
    (``camera⁻¹·goal``), as the server computes a state, in action units."""
    poses, goal = np.asarray(poses, np.float64), np.asarray(goal, np.float64)
    rot, goal_rot = Rotation.from_quat(poses[:, 3:7]), Rotation.from_quat(goal[3:7])
    t = rot.inv().apply(goal[:3] - poses[:, :3])
    return motion_action(t, rot.inv() * goal_rot, ACTION_LIMITS).astype(np.float32)


def demo_pages(client, count: int = 64, **request) -> Iterator[dict]:
    """The server's ``demos`` replies for ``request`` (scenes, rate, seed; observations and their
    size to render them), ``count`` demonstrations a page, until ``total`` have come."""
    start = 0
    while True:
        page = client.demos(**request, start=start, count=count)
        yield page
        start += len(page["demos"])
        if not page["demos"] or start >= page["total"]:
            return
