"""Where the success judges fail on the learned policies' real final frames: the distance they would have to read.

    .venv/bin/python benchmarks/judge_on_policy_finals.py --judge KEY=VALUE ... [--against KEY=VALUE ...] [--out NAME]

The policies' real episodes (the policy-evaluation cache: actions and final third-person frame per episode) are
replayed in the simulator to their final state, where the task's goal distance d and radius r give the truth of
the success predicate. Both judges read the kept final frame: the quick profile's with the ``--against`` changes
(``quick``; default ``policy_episodes=0``, the classifier of the dataset's frames alone) and with the ``--judge``
changes (``this``; ``benchmarks/judge_variants.py``), each recorded with its whole config; where that one is a predicate judge (``[judge] target = "goal-distance"``), its
log(d / r) reading is compared with the true one. Per task: real success, each judge's success calls and accuracy, the share of
near misses (r < d <= 2r) and the predicate judge's error in log(d / r). Writes benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from harness.data.reader import DatasetReader
from harness.envs import make_env
from harness.judges.classifier import LOG_RATIO_CLIP, ensure_success_judge
from harness.paths import default_cache
from harness.runner import ensure_dataset, third_person_view

from judge_variants import quick_with_judge

RESULTS = Path(__file__).resolve().parent / "results"
EPISODE = re.compile(r"(?P<task>.+)__seed-(?P<seed>\d+)\.npz")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--judge", action="append", default=[], metavar="KEY=VALUE", help="a [judge] key of 'this' judge")
    ap.add_argument("--against", action="append", default=None, metavar="KEY=VALUE",
                    help="a [judge] key of the judge compared with (default: policy_episodes=0)")
    ap.add_argument("--out", default="judge_on_policy_finals_quick")
    args = ap.parse_args()
    against = ["policy_episodes=0"] if args.against is None else args.against
    quick_profile = quick_with_judge(against)
    this_profile = quick_with_judge(args.judge)
    reader = DatasetReader(ensure_dataset(quick_profile, None, None, False, print))
    view = third_person_view(reader)
    judges = {"quick": ensure_success_judge(quick_profile, reader, view, show_progress=False),
              "this": ensure_success_judge(this_profile, reader, view, show_progress=False)}
    root = default_cache() / "policy-real" / reader.recipe_hash
    instruction = {ref.task: reader.load_episode(ref, views=()).instruction for ref in reader.episodes(split="test")}
    rows = []
    with make_env(reader.config["env"], resolution=reader.resolution, views=(view,)) as env:
        for store in sorted(p for p in root.iterdir() if p.is_dir()):
            for path in sorted(store.glob("*.npz")):
                m = EPISODE.fullmatch(path.name)
                if m is None:
                    continue
                task, seed = m["task"], int(m["seed"])
                with np.load(path) as z:
                    actions, final = z["actions"].reshape(-1, z["actions"].shape[-1]), z["final_frame"]
                step = env.reset(task, seed)
                for a in actions:
                    step = env.step(a)
                rendered = env.render((view,))[view]
                d, r = env.goal_distances(task, seed, env_state_after(env, task, seed, actions)[None])
                rows.append({"policy": store.name.rsplit("-", 1)[0], "task": task, "seed": seed,
                             "success": bool(step.success), "d_over_r": float(d[0] / r),
                             "frame_matches": bool(np.array_equal(rendered, final)), "final": final})
    frames = {view: np.stack([r.pop("final") for r in rows])}
    instr = [instruction[r["task"]] for r in rows]
    for name, judge in judges.items():
        p = judge.success_probability(frames, instr)
        for r, q in zip(rows, p):
            r[f"{name}_success"] = bool(q >= 0.5)
    predicate = judges["this"].target != "success"
    read = judges["this"].network_outputs(frames[view], instr) if predicate else np.full(len(rows), np.nan)
    for r, y in zip(rows, read):
        r["predicate_log_ratio"] = float(y)
        r["true_log_ratio"] = float(np.clip(np.log(max(r["d_over_r"], np.exp(-LOG_RATIO_CLIP))), -LOG_RATIO_CLIP,
                                            LOG_RATIO_CLIP))
    by_task = defaultdict(list)
    for r in rows:
        by_task[r["task"]].append(r)
    by_task["all"] = rows

    def stats(rs: list[dict]) -> dict:
        y = np.array([r["success"] for r in rs])
        near = np.array([1.0 < r["d_over_r"] <= 2.0 for r in rs])
        err = np.array([r["predicate_log_ratio"] - r["true_log_ratio"] for r in rs])
        out = {"episodes": len(rs), "real_success": float(y.mean()), "near_miss_share": float(near.mean()),
               "frames_match_replay": float(np.mean([r["frame_matches"] for r in rs])),
               "predicate_log_ratio_error_mean": float(err.mean()),
               "predicate_log_ratio_error_abs_median": float(np.median(np.abs(err)))}
        for name in judges:
            said = np.array([r[f"{name}_success"] for r in rs])
            out[name] = {"called_success": float(said.mean()), "accuracy": float((said == y).mean()),
                         "false_positives_on_near_misses": int(np.sum(said & ~y & near)),
                         "false_positives": int(np.sum(said & ~y)), "false_negatives": int(np.sum(~said & y))}
        return out

    profiles = {"quick": quick_profile, "this": this_profile}
    doc = {"judges": {k: {**j.identity(), "judge_overrides": args.judge if k == "this" else against,
                          "judge_config": profiles[k].judge.to_json()} for k, j in judges.items()}, "dataset": reader.recipe_hash,
           "per_task": {t: stats(rs) for t, rs in sorted(by_task.items())}}
    (RESULTS / f"{args.out}.json").write_text(json.dumps(doc, indent=1) + "\n")
    for t, s in doc["per_task"].items():
        print(f"{t:26s} real {s['real_success']:.2f} near {s['near_miss_share']:.2f} | quick "
              f"{s['quick']['called_success']:.2f} acc {s['quick']['accuracy']:.2f} | this "
              f"{s['this']['called_success']:.2f} acc {s['this']['accuracy']:.2f}, log-ratio error "
              f"{s['predicate_log_ratio_error_mean']:+.2f} (|median| {s['predicate_log_ratio_error_abs_median']:.2f})"
              f" | frames match {s['frames_match_replay']:.2f}")


def env_state_after(env, task: str, seed: int, actions: np.ndarray) -> np.ndarray:
    """The integration state after ``actions`` from the reset of ``(task, seed)`` (the environment is left there)."""
    env.reset(task, seed)
    for a in actions:
        env.step(a)
    return env.get_state().physics


if __name__ == "__main__":
    main()
