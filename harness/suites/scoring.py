"""Scoring shared by the suites: per-rollout video metrics (batched through LPIPS) and their aggregates."""

from __future__ import annotations

import numpy as np

import metrics
from harness.judges import PROGRESS_TOKEN_JUDGE
from harness.results import IMAGINE_SECONDS, MetricValue

#: what ``score_videos`` gives per rollout and view, the metrics of the open-loop suites' aggregates
VIDEO_METRICS = ("lpips", "delta_lpips", "psnr", "ssim")


def score_videos(net, preds: list[np.ndarray], gts: list[np.ndarray]) -> list[dict]:
    """Per-rollout LPIPS, ΔLPIPS, PSNR and SSIM of one view.

    ``preds[i]``, ``gts[i]``: uint8 ``(K_i + 1, H, W, 3)`` — index 0 is o_0 in both (ô_0 = o_0), the rest are
    the frames at t = Δ, 2Δ, …. LPIPS/PSNR/SSIM average over the K_i predicted frames; ΔLPIPS (Sec. 4.2.1)
    over the steps whose ground truth moves, with the excluded steps counted.
    """
    pred_steps = [p[1:] for p in preds]
    gt_steps = [g[1:] for g in gts]
    lp = metrics.lpips_many(pred_steps, gt_steps, net=net)
    dl = metrics.delta_lpips_many(pred_steps, gts, net=net)
    out = []
    for i, (p, g) in enumerate(zip(pred_steps, gt_steps)):
        if len(p) == 0:
            out.append({"lpips": None, "delta_lpips": None, "delta_used": 0, "delta_excluded": 0,
                        "psnr": None, "ssim": None, "steps": 0})
            continue
        out.append({
            "lpips": _finite(np.mean(lp[i])),
            "delta_lpips": _finite(dl[i].value),
            "delta_used": int(dl[i].n_used),
            "delta_excluded": int(dl[i].n_excluded),
            "psnr": _finite(np.mean(metrics.psnr(p, g))),
            "ssim": _finite(np.mean(metrics.ssim(p, g))),
            "steps": int(len(p)),
        })
    return out


def _finite(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def values_of(records: list[dict], path: tuple[str, ...]) -> np.ndarray:
    """``record[path[0]][path[1]]...`` for every record, None → NaN (dropped by the aggregates, not counted)."""
    out = []
    for r in records:
        x = r
        for k in path:
            x = x.get(k) if isinstance(x, dict) else None
        out.append(np.nan if x is None else float(x))
    return np.asarray(out, dtype=np.float64)


def mean_metric(metric: str, values: np.ndarray, labels: dict, resamples: int, seed: int,
                excluded: int = 0, higher_is_better: bool | None = None) -> MetricValue:
    """Mean over items with a bootstrap 95% interval and n; NaN with n = 0 when empty (never 0).

    ``higher_is_better``: the metric's direction, by default the metrics package's (``metrics.directions``);
    a suite of its own with a metric of its own passes it.
    """
    agg = metrics.bootstrap_ci(values, n_resamples=resamples, seed=seed)
    hib = metrics.higher_is_better(metric) if higher_is_better is None else bool(higher_is_better)
    return MetricValue(metric=metric, value=agg.value, ci_low=agg.ci_low, ci_high=agg.ci_high, n=agg.n,
                       higher_is_better=hib, labels=labels, excluded=int(excluded))


def view_metric(metric: str, records: list[dict], view: str, labels: dict, ev) -> MetricValue:
    """Mean of ``record["values"][view][metric]`` over ``records``; ΔLPIPS also counts its excluded steps."""
    excluded = int(values_of(records, ("values", view, "delta_excluded")).sum()) \
        if metric == "delta_lpips" and records else 0
    return mean_metric(metric, values_of(records, ("values", view, metric)), labels, ev.bootstrap_resamples,
                       ev.seed, excluded)


def ranking_metrics(records: list[dict], label: dict, resamples: int, seed: int) -> dict[str, MetricValue]:
    """Pearson r and MMRV between real and imagined success rates over policies (Sec. 4.2.3, docs/metrics.md).

    Real rate of a policy: the share of its rollouts the simulator judged successful at their last imagined step
    (``real_success_at_end``); imagined: the share whose
    ``imagined_success`` is true (predicted progress 1.0 at the final step, or the success judge's verdict).
    Intervals resample policies.
    """
    policies = sorted({r["policy"] for r in records})
    real = np.array([np.mean([real_success_at_end(r) for r in records if r["policy"] == p]) for p in policies])
    imagined = np.array([np.mean([bool(r["imagined_success"]) for r in records if r["policy"] == p])
                         for p in policies])
    out = {}
    for name, fn in (("pearson_r", metrics.pearson_r), ("mmrv", metrics.mmrv)):
        value = fn(real, imagined) if len(policies) else float("nan")
        agg = metrics.bootstrap_paired(fn, real, imagined, n_resamples=resamples, seed=seed)
        out[name] = MetricValue(metric=name, value=float(value), ci_low=agg.ci_low, ci_high=agg.ci_high,
                                n=len(policies), higher_is_better=metrics.higher_is_better(name), labels=dict(label))
    return out


def real_success_at_end(record: dict) -> bool:
    """The simulator's success flag at a rollout's last imagined step (``score_open_loop`` records it), which an
    imagined verdict is compared with; the episode's own final flag for records from before it was kept."""
    return bool(record.get("real_success_at_end", record["success"]))


def base_record(req, output) -> dict:
    """The fields every rollout record has (episodes.jsonl)."""
    ref = req.ref
    progress = output.progress
    rec = {"key": req.key, "episode_id": ref.episode_id, "task": ref.task, "policy": ref.policy,
           "seed": ref.seed, "success": bool(ref.success), "n_chunks": req.n_chunks, **req.labels}
    if progress is not None and len(progress):
        rec["final_progress"] = float(progress[-1])
        # Sec. 4.2.3: an imagined rollout succeeds when the predicted progress at the final step is 1.0
        rec["imagined_success"] = bool(np.isclose(progress[-1], 1.0))
        rec["success_judge"] = PROGRESS_TOKEN_JUDGE
    return rec


def imagine_seconds(records: list[dict]) -> MetricValue:
    """Seconds a row's rollouts took to imagine, summed over its records (each its share of its batch's time on
    the worker; with several workers the wall time is about this over their number). ``n``: the records that
    carry a time; ``labels["rollouts"]``: all of them (a run resumed from records written before times were
    kept has fewer timed ones, and the sum covers those only)."""
    timed = [float(r["seconds"]) for r in records if "seconds" in r]
    total = float(sum(timed)) if timed else float("nan")
    return MetricValue(IMAGINE_SECONDS, total, total, total, len(timed), False, {"rollouts": len(records)})
