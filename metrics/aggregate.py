"""Aggregates with ``n`` and a bootstrap 95% interval (docs/metrics.md: over episodes; over policies for r, MMRV).

An empty aggregate is NaN with ``n = 0``, never 0 (a benchmark must surface ``n = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from metrics._checks import as_pair_vectors, as_vector

# Resample means are computed in blocks of at most this many drawn indices, to bound memory for large n.
_BLOCK = 1 << 22


@dataclass(frozen=True)
class Aggregate:
    """A reported number: ``value`` with a bootstrap interval ``[ci_low, ci_high]`` over ``n`` items."""

    value: float
    ci_low: float
    ci_high: float
    n: int


_EMPTY = Aggregate(math.nan, math.nan, math.nan, 0)


def _check_resampling(n_resamples, confidence) -> None:
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, (int, np.integer)) or n_resamples < 1:
        raise ValueError(f"n_resamples: expected a positive int, got {n_resamples!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence: expected a level in (0, 1), e.g. 0.95, got {confidence!r}")


def _interval(value: float, stats: np.ndarray, confidence: float, n: int) -> Aggregate:
    stats = stats[np.isfinite(stats)]
    if not math.isfinite(value) or stats.size == 0:
        return Aggregate(value, math.nan, math.nan, n)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.percentile(stats, [100.0 * alpha, 100.0 * (1.0 - alpha)])
    # The point estimate always lies in its reported interval: a percentile interval can miss it by rounding
    # (constant data) or, rarely, by skew; a table whose value falls outside its own interval misleads.
    return Aggregate(value, float(min(lo, value)), float(max(hi, value)), n)


def bootstrap_ci(values, n_resamples: int = 1000, confidence: float = 0.95, seed: int = 0) -> Aggregate:
    """Mean of the finite values with a percentile-bootstrap interval over items.

    ``value = mean(v)`` over finite entries (NaN/inf entries are dropped and not counted in ``n``); the
    interval is the ``(1-c)/2`` and ``(1+c)/2`` percentiles of the means of ``n_resamples`` resamples drawn
    with replacement. Args: ``values``: 1-D float sequence (M,). Empty -> ``Aggregate(nan, nan, nan, 0)``;
    n = 1 -> interval equals the value. Deterministic for a ``seed``.
    """
    _check_resampling(n_resamples, confidence)
    v = as_vector("values", values)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return _EMPTY
    value = float(v.mean())
    if n == 1:
        return Aggregate(value, value, value, 1)
    rng = np.random.default_rng(seed)
    means = np.empty(n_resamples)
    rows = max(1, _BLOCK // n)
    for i in range(0, n_resamples, rows):
        m = min(rows, n_resamples - i)
        means[i : i + m] = v[rng.integers(0, n, size=(m, n))].mean(axis=1)
    return _interval(value, means, confidence, n)


def bootstrap_paired(
    fn: Callable[[np.ndarray, np.ndarray], float],
    real,
    imagined,
    n_resamples: int = 1000,
    seed: int = 0,
    confidence: float = 0.95,
) -> Aggregate:
    """``fn(real, imagined)`` (e.g. :func:`pearson_r`, :func:`mmrv`) with a bootstrap interval over policies.

    Each resample draws policy indices with replacement and keeps the pairs ``(R_i, S_i)`` together; resamples
    where ``fn`` is NaN (e.g. r of a resample with one distinct policy) are ignored. Args: ``real``,
    ``imagined``: 1-D float sequences (P,), equal length. ``n`` is P; P = 0 -> ``Aggregate(nan, nan, nan, 0)``.
    If ``fn`` of the full data is NaN, so is the interval. Deterministic for a ``seed``.
    """
    _check_resampling(n_resamples, confidence)
    r, s = as_pair_vectors(real, imagined)
    n = int(r.size)
    if n == 0:
        return _EMPTY
    value = float(fn(r, s))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_resamples, n))
    stats = np.array([float(fn(r[i], s[i])) for i in idx])
    return _interval(value, stats, confidence, n)
