"""The paper's evaluation metrics (same definitions and test vectors as the Rust ``metrics`` module).

- success rate SR (%): successful episodes / episodes;
- action efficiency a_eff (mm/step): ``Σ sr_i ‖P¹ − P^{T_i}‖ / T_i / Σ sr_i`` over successes only
  (None without a success);
- steps: mean episode length over all episodes (failures count their full length).

Across scenes, each metric is reported as mean ± population std of the per-scene values (scenes
without a success have no a_eff and are left out of its mean).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Episode:
    """One finished episode.

    Attributes:
        success: Reached the expert's final view before truncation.
        steps: Actions taken (≥ 1).
        start: Camera position at the start, P¹ (mm).
        end: Camera position at the end, P^T (mm).
    """

    success: bool
    steps: int
    start: Sequence[float]
    end: Sequence[float]


@dataclass(frozen=True)
class Metrics:
    """Metrics of a list of episodes."""

    episodes: int
    success_rate: float
    action_efficiency: float | None
    steps: float

    def as_dict(self) -> dict:
        """As a plain dict."""
        return asdict(self)


@dataclass(frozen=True)
class MeanStd:
    """Mean and population standard deviation (0 ± 0 of nothing)."""

    mean: float
    std: float

    @classmethod
    def of(cls, values: Iterable[float]) -> "MeanStd":
        """Of a list of values."""
        v = np.asarray(list(values), dtype=np.float64)
        if v.size == 0:
            return cls(0.0, 0.0)
        return cls(float(v.mean()), float(v.std()))

    def __str__(self) -> str:
        return f"{self.mean:.2f} ± {self.std:.2f}"


def metrics(episodes: Sequence[Episode]) -> Metrics:
    """SR, a_eff and steps of some episodes (one scene, or pooled)."""
    n = len(episodes)
    wins = [e for e in episodes if e.success]
    eff = [float(np.linalg.norm(np.subtract(e.start, e.end))) / max(e.steps, 1) for e in wins]
    return Metrics(
        episodes=n,
        success_rate=100.0 * len(wins) / n if n else 0.0,
        action_efficiency=float(np.mean(eff)) if eff else None,
        steps=float(np.mean([e.steps for e in episodes])) if n else 0.0,
    )


@dataclass(frozen=True)
class Summary:
    """Per-scene metrics aggregated across scenes."""

    success_rate: MeanStd
    action_efficiency: MeanStd
    steps: MeanStd
    scenes: int

    def as_dict(self) -> dict:
        """As a plain dict."""
        return asdict(self)


def summarize(per_scene: Sequence[Metrics]) -> Summary:
    """Mean ± std across scenes, as the paper reports."""
    return Summary(
        success_rate=MeanStd.of(m.success_rate for m in per_scene),
        action_efficiency=MeanStd.of(m.action_efficiency for m in per_scene if m.action_efficiency is not None),
        steps=MeanStd.of(m.steps for m in per_scene),
        scenes=len(per_scene),
    )
