"""A judge-imagined run as one Markdown table and a compact JSON, for a results folder.

    .venv/bin/python benchmarks/summarise_judge_imagined.py RUN_DIR --json benchmarks/results/NAME.json

Per model, on the test split: the judge's accuracy before and after Platt calibration (fitted on the train split's
imagined rollouts), precision, recall and specificity of the raw judge, and the test split's success rate as the
simulator says, as the raw judge says, as the calibrated judge says and corrected by Rogan–Gladen (sensitivity and
specificity from the train split). Values are read from ``results.json`` as the suite wrote them.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def _v(metrics: dict, key: str, digits: int = 2) -> str:
    mv = metrics.get(key)
    v = None if mv is None else mv.get("value")
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def table(results: dict) -> list[str]:
    rows = ["| row | test rollouts | accuracy raw → Platt-calibrated | precision | recall | specificity | "
            "test success: simulator / judge / calibrated / Rogan–Gladen |",
            "|---|---:|---|---:|---:|---:|---|"]
    for name, model in results["models"].items():
        m = model["metrics"]
        n = (m.get("judge_accuracy_test_none") or {}).get("n", 0)
        rows.append(
            f"| {name} | {n} | {_v(m, 'judge_accuracy_test_none')} → {_v(m, 'judge_accuracy_test_platt')} | "
            f"{_v(m, 'judge_precision_test_none')} | {_v(m, 'judge_recall_test_none')} | "
            f"{_v(m, 'judge_specificity_test_none')} | {_v(m, 'success_rate_test_simulator')} / "
            f"{_v(m, 'success_rate_test_judge')} / {_v(m, 'success_rate_test_judge, calibrated')} / "
            f"{_v(m, 'success_rate_test_rogan-gladen')} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--json", help="also write the per-model entries here")
    args = ap.parse_args()
    results = json.loads((Path(args.run) / "results.json").read_text())
    print("\n".join(table(results)))
    if args.json:
        doc = {"run": str(args.run), "git_hash": results.get("git_hash"), "profile": results.get("profile"),
               "config": results.get("config"), "metric_backbone": results.get("metric_backbone"),
               "rows": {name: {k: v for k, v in model["metrics"].items()
                               if k.startswith(("judge_", "success_rate_"))}
                        for name, model in results["models"].items()}}
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
