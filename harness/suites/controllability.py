"""``controllability`` — Table 1: LPIPS and ΔLPIPS on D_succ (Expert) and D_fail (Failure).

Sec. 4.2.1: open-loop imagined rollouts from the real o_0 on the ground-truth action chunks of every test
episode, scored on the shared third-person view. ΔLPIPS compares normalised frame differences, so a model
that ignores actions (``copy-last``) cannot score well by copying a static scene, and the Failure column tests
whether a model follows actions it rarely saw succeed.
"""

from __future__ import annotations

import numpy as np

import metrics
from harness.suites.base import RolloutRequest, Suite, SuiteContext, capped, ground_truth_chunks, ground_truth_frames
from harness.suites.scoring import (VIDEO_METRICS, base_record, mean_metric, real_success_at_end, score_videos,
                                    values_of, view_metric)

SUBSETS = {"expert": "test_success", "failure": "test_failure"}  # D_succ, D_fail by the simulator's verdict


def open_loop_requests(ctx: SuiteContext, subsets=SUBSETS) -> list[RolloutRequest]:
    """Ground-truth chunks of every (capped) test episode of each subset."""
    out = []
    for subset, method in subsets.items():
        for ref in capped(getattr(ctx.reader, method)(), ctx.eval.max_episodes):
            ep = ctx.reader.load_episode(ref, views=())
            chunks = ground_truth_chunks(ep, ctx.eval.chunk)
            if len(chunks):
                out.append(RolloutRequest(key=f"{subset}/{ref.episode_id}", ref=ref, chunks=chunks,
                                          labels={"subset": subset}))
    return out


def score_open_loop(ctx, requests, outputs, episodes, views) -> list[dict]:
    """Records with per-view video metrics against the episode's own ground truth; for a model with a progress
    output also ``progress_exact``, the share of its steps whose progress equals the simulator's label at
    t = kΔ (on the progress token's 0.1 grid)."""
    records = [base_record(r, o) for r, o in zip(requests, outputs)]
    for rec, r, o in zip(records, requests, outputs):
        rec["values"] = {}
        # what an imagined verdict is compared with: the simulator's flag at the rollout's last step, t = start + KΔ.
        # An episode whose length is no multiple of Δ ends later than its last whole chunk, and its final flag
        # can differ (two quick test episodes succeed at the last chunk boundary and fail a step later).
        flags = episodes[r.ref.episode_id].sim_success
        rec["real_success_at_end"] = bool(flags[min(r.start + ctx.eval.chunk * r.n_chunks, len(flags) - 1)])
        if o.progress is not None and len(o.progress):
            label = episodes[r.ref.episode_id].progress
            steps = np.minimum(r.start + ctx.eval.chunk * np.arange(1, len(o.progress) + 1), len(label) - 1)
            rec["progress_exact"] = metrics.progress_exact_match(o.progress, label[steps])
    for v in views:
        gts = [ground_truth_frames(episodes[r.ref.episode_id], v, r.n_chunks, ctx.eval.chunk) for r in requests]
        scored = score_videos(ctx.lpips, [o.frames[v] for o in outputs], gts)
        for rec, s in zip(records, scored):
            rec["values"][v] = s
    return records


class ControllabilitySuite(Suite):
    name = "controllability"
    paper_tables = ("Table 1",)
    report_tables = "reports.tables:controllability_tables"
    # success accuracy for every model: the progress token's, else the success judge's on the final frame
    uses_imagined_success = True

    def requests(self, ctx):
        return open_loop_requests(ctx)

    def score(self, ctx, requests, outputs, episodes):
        return score_open_loop(ctx, requests, outputs, episodes, (ctx.third_person_view,))

    def aggregate(self, ctx, records, has_imagined_success):
        v, ev = ctx.third_person_view, ctx.eval
        # the progress token against the simulator's labels (Sec. 3.3): only a model with a progress output has it
        has_progress = any("progress_exact" in r for r in records)
        out = {}
        for subset in SUBSETS:
            recs = [r for r in records if r["subset"] == subset]
            labels = {"subset": subset, "view": v}
            for metric in VIDEO_METRICS:
                out[f"{metric}_{subset}"] = view_metric(metric, recs, v, labels, ev)
            if has_progress:
                out[f"progress_exact_{subset}"] = mean_metric("progress_exact", values_of(recs, ("progress_exact",)),
                                                              {"subset": subset}, ev.bootstrap_resamples, ev.seed)
            if has_imagined_success:  # by the progress token or the success judge, per subset
                hit = np.array([float(r["imagined_success"] == real_success_at_end(r)) if "imagined_success" in r
                                else np.nan
                                for r in recs])
                out[f"success_accuracy_{subset}"] = mean_metric("success_accuracy", hit, {"subset": subset},
                                                                ev.bootstrap_resamples, ev.seed)
        return out
