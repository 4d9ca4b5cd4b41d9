"""Metric modules (LPIPS, ΔLPIPS, round-trip, action shuffle, Pearson r, MMRV): pure functions + thin classes.

Definitions: ``docs/metrics.md``.

- ``lpips_net`` / ``LpipsNet`` / ``backbone_name``: ``d(x, y)``, LPIPS AlexNet v0.1 (``lpips[alex]``; where the
  trunk came from is ``LpipsNet.provenance``, :mod:`metrics.lpips_trunk`), or the seeded random trunk with a
  loud warning where no pretrained trunk can be had (``lpips[alex-random]``).
- ``lpips_distance``, ``lpips_many``, ``delta_lpips``, ``delta_lpips_many`` (Sec. 4.2.1), ``round_trip``
  (Sec. 4.2.2): perceptual distances on uint8 (N, H, W, 3) frames.
- ``psnr``, ``ssim``: pixel metrics per image pair.
- ``pearson_r``, ``spearman_rho``, ``kendall_tau``, ``mmrv`` (and ``mmrv_sign``, its other convention):
  ranking agreement ``f(real, imagined) -> float`` over policies; ``fisher_z_interval``, ``permutation_p`` and
  ``leave_one_run_out``, the statistics that few policies need.
- ``progress_exact_match``: share of imagined steps whose progress equals the simulator's label (0.1 grid).
- ``Aggregate``, ``bootstrap_ci``, ``bootstrap_paired``: every reported number with ``n`` and a 95% interval.
- ``derangement``, ``shuffle_chunks``, ``corrupt_chunks``: action corruption (App. B).
- ``LPIPS``, ``DeltaLPIPS``, ``PSNR``, ``SSIM``: stateful accumulators (``update``/``compute``/``reset``).
- ``HIGHER_IS_BETTER``, ``higher_is_better``: which way each reported metric improves (the one place it is held).
"""

from metrics.aggregate import Aggregate, bootstrap_ci, bootstrap_paired
from metrics.classes import LPIPS, PSNR, SSIM, DeltaLPIPS
from metrics.directions import HIGHER_IS_BETTER, higher_is_better
from metrics.lpips_model import (
    RANDOM_BACKBONE_SEED,
    LpipsNet,
    LpipsRandomBackboneWarning,
    LpipsUnavailableError,
    backbone_name,
    clear_cache,
    lpips_net,
)
from metrics.perceptual import (
    MOTION_RMS_THRESHOLD,
    DeltaLpipsResult,
    delta_lpips,
    delta_lpips_between,
    delta_lpips_many,
    lpips_distance,
    lpips_many,
    motion_rms,
    round_trip,
)
from metrics.pixel import PSNR_CAP_DB, psnr, ssim
from metrics.progress import PROGRESS_GRID, progress_exact_match
from metrics.ranking import (
    MMRV_CONVENTIONS,
    fisher_z_interval,
    kendall_tau,
    leave_one_run_out,
    mmrv,
    mmrv_sign,
    pearson_r,
    permutation_p,
    spearman_rho,
)
from metrics.shuffle import corrupt_chunks, derangement, shuffle_chunks

__all__ = [
    "Aggregate",
    "DeltaLPIPS",
    "DeltaLpipsResult",
    "HIGHER_IS_BETTER",
    "LPIPS",
    "LpipsNet",
    "LpipsRandomBackboneWarning",
    "LpipsUnavailableError",
    "MOTION_RMS_THRESHOLD",
    "PSNR",
    "PROGRESS_GRID",
    "PSNR_CAP_DB",
    "RANDOM_BACKBONE_SEED",
    "SSIM",
    "backbone_name",
    "bootstrap_ci",
    "bootstrap_paired",
    "clear_cache",
    "corrupt_chunks",
    "delta_lpips",
    "delta_lpips_between",
    "delta_lpips_many",
    "derangement",
    "higher_is_better",
    "lpips_distance",
    "lpips_many",
    "lpips_net",
    "mmrv",
    "motion_rms",
    "pearson_r",
    "permutation_p",
    "spearman_rho",
    "kendall_tau",
    "fisher_z_interval",
    "leave_one_run_out",
    "mmrv_sign",
    "MMRV_CONVENTIONS",
    "progress_exact_match",
    "psnr",
    "round_trip",
    "shuffle_chunks",
    "ssim",
]
