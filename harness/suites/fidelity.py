"""``fidelity`` — Table 4: LPIPS and ΔLPIPS per view.

The paper's Table 4 reports every synchronised view of each platform (third-person and wrist on LIBERO).
Here: open-loop rollouts on the ground-truth chunks of all (capped) test episodes, D_succ and D_fail together,
scored on every view the dataset has (a model must predict them all).
"""

from __future__ import annotations

from harness.suites.base import Suite
from harness.suites.controllability import open_loop_requests, score_open_loop
from harness.suites.scoring import VIDEO_METRICS, view_metric


class FidelitySuite(Suite):
    name = "fidelity"
    paper_tables = ("Table 4",)
    report_tables = "reports.tables:fidelity_tables"
    platform_tables = "reports.tables:fidelity_tables_over"  # Table 4: one row group per platform

    def views(self, dataset_views, third_person):
        return tuple(dataset_views)

    def requests(self, ctx):
        return open_loop_requests(ctx)

    def score(self, ctx, requests, outputs, episodes):
        return score_open_loop(ctx, requests, outputs, episodes, ctx.views)

    def aggregate(self, ctx, records, has_imagined_success):
        ev = ctx.eval
        out = {}
        for v in ctx.views:
            for metric in VIDEO_METRICS:
                out[f"{metric}_{v}"] = view_metric(metric, records, v, {"view": v}, ev)
        return out
