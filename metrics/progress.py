"""Progress predictions against the simulator's labels (Sec. 3.3's progress token, App. C's milestones)."""

from __future__ import annotations

import numpy as np

from metrics._checks import as_vector

#: progress values live on the grid 0.0, 0.1, ..., 1.0 (the progress token's values)
PROGRESS_GRID = 0.1


def progress_exact_match(predicted, label, grid: float = PROGRESS_GRID) -> float:
    """Share of steps whose predicted progress equals the label once both are rounded to ``grid``.

    ``predicted``, ``label``: 1-D float sequences (K,) in [0, 1], one value per imagined step. Rounding is
    half up (0.25 -> 0.3), as the progress token's. K = 0 -> NaN (no steps, no share)."""
    p, y = as_vector("predicted", predicted), as_vector("label", label)
    if p.shape != y.shape:
        raise ValueError(f"predicted and label: expected the same length, got {p.shape} and {y.shape}")
    if p.size == 0:
        return float("nan")
    snap = lambda v: np.floor(v / grid + 0.5 + 1e-9).astype(np.int64)  # noqa: E731  (1e-9: 0.3/0.1 = 2.9999…)
    return float(np.mean(snap(p) == snap(y)))
