"""illc.stats against hand-computed values: paired differences, their bootstrap CI, P(improvement)."""

import numpy as np
import pytest

from ecmsim_agents.illc.stats import mean_interval, paired_difference, probability_of_improvement, score_matrix


def evals(rows):
    """eval.json-like results: rows[run][scene] SRs."""
    return [{"per_scene": {f"s{j}": {"success_rate": v} for j, v in enumerate(r)}} for r in rows]


def test_score_matrix_and_mismatch():
    m, names = score_matrix(evals([[10, 20], [30, 40]]))
    assert names == ["s0", "s1"] and m.tolist() == [[10, 20], [30, 40]]
    other = [{"per_scene": {"x": {"success_rate": 1.0}, "s1": {"success_rate": 2.0}}}]
    with pytest.raises(ValueError, match="different scenes"):
        score_matrix(evals([[1, 2]]) + other)


def test_constant_difference_has_a_point_interval():
    b = evals([[10, 50, 20], [0, 30, 60]])
    a = evals([[15, 55, 25], [5, 35, 65]])
    d = paired_difference(a, b, reps=500)
    assert (d.mean, d.low, d.high) == pytest.approx((5.0, 5.0, 5.0))


def test_difference_interval_spans_the_scene_spread():
    # Differences 2 and 4 on two scenes, for both seeds: mean 3; resampling scenes gives 2, 3 or 4.
    d = paired_difference(evals([[12, 24], [12, 24]]), evals([[10, 20], [10, 20]]), reps=2000)
    assert d.mean == pytest.approx(3.0)
    assert d.low == pytest.approx(2.0) and d.high == pytest.approx(4.0)
    i = mean_interval(np.array([[1.0, 3.0]]), reps=2000)
    assert i.mean == pytest.approx(2.0) and 1.0 <= i.low <= 2.0 <= i.high <= 3.0


def test_pairing_needs_equal_runs():
    with pytest.raises(ValueError, match="as many runs"):
        paired_difference(evals([[1], [2]]), evals([[1]]))


def test_probability_of_improvement_by_hand():
    # Scene 0: x = {3, 3} beats y = {1, 2} in all 4 pairs → 1. Scene 1: x = {1, 3} against y = {2, 2}
    # wins 2 of 4 pairs → 0.5. Mean 0.75.
    x = evals([[3, 1], [3, 3]])
    y = evals([[1, 2], [2, 2]])
    assert probability_of_improvement(x, y, reps=50).mean == pytest.approx(0.75)
    assert probability_of_improvement(y, y, reps=50).mean == pytest.approx(0.5)


def test_intervals_repeat_exactly_and_leave_numpys_generator_alone():
    # rliable draws from numpy's global generator whatever random_state it is given: the summary
    # must still print the same ends every time, and not move the caller's stream.
    x = np.random.RandomState(1).rand(5, 40) * 100
    a, b = evals(x.tolist()), evals((x * 0.9).tolist())
    np.random.seed(123)
    before = np.random.rand()
    np.random.seed(123)
    first = (mean_interval(x, reps=300), paired_difference(a, b, reps=300), probability_of_improvement(a, b, reps=50))
    assert np.random.rand() == before
    again = (mean_interval(x, reps=300), paired_difference(a, b, reps=300), probability_of_improvement(a, b, reps=50))
    assert first == again
    assert mean_interval(x, reps=300, seed=1) != first[0]
