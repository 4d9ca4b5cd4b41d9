"""Which rollouts the report shows as strips and videos (``Suite.strip_requests``).

A strip set of the first requests in order is the first episodes by id: one task, all expert (D_succ). What a
reader needs to see is whether a model follows actions that succeed *and* actions that fail, so the picks take
turns between D_succ and D_fail (by the simulator's verdict on the episode, as Table 1's subsets) and prefer a
task not shown yet, so two subsets are never the same scene. Every model gets the same picks.
"""

from __future__ import annotations

VERDICTS = ("D_succ", "D_fail")  # the order the picks take turns in
VERDICT_TEXT = {"D_succ": "D_succ (simulator: success)", "D_fail": "D_fail (simulator: failure)"}


def verdict(ref) -> str:
    """``"D_succ"`` or ``"D_fail"``: the simulator's verdict on the episode (``EpisodeRef.success``)."""
    return "D_succ" if ref.success else "D_fail"


def pick_strips(requests: list, count: int) -> list[str]:
    """Keys of at least ``count`` requests (0: none), one episode each, alternating D_succ / D_fail.

    At least one of each verdict the requests hold is picked even when ``count`` is smaller (a single strip
    would show one subset only). Each pick is the first request in order of its verdict whose task that verdict
    has not shown yet, preferring the tasks shown least, so the result is fixed by the request order.
    """
    if count <= 0:
        return []
    by_verdict: dict[str, list] = {v: [] for v in VERDICTS}
    seen: set[str] = set()
    for r in requests:  # one request per episode: the first (shuffle: aligned before shuffled and corrupted)
        if r.ref.episode_id not in seen:
            seen.add(r.ref.episode_id)
            by_verdict[verdict(r.ref)].append(r)
    present = [v for v in VERDICTS if by_verdict[v]]
    picks: list = []
    shown: dict[str, int] = {}  # task -> strips showing it
    shown_as: dict[str, set[str]] = {v: set() for v in VERDICTS}  # verdict -> its tasks shown
    turn = 0
    while len(picks) < max(count, len(present)) and any(by_verdict[v] for v in present):
        v = present[turn % len(present)]
        turn += 1
        pool = by_verdict[v]
        if not pool:
            continue
        # a task new to this verdict, then the least shown task, then the request order (min keeps the first)
        r = min(pool, key=lambda r: (r.ref.task in shown_as[v], shown.get(r.ref.task, 0)))
        pool.remove(r)
        picks.append(r)
        shown[r.ref.task] = shown.get(r.ref.task, 0) + 1
        shown_as[v].add(r.ref.task)
    return [r.key for r in picks]
