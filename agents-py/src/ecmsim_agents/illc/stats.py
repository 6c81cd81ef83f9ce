"""Statistics across training seeds, with rliable (Agarwal et al. 2021): confidence intervals by a
stratified bootstrap over runs and then scenes, and the probability of improvement.

Scores are per-scene SRs (%) arranged ``[runs, scenes]``. Two methods are compared *paired by
seed*: run ``i`` of one and run ``i`` of the other share their training seed (the same demos, the
same validation scenes, the same initial weights where the architecture is the same), so the
difference matrix ``a[i, s] − b[i, s]`` removes what the seed does to both.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from rliable import library as rly
from rliable import metrics as rly_metrics

REPS = 20000
"""Bootstrap replications of a mean (rliable's default is 50 000; 20 000 gives CI ends stable to
about 0.1 point)."""
POI_REPS = 1000
"""Replications of the probability of improvement (one Mann–Whitney test per scene each)."""


def score_matrix(results: list[dict]) -> tuple[np.ndarray, list[str]]:
    """``[runs, scenes]`` per-scene SR (%) of evaluations (``eval.json`` contents) of one split,
    and the scene names; every run must cover the same scenes."""
    if not results:
        raise ValueError("no evaluations")
    names = list(results[0]["per_scene"])
    for r in results[1:]:
        if list(r["per_scene"]) != names:
            raise ValueError("the evaluations cover different scenes; compare runs on the same split")
    return np.array([[r["per_scene"][s]["success_rate"] for s in names] for r in results], float), names


@contextmanager
def _numpy_seeded(seed: int) -> Iterator[None]:
    """Seeds numpy's global generator with ``seed`` inside, and restores it after. rliable's bootstraps
    draw their indices with ``np.random.choice`` and ignore the ``random_state`` they are given, so
    without this the same summary would print other interval ends on every run."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


@dataclass
class Interval:
    """A point estimate with its 95 % bootstrap confidence interval."""

    mean: float
    low: float
    high: float

    def __str__(self) -> str:
        return f"{self.mean:.2f} [{self.low:.2f}, {self.high:.2f}]"


def mean_interval(scores: np.ndarray, reps: int = REPS, seed: int = 0) -> Interval:
    """The mean over runs and scenes of ``scores`` ``[runs, scenes]``, with a 95 % percentile CI by
    rliable's stratified bootstrap over runs, then over scenes (``task_bootstrap``): what a new set
    of seeds on a new set of scenes from the same generator would give."""
    with _numpy_seeded(seed):
        point, ci = rly.get_interval_estimates(
            {"x": scores},
            lambda x: np.array([x.mean()]),
            task_bootstrap=True,
            reps=reps,
            random_state=np.random.RandomState(seed),
        )
    return Interval(float(point["x"][0]), float(ci["x"][0, 0]), float(ci["x"][1, 0]))


def paired_difference(a: list[dict], b: list[dict], reps: int = REPS, seed: int = 0) -> Interval:
    """Mean of ``a − b`` (SR points), paired run by run (the same seed at the same position) and
    scene by scene, with its 95 % CI (``mean_interval`` of the difference matrix)."""
    if len(a) != len(b):
        raise ValueError(f"pairing by seed needs as many runs of each ({len(a)} and {len(b)})")
    sa, names_a = score_matrix(a)
    sb, names_b = score_matrix(b)
    if names_a != names_b:
        raise ValueError("the two methods were evaluated on different scenes")
    return mean_interval(sa - sb, reps, seed)


def probability_of_improvement(a: list[dict], b: list[dict], reps: int = POI_REPS, seed: int = 0) -> Interval:
    """P(a > b): the chance that a run of ``a`` beats a run of ``b`` on a scene, averaged over
    scenes (rliable's Mann–Whitney form, ties counting half), with its 95 % CI."""
    sa, _ = score_matrix(a)
    sb, _ = score_matrix(b)
    with _numpy_seeded(seed):
        point, ci = rly.get_interval_estimates(
            {"p": [sa, sb]},
            lambda x, y: np.array([rly_metrics.probability_of_improvement(x, y)]),
            reps=reps,
            random_state=np.random.RandomState(seed),
        )
    return Interval(float(point["p"][0]), float(ci["p"][0, 0]), float(ci["p"][1, 0]))
