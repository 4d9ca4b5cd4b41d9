"""``shuffle`` — Table 6 and the action-corruption figure (App. B).

Aligned: the episode's own chunks. Shuffled: within the test set, episode i gets the chunks of episode π(i),
π a derangement (π(i) ≠ i), keeping its own first frame and instruction. Corruption sweep: each chunk is
swapped with probability p for a chunk of another episode. Every condition is scored against the episode's
*real* future, so a model that follows actions degrades when they are wrong and a model that ignores them
(``copy-last``) does not. For a model with a progress output the sweep also reports Pearson r and MMRV between
real and imagined per-policy success rates (the figure's right panel).
"""

from __future__ import annotations

import numpy as np

import metrics
from harness.suites.base import RolloutRequest, Suite
from harness.suites.controllability import open_loop_requests, score_open_loop
from harness.suites.scoring import VIDEO_METRICS, ranking_metrics, view_metric


def p_label(p: float) -> str:
    return f"p{p:.2f}"


class ShuffleSuite(Suite):
    name = "shuffle"
    paper_tables = ("Table 6", "Fig. action corruption")
    report_tables = "reports.tables:shuffle_tables"
    report_figures = (("reports.figures:write_corruption_figure",
                       "Action corruption tests: ΔLPIPS and Pearson r against the swap probability p "
                       "(paper Fig. ablate_action_corruption)"),)

    def requests(self, ctx):
        aligned = open_loop_requests(ctx)
        chunks = [r.chunks for r in aligned]
        out = [RolloutRequest(key=f"aligned/{r.ref.episode_id}", ref=r.ref, chunks=r.chunks,
                              labels={"subset": r.labels["subset"], "condition": "aligned", "p": 0.0})
               for r in aligned]
        if len(aligned) < 2:
            return out  # no derangement of fewer than two episodes: the shuffled metrics stay NaN, n = 0
        rng = np.random.default_rng([ctx.eval.seed, 6])
        perm = metrics.derangement(len(aligned), rng)
        for r, c, j in zip(aligned, metrics.shuffle_chunks(chunks, perm), perm):
            out.append(RolloutRequest(key=f"shuffled/{r.ref.episode_id}", ref=r.ref, chunks=c,
                                      labels={"subset": r.labels["subset"], "condition": "shuffled",
                                              "actions_from": aligned[int(j)].ref.episode_id}))
        for p in ctx.eval.corruption_p:
            if p == 0.0:
                continue  # p = 0 is the aligned condition itself; its records are reused
            rng = np.random.default_rng([ctx.eval.seed, int(round(p * 1000))])
            corrupted, _ = metrics.corrupt_chunks(chunks, p, rng)
            for r, c in zip(aligned, corrupted):
                swapped = int(np.any(np.abs(c - r.chunks) > 0, axis=(1, 2)).sum())
                out.append(RolloutRequest(key=f"{p_label(p)}/{r.ref.episode_id}", ref=r.ref, chunks=c,
                                          labels={"subset": r.labels["subset"], "condition": "corrupted",
                                                  "p": float(p), "chunks_swapped": swapped}))
        return out

    def score(self, ctx, requests, outputs, episodes):
        return score_open_loop(ctx, requests, outputs, episodes, (ctx.third_person_view,))

    def aggregate(self, ctx, records, has_imagined_success):
        v, ev = ctx.third_person_view, ctx.eval
        out = {}

        def add(key, metric, recs, labels):
            out[key] = view_metric(metric, recs, v, {**labels, "view": v}, ev)

        for cond in ("aligned", "shuffled"):
            recs = [r for r in records if r["condition"] == cond]
            for metric in VIDEO_METRICS:
                add(f"{metric}_{cond}", metric, recs, {"condition": cond})
        for p in ev.corruption_p:
            recs = [r for r in records if r.get("p") == float(p) and r["condition"] in ("aligned", "corrupted")]
            for metric in ("lpips", "delta_lpips"):
                add(f"{metric}_{p_label(p)}", metric, recs, {"p": float(p)})
            if has_imagined_success and recs:
                for name, mv in ranking_metrics(recs, {"p": float(p)}, ev.bootstrap_resamples, ev.seed).items():
                    out[f"{name}_{p_label(p)}"] = mv
        return out
