"""Statistics of evaluations: success rates with confidence intervals, aggregates over runs.

- :func:`wilson_interval`: the Wilson score interval of a success rate (``k`` successes in ``n``
  episodes), closed form, used for the random-start success rate of one run;
- :func:`iqm`: the interquartile mean, the mean of the middle half of the scores (Agarwal et al. 2021,
  "Deep RL at the edge of the statistical precipice"; as ``rliable``, ``scipy.stats.trim_mean(x, 0.25)``:
  ``floor(n / 4)`` scores are cut from each end, so for 5 runs it is the mean of the middle 3);
- :func:`stratified_bootstrap_ci`: the percentile interval of a statistic (IQM by default) under the
  stratified bootstrap of Agarwal et al. (runs are resampled with replacement within each task, i.e.
  each column of a ``[runs, tasks]`` array; one column is a plain bootstrap over runs), seeded;
- :func:`aggregate_runs`: IQM, its interval and the number of runs in one dict (the sweep columns).

Everything is deterministic: the bootstrap draws from ``numpy.random.default_rng(seed)``. Bad input
(empty, non-finite or mis-shaped scores, a confidence outside (0, 1)) raises
:class:`ppo.errors.StatisticsError` naming the argument. ``rliable`` is not needed; the numbers agree
with it up to Monte-Carlo noise of the bootstrap (docs/ppo.md, "Evaluation protocol").
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import Any, Callable

import numpy as np

from .errors import StatisticsError

__all__ = ["aggregate_runs", "iqm", "stratified_bootstrap_ci", "wilson_interval"]

#: A statistic of scores along their last axis: ``[..., n] -> [...]``.
Statistic = Callable[[np.ndarray], np.ndarray]


def _check_confidence(confidence: Any) -> float:
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not 0.0 < confidence < 1.0:
        raise StatisticsError(f"confidence: expected a number in (0, 1), e.g. 0.95, got {confidence!r}")
    return float(confidence)


def _scores_array(scores: Any, max_dims: int) -> np.ndarray:
    """``scores`` as a float64 array of 1..max_dims dimensions, non-empty and finite."""
    try:
        x = np.asarray(scores, dtype=np.float64)
    except (TypeError, ValueError):
        raise StatisticsError(f"scores: expected numbers, got {scores!r}") from None
    if x.ndim == 0 or x.ndim > max_dims:
        raise StatisticsError(f"scores: expected an array of 1 to {max_dims} dimensions, got shape {list(x.shape)}")
    if x.size == 0:
        raise StatisticsError("scores: expected at least one score, got none")
    if not np.isfinite(x).all():
        raise StatisticsError(f"scores: expected finite numbers, got {x.ravel()[~np.isfinite(x.ravel())][0]}")
    return x


def _iqm_last_axis(x: np.ndarray) -> np.ndarray:
    """IQM along the last axis: ``[..., n] -> [...]``, cutting ``floor(n / 4)`` scores from each end."""
    n = x.shape[-1]
    cut = n // 4
    return np.sort(x, axis=-1)[..., cut : n - cut].mean(axis=-1)


def iqm(scores: Any) -> float:
    """The interquartile mean of all scores (any shape, flattened): sort, drop ``floor(n / 4)`` scores
    at each end, average the rest. One score is its own IQM."""
    return float(_iqm_last_axis(_scores_array(scores, max_dims=8).ravel()))


def _mean_last_axis(x: np.ndarray) -> np.ndarray:
    return x.mean(axis=-1)


#: The statistics :func:`stratified_bootstrap_ci` knows by name.
STATISTICS: dict[str, Statistic] = {"iqm": _iqm_last_axis, "mean": _mean_last_axis}


def stratified_bootstrap_ci(
    scores: Any, statistic: str = "iqm", confidence: float = 0.95, reps: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile confidence interval ``(low, high)`` of ``statistic`` over the runs.

    ``scores``: ``[runs]`` or ``[runs, tasks]``. Each of the ``reps`` bootstrap samples draws ``runs``
    rows with replacement independently in every task column (the stratified bootstrap of Agarwal et
    al. 2021) and computes the statistic (``"iqm"`` or ``"mean"``) of all its ``runs * tasks`` scores;
    the interval is the ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` quantiles of those. One run,
    or all scores equal: the interval is the single value.
    """
    x = _scores_array(scores, max_dims=2)
    if x.ndim == 1:
        x = x[:, None]
    confidence = _check_confidence(confidence)
    if statistic not in STATISTICS:
        raise StatisticsError(f"statistic: expected one of {sorted(STATISTICS)}, got {statistic!r}")
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise StatisticsError(f"reps: expected an int >= 1, got {reps!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise StatisticsError(f"seed: expected an int >= 0, got {seed!r}")
    runs, tasks = x.shape
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, runs, size=(reps, runs, tasks))  # [reps, runs, tasks]
    resampled = x[rows, np.arange(tasks)]  # [reps, runs, tasks]: column t only from column t
    values = STATISTICS[statistic](resampled.reshape(reps, runs * tasks))  # [reps]
    alpha = 1.0 - confidence
    low, high = np.quantile(values, [alpha / 2, 1.0 - alpha / 2])
    return float(low), float(high)


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval ``(low, high)`` of a success probability from ``successes`` in ``trials``.

    ``p = k / n``, ``z`` the two-sided normal quantile of ``confidence``:
    ``(p + z^2 / 2n +- z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n)``. Unlike the normal
    approximation it stays inside [0, 1] and is not empty at 0 or n successes (0 of 64 at 95 %:
    [0, 0.057]).
    """
    for name, value in (("successes", successes), ("trials", trials)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise StatisticsError(f"{name}: expected an int, got {value!r}")
    if trials < 1:
        raise StatisticsError(f"trials: expected an int >= 1, got {trials}")
    if not 0 <= successes <= trials:
        raise StatisticsError(f"successes: expected an int in [0, trials = {trials}], got {successes}")
    z = NormalDist().inv_cdf(0.5 + _check_confidence(confidence) / 2)
    n, p = float(trials), successes / trials
    centre = p + z * z / (2 * n)
    spread = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    scale = 1 + z * z / n
    # at k = 0 (k = n) the low (high) end is 0 (1) exactly; the formula leaves float rounding there
    low = 0.0 if successes == 0 else (centre - spread) / scale
    high = 1.0 if successes == trials else (centre + spread) / scale
    return low, high


def aggregate_runs(scores: Any, confidence: float = 0.95, reps: int = 2000, seed: int = 0) -> dict[str, float]:
    """``{"iqm", "iqm_low", "iqm_high", "runs"}`` of the per-run scores ``[runs]`` (or ``[runs, tasks]``):
    :func:`iqm` and its :func:`stratified_bootstrap_ci`."""
    x = _scores_array(scores, max_dims=2)
    low, high = stratified_bootstrap_ci(x, "iqm", confidence=confidence, reps=reps, seed=seed)
    return {"iqm": iqm(x), "iqm_low": low, "iqm_high": high, "runs": float(x.shape[0])}
