"""The rankings of a finished policy-eval run under another common judge, from the final frames it kept.

    .venv/bin/python benchmarks/rejudge_policy_eval.py RUN_DIR --judge KEY=VALUE ... --out NAME

A policy-eval run keeps every imagined rollout's final third-person frame (``imagined/<model>/<policy>/...npz``),
so a second judge can be compared with the run's own common judge without imagining anything again. The judge
is the quick profile's with the ``--judge`` changes (``benchmarks/judge_variants.py``; trained on first use);
each record's ``common_judge_*`` fields are replaced by its verdicts and the ranking entries are computed by the
suite's own ``ranking_metrics``, for the run's judge and for this one. Writes
``benchmarks/results/NAME.json``: per model, both judges' r (Fisher-z interval), permutation p, Spearman ρ,
Kendall τ, MMRV (both conventions), leave-one-run-out range and per-policy imagined rates.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from collections import defaultdict
from pathlib import Path

import numpy as np

from harness.data.reader import DatasetReader
from harness.judges.classifier import ensure_success_judge
from harness.policy_eval.runner import imagined_dir, read_episode_npz
from harness.runner import EPISODES, EpisodeLog, ensure_dataset, third_person_view
from harness.suites.policy_eval import COMMON_JUDGE, policy_order, ranking_metrics

from judge_variants import quick_with_judge

RESULTS = Path(__file__).resolve().parent / "results"
SHOWN = ("pearson_r", "pearson_r_fisher_z", "permutation_p", "spearman_rho", "kendall_tau", "mmrv", "mmrv_sign",
         "pearson_r_leave_one_run_out")


def summary(entries: dict, policies: list[str]) -> dict:
    suffix = f"@{COMMON_JUDGE}"
    out = {}
    for name in SHOWN:
        m = entries.get(name + suffix)
        if m is not None:
            out[name] = {"value": m.value, "low": m.ci_low, "high": m.ci_high, "n": m.n}
    out["imagined_success"] = {p: entries[f"imagined_success_{p}{suffix}"].value for p in policies}
    out["real_success"] = {p: entries[f"real_success_{p}"].value for p in policies}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--judge", action="append", default=[], metavar="KEY=VALUE", help="a [judge] key of the judge")
    ap.add_argument("--out", required=True, help="results file stem under benchmarks/results/")
    args = ap.parse_args()

    prof = quick_with_judge(args.judge)
    reader = DatasetReader(ensure_dataset(prof, None, None, False, print))
    view = third_person_view(reader)
    judge = ensure_success_judge(prof, reader, view, show_progress=False)
    records = EpisodeLog(args.run_dir / EPISODES).records
    by_model: dict[str, list[dict]] = defaultdict(list)
    for r in records:
        by_model[r["model"]].append(r)
    doc = {"run_dir": str(args.run_dir), "judge": judge.identity(), "judge_overrides": args.judge,
           "run_judge": next((r["common_judge"] for r in records if "common_judge" in r), None),
           "git_hash": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip(),
           "models": {}}
    for model, mine in sorted(by_model.items()):
        frames = np.stack([read_episode_npz(imagined_dir(args.run_dir, model, r["policy"]), r["episode"])["final_frame"]
                           for r in mine])
        p = judge.success_probability({view: frames}, [r["instruction"] for r in mine])
        again = [{**r, "common_judge": judge.name, "common_judge_probability": float(q),
                  "common_judge_success": bool(q >= 0.5)} for r, q in zip(mine, p)]
        policies = policy_order(mine)
        real = np.array([bool(r["success"]) for r in mine])
        doc["models"][model] = {
            "episodes": len(mine),
            "run_judge": summary(ranking_metrics(mine, 1000, 0), policies),
            "this_judge": summary(ranking_metrics(again, 1000, 0), policies),
            "this_judge_called_success": float(np.mean(p >= 0.5)),
            "run_judge_called_success": float(np.mean([r["common_judge_success"] for r in mine])),
            "real_success": float(real.mean()),
        }
        row = doc["models"][model]
        print(f"{model:28s} r run judge {row['run_judge']['pearson_r']['value']:+.3f}  "
              f"this judge {row['this_judge']['pearson_r']['value']:+.3f} "
              f"(p {row['this_judge']['permutation_p']['value']:.3f}); called success "
              f"{row['run_judge_called_success']:.2f} -> {row['this_judge_called_success']:.2f} (real {row['real_success']:.2f})")
    dest = RESULTS / f"{args.out}.json"
    dest.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {dest}")


if __name__ == "__main__":
    main()
