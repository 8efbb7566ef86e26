"""Across-seed statistics: mean and interquartile mean with bootstrap confidence intervals.

The IQM (mean of the middle 50% of runs, Agarwal et al. 2021) is robust to one outlier seed;
the intervals are percentile bootstraps over seeds (``scipy.stats.bootstrap``).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
from scipy import stats as scipy_stats

Statistic = Literal["mean", "iqm"]


def iqm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the 25%-trimmed mean along ``axis``."""
    return scipy_stats.trim_mean(x, 0.25, axis=axis)


def _statistic(name: Statistic):
    if name == "mean":
        return lambda x, axis=-1: np.mean(x, axis=axis)
    if name == "iqm":
        return iqm
    raise ValueError(f"statistic must be 'mean' or 'iqm', got {name!r}")


class Estimate(NamedTuple):
    """A point estimate and its confidence interval."""

    value: float | np.ndarray
    low: float | np.ndarray
    high: float | np.ndarray


def bootstrap(
    samples: np.ndarray,
    statistic: Statistic = "mean",
    *,
    confidence: float = 0.95,
    resamples: int = 5000,
    seed: int = 0,
) -> Estimate:
    """The statistic over seeds (axis 0) and its percentile-bootstrap confidence interval.

    ``samples`` has shape ``(seeds,)`` or ``(seeds, T)`` (e.g. a learning curve); the result has
    the trailing shape. With a single seed the interval collapses to the point.
    """
    samples = np.asarray(samples, np.float64)
    if samples.ndim == 0 or samples.shape[0] < 1:
        raise ValueError(f"need at least one sample along axis 0, got shape {samples.shape}")
    fn = _statistic(statistic)
    value = fn(samples, axis=0)
    if samples.shape[0] == 1 or np.all(samples == samples[:1]):
        return Estimate(value, value, value)
    result = scipy_stats.bootstrap(
        (samples,), fn, confidence_level=confidence, n_resamples=resamples, method="percentile",
        axis=0, vectorized=True, random_state=np.random.default_rng(seed),
    )
    return Estimate(value, result.confidence_interval.low, result.confidence_interval.high)
