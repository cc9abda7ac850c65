"""Statistics over seeds, as rliable (Agarwal et al. 2021) computes them: bootstrap CIs, IQM, probability of improvement.

A score matrix is (runs x tasks): one row per seed, one column per table cell ("task"). rliable's stratified
bootstrap resamples the runs within each task, drawing each task's indices in turn from NumPy's global generator,
so a cell's CI would move when an unrelated cell joins the matrix. Here each resample draws one set of run indices
for every task (arch's IID bootstrap, the engine rliable's bootstrap runs on, seeded): per task the same bootstrap,
and a cell's CI depends on its own values alone.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

SEED = 0
RESAMPLES = 2000
CONFIDENCE = 0.95
# The fewest seeds a CI is given for. Over n <= 3 seeds the percentile bootstrap returns their range (one
# seed's value fills all n draws with probability n^-n, above 2.5%), so two rows' CIs apart means every seed of
# one above every seed of the other: chance alone does that 1 time in 6 with two seeds a side, 1 in 20 with three.
MIN_CI_SEEDS = 3
Interval = tuple[float, float]


def interval_estimates(scores: np.ndarray, statistic) -> tuple[np.ndarray, np.ndarray]:
    """Point estimates and 95% percentile CIs (2 x tasks) of a per-task statistic of a (runs x tasks) matrix."""
    from arch.bootstrap import IIDBootstrap

    bootstrap = IIDBootstrap(scores, seed=SEED)
    intervals = bootstrap.conf_int(statistic, reps=RESAMPLES, size=CONFIDENCE, method="percentile")
    return np.atleast_1d(statistic(scores)), np.asarray(intervals).reshape(2, -1)


def mean_cis(columns: Sequence[Sequence[float]]) -> list[Interval]:
    """The 95% bootstrap CI of the mean of each column (one value per seed, all of one length)."""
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
