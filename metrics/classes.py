"""Thin stateful metrics (torchmetrics style): ``update`` accumulates per-item values, ``compute`` aggregates.

``compute()`` returns an :class:`~metrics.aggregate.Aggregate` (mean with a bootstrap interval and ``n``,
``docs/metrics.md``); accumulating over several ``update`` calls gives the same result as one call with all items.
"""

from __future__ import annotations

import numpy as np

from metrics.aggregate import Aggregate, bootstrap_ci
from metrics.directions import HIGHER_IS_BETTER
from metrics.lpips_model import LpipsNet, lpips_net
from metrics.perceptual import (
    MOTION_RMS_THRESHOLD,
    DeltaLpipsResult,
    delta_lpips,
    delta_lpips_many,
    lpips_distance,
)
from metrics.pixel import psnr, ssim


class _Metric:
    """Base: keeps a list of per-item float64 arrays; ``compute`` bootstraps over their concatenation."""

    higher_is_better: bool
    name: str

    def __init__(self, n_resamples: int = 1000, confidence: float = 0.95, seed: int = 0):
        self.n_resamples, self.confidence, self.seed = n_resamples, confidence, seed
        self._values: list[np.ndarray] = []

    def values(self) -> np.ndarray:
        """Every per-item value accumulated so far, float64 (M,), in update order."""
        return np.concatenate(self._values) if self._values else np.empty(0)

    def compute(self) -> Aggregate:
        """Mean over items with a bootstrap interval (:func:`bootstrap_ci`); NaN with n = 0 before any update."""
        return bootstrap_ci(self.values(), self.n_resamples, self.confidence, self.seed)

    def reset(self) -> None:
        """Forget every accumulated value."""
        self._values = []

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, items={self.values().size})"


class PSNR(_Metric):
    """PSNR per image pair (:func:`metrics.psnr`, capped at ``PSNR_CAP_DB``); an item is one pair."""

    higher_is_better = HIGHER_IS_BETTER["psnr"]
    name = "psnr"

    def update(self, pred: np.ndarray, target: np.ndarray) -> None:
        """Args: ``pred``, ``target``: uint8 (N, H, W, 3), same shape."""
        self._values.append(psnr(pred, target))


class SSIM(_Metric):
    """SSIM per image pair (:func:`metrics.ssim`); an item is one pair."""

    higher_is_better = HIGHER_IS_BETTER["ssim"]
    name = "ssim"

    def update(self, pred: np.ndarray, target: np.ndarray) -> None:
        """Args: ``pred``, ``target``: uint8 (N, H, W, 3), same shape, H, W >= 11."""
        self._values.append(ssim(pred, target))


class LPIPS(_Metric):
    """LPIPS per image pair (:func:`metrics.lpips_distance`); an item is one pair.

    ``name`` is the backbone's (``lpips[alex]`` or ``lpips[alex-random]``) so that results say which it was.
    """

    higher_is_better = HIGHER_IS_BETTER["lpips"]

    def __init__(self, net: LpipsNet | None = None, batch_size: int = 64, **kwargs):
        super().__init__(**kwargs)
        self.net = lpips_net() if net is None else net
        self.batch_size = batch_size
        self.name = self.net.name

    def update(self, pred: np.ndarray, target: np.ndarray) -> None:
        """Args: ``pred``, ``target``: uint8 (N, H, W, 3), same shape."""
        self._values.append(lpips_distance(pred, target, self.net, self.batch_size))


class DeltaLPIPS(_Metric):
    """ΔLPIPS (Sec. 4.2.1) per rollout; an item is one rollout, its value the mean over its used steps.

    Rollouts whose steps were all excluded (no ground-truth motion) have value NaN: they are kept in
    ``values()`` but dropped from ``compute()`` (not counted in ``n``); ``n_excluded`` counts excluded steps
    over all rollouts and ``n_used`` the scored ones. ``name`` is ``"delta_" + backbone name``.
    """

    higher_is_better = HIGHER_IS_BETTER["delta_lpips"]

    def __init__(
        self,
        net: LpipsNet | None = None,
        threshold: float = MOTION_RMS_THRESHOLD,
        batch_size: int = 64,
        **kwargs,
    ):
        super().__init__(**kwargs)
        self.net = lpips_net() if net is None else net
        self.threshold, self.batch_size = threshold, batch_size
        self.name = "delta_" + self.net.name
        self.n_used = self.n_excluded = 0

    def _add(self, results: list[DeltaLpipsResult]) -> None:
        self._values.append(np.array([r.value for r in results], dtype=np.float64))
        self.n_used += sum(r.n_used for r in results)
        self.n_excluded += sum(r.n_excluded for r in results)

    def update(self, pred_seq: np.ndarray, gt_seq: np.ndarray) -> DeltaLpipsResult:
        """Add one rollout. Args: ``pred_seq``: uint8 (K, H, W, 3) = ô_Δ..ô_KΔ; ``gt_seq``: uint8
        (K + 1, H, W, 3) = o_0..o_KΔ. Returns its :class:`DeltaLpipsResult`."""
        res = delta_lpips(pred_seq, gt_seq, self.net, self.threshold, self.batch_size)
        self._add([res])
        return res

    def update_many(self, pred_seqs: list, gt_seqs: list) -> list[DeltaLpipsResult]:
        """Add many rollouts, scored in shared batches (:func:`delta_lpips_many`); same as one ``update`` each."""
        res = delta_lpips_many(pred_seqs, gt_seqs, self.net, self.threshold, self.batch_size)
        self._add(res)
        return res

    def reset(self) -> None:
        super().reset()
        self.n_used = self.n_excluded = 0
