"""ppo.statistics: IQM, stratified bootstrap intervals, Wilson intervals (known values, coverage, bad input)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from ppo.errors import StatisticsError
from ppo.statistics import aggregate_runs, iqm, stratified_bootstrap_ci, wilson_interval


def _brute_force_iqm(values: list[float]) -> float:
    """The middle half by repeatedly removing one minimum and one maximum, floor(n/4) times."""
    rest = list(values)
    for _ in range(len(values) // 4):
        rest.remove(min(rest))
        rest.remove(max(rest))
    return sum(rest) / len(rest)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 8, 12, 13])
def test_iqm_matches_brute_force(n: int) -> None:
    values = np.random.default_rng(n).normal(size=n).tolist()
    assert iqm(values) == pytest.approx(_brute_force_iqm(values), rel=1e-12, abs=1e-12)


def test_iqm_known_values_and_flattening() -> None:
    assert iqm([1, 2, 3, 4, 5]) == 3.0  # cut 1 each end: mean of 2, 3, 4
    assert iqm([0, 0, 1, 1, 1, 1, 100, -100]) == 0.75  # cut 2 each end: mean of 0, 1, 1, 1
    assert iqm([[1, 2], [3, 100]]) == 2.5  # [runs, tasks] is flattened: cut 1 each end of 1, 2, 3, 100
    assert iqm([7.0]) == 7.0


def test_bootstrap_degenerate_inputs() -> None:
    assert stratified_bootstrap_ci([0.4]) == (0.4, 0.4)  # one run
    assert stratified_bootstrap_ci([0.25] * 6) == (0.25, 0.25)  # all equal
    assert stratified_bootstrap_ci([[1.0, 2.0]]) == (1.5, 1.5)  # one run of two tasks
    assert aggregate_runs([0.5]) == {"iqm": 0.5, "iqm_low": 0.5, "iqm_high": 0.5, "runs": 1.0}


def test_bootstrap_is_seeded_and_brackets_the_estimate() -> None:
    scores = np.random.default_rng(0).normal(size=8)
    a = stratified_bootstrap_ci(scores, seed=3)
    assert a == stratified_bootstrap_ci(scores, seed=3)
    assert a != stratified_bootstrap_ci(scores, seed=4)
    assert a[0] < iqm(scores) < a[1]
    wide, narrow = stratified_bootstrap_ci(scores, confidence=0.99), stratified_bootstrap_ci(scores, confidence=0.5)
    assert wide[0] < narrow[0] < narrow[1] < wide[1]


def test_bootstrap_is_stratified_by_task() -> None:
    """Every resampled column comes from its own column: a task whose runs all score 0 and one whose
    runs all score 10 give the IQM of (n zeros, n tens) in every sample, 5.0, never a mixture of
    rows drawn across tasks."""
    scores = np.stack([np.zeros(6), np.full(6, 10.0)], axis=1)  # [runs, tasks]
    assert stratified_bootstrap_ci(scores, "mean") == (5.0, 5.0)
    assert stratified_bootstrap_ci(scores, "iqm") == (5.0, 5.0)


@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_bootstrap_covers_the_true_value_near_the_nominal_rate(statistic: str) -> None:
    """Normal data (symmetric: the population IQM is the mean), 10 runs: the 95 % percentile
    interval covers the true value in roughly 95 % of 300 simulated experiments (the percentile
    bootstrap undercovers a little at 10 runs; loose bounds)."""
    rng = np.random.default_rng(2021)
    true_value = 1.5
    covered = 0
    trials = 300
    for k in range(trials):
        scores = rng.normal(true_value, 2.0, size=10)
        low, high = stratified_bootstrap_ci(scores, statistic, confidence=0.95, reps=500, seed=k)
        covered += low <= true_value <= high
    assert 0.85 <= covered / trials <= 0.99


def test_wilson_known_values() -> None:
    # Wilson (1927) at 95 %: 0 of 64 -> [0, 0.0566]; 32 of 64 -> [0.3810, 0.6190]; symmetric in k <-> n - k
    assert wilson_interval(0, 64) == (0.0, pytest.approx(0.0566240598, abs=1e-9))
    low, high = wilson_interval(32, 64)
    assert (low, high) == (pytest.approx(0.3810, abs=1e-4), pytest.approx(0.6190, abs=1e-4))
    for k, n in itertools.product(range(0, 11), [10]):
        lo, hi = wilson_interval(k, n)
        lo2, hi2 = wilson_interval(n - k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
        assert lo == pytest.approx(1 - hi2, abs=1e-12) and hi == pytest.approx(1 - lo2, abs=1e-12)
    # the closed form against the quadratic it solves: |p - x| = z sqrt(x (1 - x) / n) at both ends
    z = 1.959963984540054
    for x in wilson_interval(17, 64):
        assert abs(17 / 64 - x) == pytest.approx(z * math.sqrt(x * (1 - x) / 64), rel=1e-9)


def test_wilson_covers_near_the_nominal_rate() -> None:
    rng = np.random.default_rng(7)
    p, n, trials = 0.3, 64, 2000
    hits = rng.binomial(n, p, size=trials)
    covered = sum(lo <= p <= hi for lo, hi in (wilson_interval(int(k), n) for k in hits))
    assert 0.92 <= covered / trials <= 0.98


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: iqm([]), "scores: expected at least one score"),
        (lambda: iqm([1.0, float("nan")]), "scores: expected finite numbers, got nan"),
        (lambda: iqm("abc"), "scores: expected numbers"),
        (lambda: iqm(3.0), "scores: expected an array of 1 to"),
        (lambda: stratified_bootstrap_ci(np.zeros((2, 2, 2))), "scores: expected an array of 1 to 2 dimensions"),
        (lambda: stratified_bootstrap_ci([1.0], confidence=1.0), "confidence: expected a number in (0, 1)"),
        (lambda: stratified_bootstrap_ci([1.0], statistic="median"), "statistic: expected one of"),
        (lambda: stratified_bootstrap_ci([1.0], reps=0), "reps: expected an int >= 1"),
        (lambda: stratified_bootstrap_ci([1.0], seed=-1), "seed: expected an int >= 0"),
        (lambda: wilson_interval(3, 0), "trials: expected an int >= 1"),
        (lambda: wilson_interval(5, 4), "successes: expected an int in [0, trials = 4]"),
        (lambda: wilson_interval(0.5, 4), "successes: expected an int"),
        (lambda: wilson_interval(1, 4, confidence=0), "confidence: expected a number in (0, 1)"),
    ],
)
def test_bad_inputs_are_one_line_errors(call, message: str) -> None:
    with pytest.raises(StatisticsError) as info:
        call()
    assert str(info.value).startswith(message) and "\n" not in str(info.value)
