"""A policy-eval run's statistics recomputed from its episode records, with the suite's own functions: for a run
that was stopped before its aggregation, a run directory that gained rows over several calls (its results.json
holds only the last call's models), or statistics added after the run.

    .venv/bin/python benchmarks/rank_from_records.py RUN_DIR [RUN_DIR ...] --json OUT.json [--models A,B]

Every row whose records cover every policy's episodes gets ``harness.suites.policy_eval.ranking_metrics`` (real
success is each record's ``success``, the simulator's run of that policy; r with its intervals, permutation p,
leave-one-run-out range, ρ, τ, MMRV under both conventions, under the model's own estimate and the common judge).
A row whose own verdict is the simulator's flag of its rollout (the oracle and the reference rows built on it:
``Capabilities.verdict_is_simulated``, as results.json records it; for a row results.json does not list, the
verdict only such rows record, ``own success output``) also gets ``judge_on_simulated_closed_loop``: the common judge
against each closed-loop rollout's truth, with the final progress of its false positives. Rows not finished are
listed with their episode count. Bootstrap resamples and seed are the run's (results.json), else 1000 and 0.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

from harness.policy_eval.runner import MODEL_VERDICT_JUDGE
from harness.suites.policy_eval import common_judge_labels, judge_on_simulated_closed_loop, ranking_metrics
from reports.policy_figures import read_records


def records_by_model(run_dir: Path) -> dict[str, list[dict]]:
    """model -> its records, as the report reads them (the last written of each; a torn last line left out)."""
    rows: dict[str, list[dict]] = defaultdict(list)
    for r in read_records(run_dir):
        if r.get("model"):
            rows[r["model"]].append(r)
    return rows


def verdict_is_simulated(model: str, records: list[dict], listed: dict) -> bool:
    """Whether the row's own verdict is the simulator's flag of its rollouts: its capabilities in results.json
    (older files, without the field: privileged and with a verdict, which only the oracle's rows were); for a row
    results.json does not list, the verdict its records name, which only such rows record."""
    caps = listed.get(model, {}).get("capabilities")
    if caps is not None:
        return bool(caps.get("verdict_is_simulated", caps.get("success") and caps.get("privileged")))
    return all(r.get("success_judge") == MODEL_VERDICT_JUDGE for r in records)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dirs", type=Path, nargs="+")
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--models", default="", help="only these rows (default: every row in the records)")
    args = ap.parse_args()
    only = {m for m in args.models.split(",") if m}
    from harness.runner import git_hash

    out: dict = {"script": "benchmarks/rank_from_records.py", "git_hash": git_hash(), "runs": {}}
    for run_dir in args.run_dirs:
        results = json.loads((run_dir / "results.json").read_text()) if (run_dir / "results.json").is_file() else {}
        resamples = int(results.get("config", {}).get("bootstrap_resamples", 1000))
        seed = int(results.get("seed", 0))
        listed = results.get("models", {})
        by_model = records_by_model(run_dir)
        # every (policy, episode) some row has: a row that lacks any of them is not finished
        keys = {r["key"] for recs in by_model.values() for r in recs}
        if not keys:
            raise SystemExit(f"{run_dir / 'episodes.jsonl'}: no model's records; nothing to rank")
        run = {"bootstrap_resamples": resamples, "seed": seed, "episodes": len(keys), "rows": {}}
        for model, records in sorted(by_model.items()):
            if only and model not in only:
                continue
            if {r["key"] for r in records} != keys:
                run["rows"][model] = {"finished": False, "episodes": len(records)}
                continue
            metrics = ranking_metrics(records, resamples, seed)
            simulated = verdict_is_simulated(model, records, listed)
            if simulated and (labels := common_judge_labels(records)) is not None:
                metrics.update(judge_on_simulated_closed_loop(records, labels, resamples, seed))
            # the per-policy rates as plain numbers (their intervals are the suite's to report), the rest in full
            rates = {k: m for k, m in metrics.items() if k.startswith(("real_success_", "imagined_success_"))}
            run["rows"][model] = {"finished": True, "verdict_is_simulated": simulated,
                                  "rates": {k: m.value for k, m in rates.items()},
                                  "metrics": {k: m.to_json() for k, m in metrics.items() if k not in rates}}
            line = f"{run_dir.name:<40} {model:<26} r {metrics['pearson_r'].value:+.3f} " \
                   f"p {metrics['permutation_p'].value:.3f}"
            if "judge_accuracy" in metrics:
                fp = metrics["final_progress_false_positive"]
                line += (f"  judge on its closed-loop frames: accuracy {metrics['judge_accuracy'].value:.3f} "
                         f"recall {metrics['judge_recall'].value:.3f} false positives {fp.n} "
                         f"(final progress {fp.value:.2f} vs {metrics['final_progress_true_negative'].value:.2f})")
            print(line)
        out["runs"][str(run_dir)] = run
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1) + "\n")
    print("->", args.json)


if __name__ == "__main__":
    main()
