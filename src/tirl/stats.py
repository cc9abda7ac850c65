"""Statistics over seeds with rliable (Agarwal et al. 2021): stratified-bootstrap CIs, IQM, probability of improvement.

A score matrix is (runs x tasks): one row per seed, one column per table cell ("task"). rliable's stratified
bootstrap resamples the runs within each task, so one call gives every cell's CI at once. Its resampling
draws from NumPy's global generator, which is seeded here and restored after, so a report is deterministic.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator, Sequence

import numpy as np

SEED = 0
RESAMPLES = 2000
CONFIDENCE = 0.95
# The fewest seeds a CI is given for. Over n <= 3 seeds the percentile bootstrap returns their range (one
# seed's value fills all n draws with probability n^-n, above 2.5%), so two rows' CIs apart means every seed of
# one above every seed of the other: chance alone does that 1 time in 6 with two seeds a side, 1 in 20 with three.
MIN_CI_SEEDS = 3
Interval = tuple[float, float]


@contextmanager
def seeded_numpy(seed: int = SEED) -> Iterator[None]:
    """NumPy's global generator seeded (rliable's StratifiedBootstrap draws its resamples from it, whatever
    random_state it is given); its old state restored after."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def interval_estimates(scores: np.ndarray, statistic) -> tuple[np.ndarray, np.ndarray]:
    """Point estimates and 95% percentile CIs (2 x tasks) of a per-task statistic of a (runs x tasks) matrix."""
    from rliable import library

    with seeded_numpy():
        points, intervals = library.get_interval_estimates(
            {"x": scores}, statistic, reps=RESAMPLES, confidence_interval_size=CONFIDENCE, method="percentile")
    return np.atleast_1d(points["x"]), np.asarray(intervals["x"]).reshape(2, -1)


def mean_cis(columns: Sequence[Sequence[float]]) -> list[Interval]:
    """The 95% stratified-bootstrap CI of the mean of each column (one value per seed, all of one length)."""
    scores = np.asarray(columns, dtype=float).T
    _, intervals = interval_estimates(scores, lambda s: np.mean(s, axis=0))
    return [(float(lo), float(hi)) for lo, hi in intervals.T]


def iqm(scores: np.ndarray) -> np.ndarray:
    """The interquartile mean of each task (column): rliable's aggregate_iqm (scipy's 25%-trimmed mean, int(n/4)
    runs cut at each end) per task, sorted once for all tasks so each of the 2000 resamples is one NumPy call."""
    cut = int(0.25 * len(scores))
    return np.sort(scores, axis=0)[cut:len(scores) - cut].mean(axis=0)


def iqm_cis(columns: Sequence[Sequence[float]]) -> list[tuple[float, float, float]]:
    """IQM over seeds and its 95% CI, per column."""
    points, intervals = interval_estimates(np.asarray(columns, dtype=float).T, iqm)
    return [(float(p), float(lo), float(hi)) for p, (lo, hi) in zip(points, intervals.T)]


def improvement_probability(x: Sequence[float], y: Sequence[float]) -> float:
    """P(X > Y) (+ half of P(X = Y)) for a seed of X and a seed of Y: rliable's probability of improvement."""
    from rliable import metrics

    return float(metrics.probability_of_improvement(np.asarray(x, float)[:, None], np.asarray(y, float)[:, None]))


def separated(above: Interval, below: Interval) -> bool:
    """Whether the first CI lies wholly above the second: the difference the tables bold."""
    return above[0] > below[1]
