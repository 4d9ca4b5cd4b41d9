"""Policy-ranking agreement between real success rates ``R`` and imagined ones ``S`` (one entry per policy).

A ranking is judged over few units (10 or so policies, from fewer training runs), where a bootstrap over
policies alone is a poor interval, so each statistic here is one a reviewer can check at that size
(docs/metrics.md#ranking-over-few-policies):

- ``pearson_r`` with :func:`fisher_z_interval`; ``spearman_rho`` and ``kendall_tau`` (rank agreement);
- :func:`permutation_p`: the exact permutation p-value of r (all P! pairings up to ``EXACT_PERMUTATION_MAX``);
- :func:`leave_one_run_out`: the range of r when the policies of one training run at a time are left out (the
  policies of one run are not independent, so a ranking carried by one run shows here);
- ``mmrv`` under the two conventions in use (:data:`MMRV_CONVENTIONS`), each under its own name.

Every ``f(real, imagined) -> float`` here can be resampled over policies by :func:`metrics.bootstrap_paired`.
"""

from __future__ import annotations

import itertools
import math
import warnings
from typing import Callable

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


#: MMRV's two conventions, by the name under which each is reported. Both weigh a violated pair by the real gap
#: ``|R_i - R_j|`` and average each policy's largest violation over the N policies; they differ on ties.
MMRV_CONVENTIONS: dict[str, str] = {
    # SIMPLER's released code (simpler_env/utils/metrics.py); the harness's ``mmrv`` from the start
    "tie-inclusive": "violated when (R_i > R_j) != (S_i > S_j): a tie on one side only counts (SIMPLER's code)",
    # SIMPLER's defining equation: a constant estimator (copy-last) scores a perfect 0 under it
    "sign": "violated when (R_i - R_j)(S_i - S_j) < 0: ties never count (SIMPLER's paper equation)",
}
#: the metric name each convention is reported under
MMRV_METRIC = {"tie-inclusive": "mmrv", "sign": "mmrv_sign"}


def mmrv(real, imagined, convention: str = "tie-inclusive") -> float:
    """Mean maximum rank violation (SIMPLER; docs/metrics.md).

    ``MMRV = (1/N) Σ_i max_j |R_i - R_j| · v(i, j)``; the magnitude comes from the real rates ``R`` only, and
    ``v`` is the ``convention``'s violation (:data:`MMRV_CONVENTIONS`): ``"tie-inclusive"`` (default)
    ``1[(S_i > S_j) ≠ (R_i > R_j)]``, ``"sign"`` ``1[(R_i - R_j)(S_i - S_j) < 0]``. Args: ``real``,
    ``imagined``: 1-D float sequences (N,), equal length. Returns a float in [0, max R - min R]; NaN for N = 0;
    0 for a perfect ranking.
    """
    if convention not in MMRV_CONVENTIONS:
        raise ValueError(f"mmrv: convention {convention!r} is not one of {sorted(MMRV_CONVENTIONS)}")
    r, s = as_pair_vectors(real, imagined)
    if r.size == 0:
        return math.nan
    dr = r[:, None] - r[None, :]
    ds = s[:, None] - s[None, :]
    violated = (dr * ds < 0) if convention == "sign" else ((ds > 0) != (dr > 0))
    cost = np.abs(dr) * violated
    return float(cost.max(axis=1).mean())


def mmrv_sign(real, imagined) -> float:
    """:func:`mmrv` under the ``"sign"`` convention (ties never violate), as one ``f(real, imagined)``."""
    return mmrv(real, imagined, convention="sign")


def _rank_statistic(name: str, real, imagined) -> float:
    r, s = as_pair_vectors(real, imagined)
    if r.size < 2 or np.ptp(r) == 0 or np.ptp(s) == 0:
        return math.nan
    from scipy import stats

    fn = stats.spearmanr if name == "spearman" else stats.kendalltau  # tau-b: ties corrected on both sides
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(fn(r, s)[0])


def spearman_rho(real, imagined) -> float:
    """Spearman's ρ: Pearson r of the ranks (ties get their mean rank). NaN when P < 2 or either is constant."""
    return _rank_statistic("spearman", real, imagined)


def kendall_tau(real, imagined) -> float:
    """Kendall's τ-b: (concordant − discordant pairs) over the pairs, corrected for ties on either side.
    NaN when P < 2 or either input is constant."""
    return _rank_statistic("kendall", real, imagined)


def fisher_z_interval(r: float, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Fisher-z interval of a Pearson r over ``n`` units: ``tanh(atanh(r) ± z_{(1+c)/2} / sqrt(n - 3))``.

    It assumes the pairs are independent and roughly bivariate normal; with success rates of few policies it is
    an approximation, and the wider of it and the bootstrap is the honest one. NaN, NaN when r is NaN or
    n < 4 (no interval); r = ±1 gives (±1, ±1).
    """
    if not 0 < confidence < 1:
        raise ValueError(f"fisher_z_interval: confidence must be in (0, 1), got {confidence!r}")
    if not math.isfinite(r) or n < 4:
        return math.nan, math.nan
    if abs(r) >= 1.0:
        return float(r), float(r)
    from scipy import stats

    z, half = math.atanh(r), float(stats.norm.ppf(0.5 + confidence / 2)) / math.sqrt(n - 3)
    return math.tanh(z - half), math.tanh(z + half)


#: up to this many policies the permutation p-value enumerates every pairing (10! = 3,628,800); beyond, it
#: draws ``PERMUTATION_SAMPLES`` random ones and says so
EXACT_PERMUTATION_MAX = 10
PERMUTATION_SAMPLES = 200_000


def permutation_p(real, imagined, alternative: str = "greater", seed: int = 0) -> tuple[float, bool]:
    """The permutation p-value of Pearson r: the share of pairings of ``imagined`` with ``real`` whose r is at
    least as extreme as the observed one. Returns ``(p, exact)``.

    ``alternative``: ``"greater"`` (default: the hypothesis is that imagined success ranks like real success, r
    > 0), ``"less"`` or ``"two-sided"`` (|r|). Exact (every one of the P! pairings, the observed one included)
    for P ≤ :data:`EXACT_PERMUTATION_MAX`, else ``PERMUTATION_SAMPLES`` random pairings plus the observed one
    (``exact`` False). NaN when r is undefined (P < 3 or either input constant). Without ties the smallest exact
    p is 1/P!; ties in ``imagined`` make pairings equal to the observed one, and raise it.
    """
    if alternative not in ("greater", "less", "two-sided"):
        raise ValueError(f"permutation_p: alternative must be 'greater', 'less' or 'two-sided', got {alternative!r}")
    r, s = as_pair_vectors(real, imagined)
    n = int(r.size)
    if n < 3 or np.ptp(r) == 0 or np.ptp(s) == 0:
        return math.nan, n <= EXACT_PERMUTATION_MAX
    # r of a pairing is an affine function of Σ r_i s_π(i): compare those sums (exactly what r orders by)
    rc = (r - r.mean()) / np.linalg.norm(r - r.mean())
    sc = (s - s.mean()) / np.linalg.norm(s - s.mean())
    observed = float(rc @ sc)
    exact = n <= EXACT_PERMUTATION_MAX
    if exact:
        perms = itertools.permutations(range(n))
        total = math.factorial(n)
    else:
        rng = np.random.default_rng(seed)
        total = PERMUTATION_SAMPLES + 1
    tol = 1e-12 * max(1.0, abs(observed))  # equal pairings (ties in S) must count as "as extreme"
    hits, seen, block = 0, 0, 200_000
    while seen < total:
        m = min(block, total - seen)
        if exact:
            idx = np.fromiter(itertools.chain.from_iterable(itertools.islice(perms, m)), dtype=np.int64,
                              count=m * n).reshape(m, n)
        else:
            idx = rng.permuted(np.tile(np.arange(n), (m, 1)), axis=1)
            if seen == 0:
                idx[0] = np.arange(n)  # the observed pairing is one of the permutations counted
        stats_ = sc[idx] @ rc
        if alternative == "greater":
            hits += int(np.sum(stats_ >= observed - tol))
        elif alternative == "less":
            hits += int(np.sum(stats_ <= observed + tol))
        else:
            hits += int(np.sum(np.abs(stats_) >= abs(observed) - tol))
        seen += m
    return hits / total, exact


def leave_one_run_out(fn: Callable, real, imagined, runs) -> tuple[float, float, dict]:
    """``fn(real, imagined)`` with the policies of each training run in turn left out: ``(min, max, per_run)``.

    ``runs``: the training run of each policy (P,), e.g. ``"bc-cnn/seed0"``; snapshots of one run share it.
    ``per_run`` maps each run to ``fn`` without it; min/max ignore NaN entries (NaN, NaN if all are). Fewer
    than 2 runs: NaN, NaN, {}.
    """
    r, s = as_pair_vectors(real, imagined)
    runs = np.asarray(list(runs), dtype=object)
    if runs.shape != r.shape:
        raise ValueError(f"leave_one_run_out: runs has {runs.size} entries, expected one per policy ({r.size})")
    names = list(dict.fromkeys(runs.tolist()))
    if len(names) < 2:
        return math.nan, math.nan, {}
    per_run = {name: float(fn(r[runs != name], s[runs != name])) for name in names}
    finite = [v for v in per_run.values() if math.isfinite(v)]
    if not finite:
        return math.nan, math.nan, per_run
    return min(finite), max(finite), per_run
