"""``sensitivity`` — does a world model follow its actions? A one-chunk black-box probe (not in the paper).

N test windows at the suite's Δ where the ground truth moves (motion RMS of o_t → o_{t+Δ} at or above the
ΔLPIPS threshold, third-person view), drawn with the suite's seed from D_succ and D_fail together. Each window
starts a session from the real frames at t (the oracle replays the episode's first t actions) and takes one
step under four conditions:

    own      the window's own chunk a[t:t+Δ]
    other    the chunk of another window (a derangement over windows, so none keeps its own)
    noop     the platform's no-op chunk: zero motion deltas, grippers held (``EnvBackend.noop_chunk``)
    inverse  the inverse of the own chunk (``EnvBackend.inverse_chunk``)

Every condition is scored against the real o_{t+Δ}: LPIPS and ΔLPIPS (reference frame o_t). The paired gaps
``action_gap`` (condition − own, per window) say how much a wrong chunk hurts — the oracle's gap is what
following actions is worth, copy-last's is exactly 0. ``action_response`` is the LPIPS between the model's
own-chunk and other-chunk predictions (and own vs no-op): 0 for a model that ignores its actions, whatever
the truth. ``effect_delta_lpips`` compares the change a model makes under a chunk *relative to its own no-op
prediction* with the real change o_t → o_{t+Δ} (ΔLPIPS's normalised differences, ``metrics.delta_lpips_between``):
a model whose frames pass through a lossy image tokenizer re-renders the whole static scene, which dominates
ΔLPIPS against the real o_t and hides its response to the actions; relative to its own no-op frame that
rendering cancels. One window's four sessions run in one batch (``RolloutRequest.group``) so that the response
and the effect are computed in ``score``.

Why one chunk: the open-loop suites compound errors over tens of steps, so a model that follows actions only
a little is lost in its own drift; one step from real frames isolates the action's effect, and costs minutes.
"""

from __future__ import annotations

import numpy as np

import metrics
from harness.envs import make_env
from harness.envs.recorded import check_invertible
from harness.suites.base import RolloutRequest, Suite, capped
from harness.suites.controllability import SUBSETS
from harness.suites.scoring import VIDEO_METRICS, base_record, mean_metric, score_videos, values_of, view_metric
from harness.suites.strips import pick_strips

CONDITIONS = ("own", "other", "noop", "inverse")
WRONG = CONDITIONS[1:]  # the conditions whose gap to "own" is reported
RESPONSE = ("other", "noop")  # the conditions whose prediction is compared with the own-chunk prediction
EFFECT = ("own", "other", "inverse")  # the conditions whose change is measured from the no-op prediction
STRIP_CONDITIONS = ("own", "other", "noop")


def window_id(episode_id: str, t: int) -> str:
    return f"{episode_id}@{t}"


def moving_windows(ctx) -> list[tuple[str, object, int]]:
    """``(subset, ref, t)`` of up to ``sensitivity_windows`` test windows whose ground truth moves, in a fixed
    order: candidates are the chunk boundaries t = 0, Δ, 2Δ, … of every (capped) D_succ and D_fail episode."""
    ev, view = ctx.eval, ctx.third_person_view
    d = ev.chunk
    candidates = []
    for subset, method in SUBSETS.items():
        for ref in capped(getattr(ctx.reader, method)(), ev.max_episodes):
            if ref.length < d:
                continue
            frames = ctx.reader.load_episode(ref, views=(view,)).frames[view]
            starts = np.arange(0, ref.length - d + 1, d)
            moving = [int(t) for t in starts
                      if metrics.motion_rms(frames[[t, t + d]])[0] >= metrics.MOTION_RMS_THRESHOLD]
            candidates += [(subset, ref, t) for t in moving]
    if len(candidates) <= ev.sensitivity_windows:
        return candidates
    rng = np.random.default_rng([ev.seed, 11])
    pick = np.sort(rng.choice(len(candidates), size=ev.sensitivity_windows, replace=False))
    return [candidates[i] for i in pick]


class SensitivitySuite(Suite):
    name = "sensitivity"
    paper_tables = ()  # a probe of this harness: none of the paper's tables has it
    report_tables = "reports.tables:sensitivity_tables"

    def requests(self, ctx):
        windows = moving_windows(ctx)
        if len(windows) < 2:
            return []  # no derangement of fewer than two windows: every entry stays NaN with n = 0
        d = ctx.eval.chunk
        own = []
        for subset, ref, t in windows:
            a = ctx.reader.load_episode(ref, views=()).actions
            own.append((a[t: t + d].astype(np.float32), a[t - 1] if t > 0 else a[0]))
        perm = metrics.derangement(len(windows), np.random.default_rng([ctx.eval.seed, 12]))
        out = []
        check_invertible(ctx.reader, f"suite {self.name} (its inverse condition inverts the chunks)")
        with make_env(ctx.env) as env:
            for i, (subset, ref, t) in enumerate(windows):
                chunk, previous = own[i]
                j = int(perm[i])
                chunks = {"own": chunk, "other": own[j][0], "noop": env.noop_chunk(d, previous),
                          "inverse": env.inverse_chunk(chunk).astype(np.float32)}
                wid = window_id(ref.episode_id, t)
                for cond in CONDITIONS:
                    labels = {"subset": subset, "condition": cond, "window": wid, "t": t}
                    if cond == "other":
                        labels["actions_from"] = window_id(windows[j][1].episode_id, windows[j][2])
                    out.append(RolloutRequest(key=f"{cond}/{wid}", ref=ref, chunks=chunks[cond][None], labels=labels,
                                              start=t, group=wid))
        return out

    def score(self, ctx, requests, outputs, episodes):
        v, d = ctx.third_person_view, ctx.eval.chunk
        gts = [episodes[r.ref.episode_id].frames[v][[r.start, r.start + d]] for r in requests]
        preds = [o.frames[v] for o in outputs]
        records = []
        for r, o, s in zip(requests, outputs, score_videos(ctx.lpips, preds, gts)):
            rec = base_record(r, o)
            rec["values"] = {v: s}
            records.append(rec)
        # the response: the own-chunk prediction against each other condition's, within a window's group
        by_window = {(r.labels["window"], r.labels["condition"]): i for i, r in enumerate(requests)}
        pairs = [(i, by_window[(r.labels["window"], c)], c) for i, r in enumerate(requests)
                 if r.labels["condition"] == "own" for c in RESPONSE if (r.labels["window"], c) in by_window]
        if pairs:
            dist = metrics.lpips_distance(np.stack([preds[i][1] for i, _, _ in pairs]),
                                          np.stack([preds[j][1] for _, j, _ in pairs]), net=ctx.lpips)
            for (i, _, c), x in zip(pairs, dist):
                records[i]["values"][v][f"response_{c}"] = float(x)
        # the action effect: each condition's change relative to the model's own no-op prediction, against the
        # real change o_t -> o_{t+Δ} (a tokenizer's rendering of the static scene cancels in the difference)
        effect = [(i, by_window[(r.labels["window"], "noop")]) for i, r in enumerate(requests)
                  if r.labels["condition"] in EFFECT and (r.labels["window"], "noop") in by_window]
        if effect:
            dist = metrics.delta_lpips_between(np.stack([preds[i][1] for i, _ in effect]),
                                               np.stack([preds[j][1] for _, j in effect]),
                                               np.stack([gts[i][1] for i, _ in effect]),
                                               np.stack([gts[i][0] for i, _ in effect]), net=ctx.lpips)
            for (i, _), x in zip(effect, dist):
                records[i]["values"][v]["effect_delta_lpips"] = float(x)
        return records

    def aggregate(self, ctx, records, has_imagined_success):
        v, ev = ctx.third_person_view, ctx.eval
        out = {}
        by_cond = {c: [r for r in records if r["condition"] == c] for c in CONDITIONS}
        for c in CONDITIONS:
            for metric in VIDEO_METRICS:
                out[f"{metric}_{c}"] = view_metric(metric, by_cond[c], v, {"condition": c, "view": v}, ev)
        own = {r["window"]: r for r in by_cond["own"]}

        def gap(c: str, metric: str):
            """The condition's value minus the own chunk's, paired per window (``action_gap``)."""
            paired = [(own[r["window"]], r) for r in by_cond[c] if r["window"] in own]
            a = values_of([p[0] for p in paired], ("values", v, metric))
            b = values_of([p[1] for p in paired], ("values", v, metric))
            return mean_metric("action_gap", b - a, {"condition": c, "of": metric, "view": v},
                               ev.bootstrap_resamples, ev.seed)

        for c in WRONG:
            for metric in ("lpips", "delta_lpips"):
                out[f"gap_{metric}_{c}"] = gap(c, metric)
        for c in EFFECT:
            out[f"effect_delta_lpips_{c}"] = view_metric("effect_delta_lpips", by_cond[c], v,
                                                         {"condition": c, "view": v}, ev)
            if c != "own":
                out[f"gap_effect_delta_lpips_{c}"] = gap(c, "effect_delta_lpips")
        for c in RESPONSE:
            out[f"response_{c}"] = mean_metric("action_response", values_of(by_cond["own"], ("values", v, f"response_{c}")),
                                               {"condition": c, "view": v}, ev.bootstrap_resamples, ev.seed)
        return out

    def strip_requests(self, requests, count):
        """Windows picked as the other suites pick episodes (D_succ and D_fail in turn, different tasks); each
        shows its own-, other- and no-op-chunk predictions."""
        own = [r for r in requests if r.labels["condition"] == "own"]
        picked = {r.group for r in own if r.key in set(pick_strips(own, count))}
        return [r.key for r in requests if r.group in picked and r.labels["condition"] in STRIP_CONDITIONS]

    def strip_ground_truth(self, ctx, request, episode):
        """The real o_t and o_{t+Δ} of the window."""
        return episode.frames[ctx.third_person_view][[request.start, request.start + ctx.eval.chunk]]
