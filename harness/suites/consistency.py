"""``consistency`` — Tables 2 and 5: round-trip LPIPS for H ∈ {5, 10, 15, 20}, averaged over views.

Sec. 4.2.2: take the first H ground-truth chunks of a test episode, then their inverses in reverse order
(``EnvBackend.inverse_chunk``: time reversed, translation negated, so the gripper command is mirrored in
time) — 2H chunks in all — and score ``d(o_0, ô_{2HΔ})``. The simulator executing the same 2H chunks is the
physical floor (objects do not always return); it is computed here once per rollout and cached, and it is
what the ``oracle`` row reproduces. ``round_trip_gap`` is the distance between the model's final frame and the
simulator's: 0 for the oracle, and the part of a model's round-trip error that is its own, not the physics'.
A model with a no-memory variant also runs it (Table 2's "w/o memory" row).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import metrics
from harness.envs import make_env
from harness.envs.recorded import check_invertible
from harness.rollout import imagine
from harness.suites.base import RolloutRequest, Suite, capped, ground_truth_chunks
from harness.suites.scoring import base_record, mean_metric, values_of
from harness.suites.strips import pick_strips

GROUND_TRUTH_DIR = "ground_truth/round_trip"
SIMULATOR = "oracle"  # the registered world model that is the simulator itself: the physical floor


def _simulates(ctx) -> bool:
    from harness.envs import env_backend_class

    return env_backend_class(ctx.env).simulates


def _number(x) -> float | None:
    """A record's value: None where there is none (JSON has no NaN; the aggregates drop None)."""
    return None if np.isnan(x) else float(x)


def _safe(key: str) -> str:
    return key.replace("/", "__")


class ConsistencySuite(Suite):
    name = "consistency"
    paper_tables = ("Table 2", "Table 5")
    report_tables = "reports.tables:consistency_tables"
    runs_no_memory_variant = True
    strips_need_simulator = True  # the strip beside the model's is the simulator's own round trip

    def views(self, dataset_views, third_person):
        return tuple(dataset_views)  # "averaged across all synchronized views" (Table 2 caption)

    def requests(self, ctx):
        chunk = ctx.eval.chunk
        test = ctx.reader.episodes(split="test")
        check_invertible(ctx.reader, f"suite {self.name} (its round trips invert the chunks)")
        with make_env(ctx.env) as env:
            out = []
            for H in ctx.eval.round_trip_horizons:
                eligible = [r for r in test if r.length // chunk >= H]
                for ref in capped(eligible, ctx.eval.round_trip_episodes):
                    fwd = ground_truth_chunks(ctx.reader.load_episode(ref, views=()), chunk)[:H]
                    back = np.stack([env.inverse_chunk(c) for c in fwd[::-1]])
                    out.append(RolloutRequest(key=f"h{H}/{ref.episode_id}", ref=ref,
                                              chunks=np.concatenate([fwd, back]).astype(np.float32),
                                              labels={"H": int(H)}))
        return out

    def _gt_path(self, ctx, key: str) -> Path:
        return ctx.run_dir / GROUND_TRUTH_DIR / f"{_safe(key)}.npz"

    def prepare(self, ctx, requests):
        """The physical floor: the simulator's frame after each request's 2H chunks (cached, resumable)."""
        from harness.models import ADAPTERS

        strips = set(self.strip_requests(requests, ctx.eval.rollout_strips))
        todo = [r for r in requests if not self._gt_path(ctx, r.key).exists()
                or (r.key in strips and not self._has_strip(ctx, r.key))]
        if not todo or not _simulates(ctx):  # recorded data: no physical floor, only the round trip itself
            return
        (ctx.run_dir / GROUND_TRUTH_DIR).mkdir(parents=True, exist_ok=True)
        sim = ADAPTERS.get(SIMULATOR)()  # the oracle adapter: the simulator replaying the same actions
        try:
            for batch, outputs, _ in imagine(sim, todo, ctx.reader, ctx.views, ctx.eval.chunk,
                                             ctx.eval.batch_size, ctx.env):
                for r, o in zip(batch, outputs):
                    path = self._gt_path(ctx, r.key)
                    tmp = path.with_suffix(".tmp.npz")
                    frames = {v: o.frames[v][-1] for v in ctx.views}
                    if r.key in strips:  # the whole physical round trip, for the report's strip
                        frames["strip"] = o.frames[ctx.third_person_view]
                    np.savez(tmp, **frames)
                    tmp.replace(path)
        finally:
            sim.close()

    def _has_strip(self, ctx, key: str) -> bool:
        with np.load(self._gt_path(ctx, key), allow_pickle=False) as z:
            return "strip" in z.files

    def strip_requests(self, requests, count):
        """The longest round trips (largest H) make the most telling strips (D_succ and D_fail in turn)."""
        longest = max((r.labels["H"] for r in requests), default=0)
        return pick_strips([r for r in requests if r.labels["H"] == longest], count)

    def strip_ground_truth(self, ctx, request, episode):
        """The simulator's own round trip (what the physics does with the same 2H chunks)."""
        with np.load(self._gt_path(ctx, request.key), allow_pickle=False) as z:
            return z["strip"]

    def score(self, ctx, requests, outputs, episodes):
        records = []
        firsts = {v: np.stack([o.frames[v][0] for o in outputs]) for v in ctx.views}
        lasts = {v: np.stack([o.frames[v][-1] for o in outputs]) for v in ctx.views}
        rt = {v: metrics.round_trip(firsts[v], lasts[v], net=ctx.lpips) for v in ctx.views}
        if _simulates(ctx):
            sims = []
            for r in requests:
                with np.load(self._gt_path(ctx, r.key), allow_pickle=False) as z:
                    sims.append({v: z[v] for v in ctx.views})
            gap = {v: metrics.lpips_distance(np.stack([s[v] for s in sims]), lasts[v], net=ctx.lpips)
                   for v in ctx.views}
            floor = {v: metrics.round_trip(firsts[v], np.stack([s[v] for s in sims]), net=ctx.lpips)
                     for v in ctx.views}
        else:  # recorded data: no simulator to say where the physics returns (NaN: no value, n = 0)
            gap = floor = {v: np.full(len(requests), np.nan) for v in ctx.views}
        for i, (r, o) in enumerate(zip(requests, outputs)):
            rec = base_record(r, o)
            rec["values"] = {v: {"round_trip": float(rt[v][i]), "round_trip_gap": _number(gap[v][i]),
                                 "physical_floor": _number(floor[v][i])} for v in ctx.views}
            records.append(rec)
        return records

    def aggregate(self, ctx, records, has_imagined_success):
        ev = ctx.eval
        out = {}
        for H in ev.round_trip_horizons:
            recs = [r for r in records if r["H"] == H]
            for metric in ("round_trip", "round_trip_gap"):
                per_view = np.stack([values_of(recs, ("values", v, metric)) for v in ctx.views]) \
                    if recs else np.zeros((1, 0))
                out[f"{metric}_h{H}"] = mean_metric(metric, per_view.mean(axis=0), {"H": int(H)},
                                                    ev.bootstrap_resamples, ev.seed)
        return out
