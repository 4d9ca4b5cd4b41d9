"""Summarise run directories (``harness run`` outputs) into ``benchmarks/results/suites_<profile>.json``.

    .venv/bin/python benchmarks/summarise_runs.py RUN_DIR [RUN_DIR ...] [--seconds suite=S ...]

Keeps, per suite and model, every metric's value, interval and n, with the provenance of the run; wall times
of the runs (measured by the caller, e.g. with /usr/bin/time) can be attached with ``--seconds``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from harness.results import RunResult


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--seconds", nargs="*", default=[], metavar="SUITE=S")
    ap.add_argument("--name", help="output name (default suites_<profile>)")
    args = ap.parse_args()
    seconds = dict(s.split("=") for s in args.seconds)
    out, profile = {}, None
    for d in args.runs:
        r = RunResult.load(d)
        profile = r.profile
        out[r.suite] = {
            "wall_seconds": float(seconds[r.suite]) if r.suite in seconds else None,
            "platform": r.platform, "profile": r.profile, "metric_backbone": r.metric_backbone,
            "recipe_hash": r.dataset["recipe_hash"], "git_hash": r.git_hash, "created": r.created,
            "models": {k: {name: {"value": m.value, "ci_low": m.ci_low, "ci_high": m.ci_high, "n": m.n,
                                  "excluded": m.excluded} for name, m in mr.metrics.items()}
                       for k, mr in r.models.items()},
        }
    path = Path(__file__).parent / "results" / f"{args.name or 'suites_' + profile}.json"
    path.write_text(json.dumps(out, indent=1, allow_nan=True) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
