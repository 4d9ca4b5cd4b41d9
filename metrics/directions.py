"""Which way each reported metric improves: the one table that the metric classes, the suites' aggregates
(``higher_is_better`` in results.json) and the reports' arrows read.

Keys are metric names as results.json writes them (``MetricValue.metric``), independent of the LPIPS backbone.
"""

from __future__ import annotations

HIGHER_IS_BETTER: dict[str, bool] = {
    "lpips": False,
    "delta_lpips": False,
    "psnr": True,
    "ssim": True,
    "round_trip": False,
    "round_trip_gap": False,
    "pearson_r": True,
    "mmrv": False,
    # ranking over few policies (docs/metrics.md#ranking-over-few-policies): the same r with its Fisher-z interval
    # and with its range over leave-one-training-run-out subsets, rank correlations, MMRV's other convention, and
    # r's permutation p-value (smaller: stronger evidence that imagined success ranks like real success)
    "pearson_r_fisher_z": True,
    "pearson_r_leave_one_run_out": True,
    "spearman_rho": True,
    "kendall_tau": True,
    "mmrv_sign": False,
    "permutation_p": False,
    # the common success judge measured on a model's imagined frames, against each rollout's truth (policy-replay:
    # the simulator's verdict on the same actions; policy-eval: a simulator-dynamics row's own flag)
    "judge_accuracy": True,
    "judge_precision": True,
    "judge_recall": True,
    "judge_specificity": True,
    # the simulator's final progress of the rollouts in one cell of the judge's confusion matrix (its false
    # positives near 1: near-misses): descriptive, the arrow says nothing
    "final_progress_by_verdict": True,
    # a success rate by some estimate (the judge-imagined suite: the simulator's, the judge's, corrected): higher is
    # not better, but the column's arrow has to say something; the tables compare each with the simulator's
    "success_rate": True,
    # the sensitivity suite: a wrong chunk's error minus the own chunk's (a model that follows actions is hurt
    # by wrong ones), and the distance between own- and other-chunk predictions (0 for one that ignores them)
    "action_gap": True,
    # ΔLPIPS of the change a model makes relative to its own no-op prediction, against the real change
    "effect_delta_lpips": False,
    # progress predictions against the simulator: exact matches per step, and imagined = real success per rollout
    "progress_exact": True,
    "success_accuracy": True,
    "action_response": True,
    # policy evaluation: success rates (a policy's real or imagined rate: higher is a better policy, not a better
    # world model; the world model is judged by pearson_r, mmrv and the replay's accuracy), seconds per policy
    "real_success": True,
    "imagined_success": True,
    "replay_accuracy": True,
    "confusion": True,
    "imagined_seconds_per_policy": False,
    # a world-model suite's row: seconds its rollouts took to imagine in the run, summed (what it cost, not a score)
    "imagine_seconds": False,
    "simulator_seconds_per_policy": False,
}


def higher_is_better(metric: str) -> bool:
    """Whether a larger ``metric`` is better; a name without a declared direction is a ``KeyError`` naming it."""
    try:
        return HIGHER_IS_BETTER[metric]
    except KeyError:
        raise KeyError(f"metric {metric!r} has no declared direction (metrics.directions.HIGHER_IS_BETTER knows "
                       f"{', '.join(HIGHER_IS_BETTER)}); pass higher_is_better explicitly for a metric of your "
                       "own") from None
