"""Progress labels on expert episodes: share of steps where a label falls back, milestone order, coverage.

Writes ``benchmarks/results/progress_labels.json`` (seeds 0..N-1 per task, no rendering).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from harness.data.episode import record_episode
from harness.envs import make_env
from harness.policies import make_policy


def labels_of(env, task, seed, hold=10):
    rec = record_episode(env, make_policy("expert", env), task, seed, (), env.task_spec(task).max_steps, hold)
    return rec.progress, rec.sim_success


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "progress_labels.json"))
    args = ap.parse_args()
    rows = {}
    with make_env("metaworld", resolution=16, views=("corner",)) as env:
        for task in env.task_names():
            falls = steps = in_order = exact = 0
            visited = {}
            for seed in range(args.seeds):
                labels, flags = labels_of(env, task, seed)
                falls += int(np.sum(np.diff(labels) < 0))
                steps += len(labels) - 1
                first = [float(v) for k, v in enumerate(labels) if v not in labels[:k]]
                in_order += first == sorted(first)
                exact += bool(np.array_equal(labels == 1.0, flags))
                for v in first:
                    visited[v] = visited.get(v, 0) + 1
            rows[task] = {"fallback_share": round(falls / steps, 4), "episodes_in_order": in_order,
                          "label_1_iff_success": exact, "episodes": args.seeds,
                          "milestone_visits": {f"{k:.1f}": v for k, v in sorted(visited.items())}}
            print(task, rows[task], flush=True)
    out = {"benchmark": "progress labels on expert episodes", "date": time.strftime("%Y-%m-%d %H:%M:%S"),
           "tasks": rows, "max_fallback_share": max(r["fallback_share"] for r in rows.values())}
    Path(args.out).write_text(json.dumps(out, indent=1))
    print("->", args.out)


if __name__ == "__main__":
    main()
