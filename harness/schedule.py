"""The learning-rate schedule of every trainer in the project: linear warm-up, then cosine decay to 10%.

Progress is the step fraction or, under a wall-clock budget, the elapsed fraction when larger, so the decay
also ends on time and the last updates refine at a small rate (the trajectory then depends on the clock;
without a budget it is exactly reproducible).
"""

from __future__ import annotations

import math


def budget_fraction(step: int, steps: int, elapsed_s: float, budget_s: float | None) -> float:
    """How far through its budget a run is, in [0, 1]: the larger of the step and the time fraction."""
    by_steps = step / steps if steps else 1.0
    by_time = elapsed_s / budget_s if budget_s else 0.0
    return min(1.0, max(by_steps, by_time))


def warmup_cosine(base_lr: float, step: int, warmup: int, fraction: float, floor: float = 0.1) -> float:
    """``base_lr · min(1, (step+1)/warmup) · (floor + (1-floor)/2 · (1 + cos(π·fraction)))``."""
    warm = min(1.0, (step + 1) / max(warmup, 1))
    return base_lr * warm * (floor + (1.0 - floor) / 2.0 * (1.0 + math.cos(math.pi * fraction)))
