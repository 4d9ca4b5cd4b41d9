"""``final-frame``: how far an imagined rollout has drifted from the real episode by its last chunk.

Open loop on the ground-truth chunks of every (capped) test episode, D_succ and D_fail together, scored on the
third-person view: LPIPS and PSNR between the imagined and the real frame after the last chunk. It reuses the
built-in suites' requests and scoring helpers; its report table is ``my_suite.tables:final_frame_tables``.
"""

from __future__ import annotations

import numpy as np

import metrics
from harness.suites import Suite
from harness.suites.base import ground_truth_frames
from harness.suites.controllability import open_loop_requests
from harness.suites.scoring import base_record, mean_metric, values_of

FINAL_METRICS = ("lpips", "psnr")


class FinalFrameSuite(Suite):
    name = "final-frame"  # must equal the entry-point name
    report_tables = "my_suite.tables:final_frame_tables"

    def requests(self, ctx):
        return open_loop_requests(ctx)

    def score(self, ctx, requests, outputs, episodes):
        view, chunk = ctx.third_person_view, ctx.eval.chunk
        imagined = np.stack([o.frames[view][-1] for o in outputs])
        real = np.stack([ground_truth_frames(episodes[r.ref.episode_id], view, r.n_chunks, chunk)[-1]
                         for r in requests])
        values = {"lpips": metrics.lpips_distance(imagined, real, net=ctx.lpips), "psnr": metrics.psnr(imagined, real)}
        return [{**base_record(r, o), "final": {m: float(values[m][i]) for m in FINAL_METRICS}}
                for i, (r, o) in enumerate(zip(requests, outputs))]

    def aggregate(self, ctx, records, has_imagined_success):
        ev, labels = ctx.eval, {"frame": "final", "view": ctx.third_person_view}
        # directions come from the metrics package; a metric of your own passes higher_is_better=...
        return {f"{m}_final": mean_metric(m, values_of(records, ("final", m)), labels, ev.bootstrap_resamples,
                                          ev.seed)
                for m in FINAL_METRICS}
