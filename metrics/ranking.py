"""Policy-ranking agreement between real success rates ``R`` and imagined ones ``S`` (one entry per policy).

Both metrics have the signature ``f(real, imagined) -> float`` so that :func:`metrics.bootstrap_paired` can
resample policies for either.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from metrics._checks import as_pair_vectors


def pearson_r(real, imagined) -> float:
    """Pearson correlation between real and imagined success rates over policies (docs/metrics.md, via scipy).

    ``r = cov(R, S) / (std(R) std(S))``. Args: ``real``, ``imagined``: 1-D float sequences (P,), equal length.
    Returns a float; NaN when P < 2 or either input is constant (r is undefined there, not 0).
    """
    r, s = as_pair_vectors(real, imagined)
    if r.size < 2 or np.ptp(r) == 0 or np.ptp(s) == 0:
        return math.nan
    from scipy import stats

    with warnings.catch_warnings():
        # Near-constant inputs still make scipy warn; the NaN/number it returns is the answer we report.
        warnings.simplefilter("ignore")
        return float(stats.pearsonr(r, s)[0])


def mmrv(real, imagined) -> float:
    """Mean maximum rank violation (SIMPLER; docs/metrics.md).

    ``MMRV = (1/N) Σ_i max_j |R_i - R_j| · 1[(S_i > S_j) ≠ (R_i > R_j)]`` with strict comparisons; the
    magnitude comes from the real rates ``R`` only. Args: ``real``, ``imagined``: 1-D float sequences (N,),
    equal length. Returns a float in [0, max R - min R]; NaN for N = 0; 0 for a perfect ranking.
    """
    r, s = as_pair_vectors(real, imagined)
    if r.size == 0:
        return math.nan
    violated = (s[:, None] > s[None, :]) != (r[:, None] > r[None, :])
    cost = np.abs(r[:, None] - r[None, :]) * violated
    return float(cost.max(axis=1).mean())
