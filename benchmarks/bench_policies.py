"""Success rate of every data policy per task, judged by the simulator (no rendering).

Writes ``benchmarks/results/policy_success.json``: for each task and policy spec, the share of ``--seeds``
episodes (seeds 0..N-1, the episode rules of ``harness.data.episode``) whose final frame has the simulator's
success flag, and the mean episode length.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from harness.config import load_profile
from harness.data.episode import record_episode
from harness.envs import make_env
from harness.policies import make_policy


def run_episode(env, policy, task, seed, hold):
    rec = record_episode(env, policy, task, seed, (), env.task_spec(task).max_steps, hold)
    return rec.success, rec.length


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "policy_success.json"))
    args = ap.parse_args()
    cfg = load_profile("quick").data
    specs = ("expert",) + cfg.failure_policies
    table, t0 = {}, time.perf_counter()
    with make_env("metaworld", resolution=16, views=("corner",)) as env:
        for task in cfg.tasks:
            table[task] = {}
            for spec in specs:
                runs = [run_episode(env, make_policy(spec, env), task, s, cfg.success_hold) for s in range(args.seeds)]
                table[task][spec] = {"success_rate": sum(s for s, _ in runs) / len(runs),
                                     "mean_length": sum(n for _, n in runs) / len(runs), "n": len(runs)}
            print(task, {k: v["success_rate"] for k, v in table[task].items()}, flush=True)
    out = {"benchmark": "policy success rates (simulator verdict at the final frame)", "seeds": args.seeds,
           "success_hold": cfg.success_hold, "seconds": round(time.perf_counter() - t0, 1),
           "date": time.strftime("%Y-%m-%d %H:%M:%S"), "tasks": table}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print("->", args.out)


if __name__ == "__main__":
    main()
