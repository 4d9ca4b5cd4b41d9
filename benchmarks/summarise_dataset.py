"""Summarise a generated dataset's manifest into ``benchmarks/results/dataset_<profile>.json``.

Usage: ``python benchmarks/summarise_dataset.py DIR [--profile quick] [--seconds S]`` — ``--seconds`` is the
wall time of the ``harness data generate`` call that made it (the manifest records its own generation time).
"""

import argparse
import json
from pathlib import Path

from harness.data.reader import DatasetReader

ap = argparse.ArgumentParser()
ap.add_argument("dir")
ap.add_argument("--profile", default="quick")
ap.add_argument("--seconds", type=float)
args = ap.parse_args()
m = DatasetReader(args.dir).manifest
out = {
    "profile": args.profile, "recipe_hash": m["recipe_hash"], "episodes": m["episodes"], "steps": m["steps"],
    "megabytes": round(m["bytes"] / 1e6, 1), "generation_seconds": m["generation_seconds_this_call"],
    "wall_seconds_of_the_command": args.seconds, "workers": m["config"]["workers"],
    "resolution": m["config"]["resolution"], "views": m["config"]["views"],
    "splits": {k: len(v) for k, v in m["splits"].items()},
    "test_success_D_succ": len(m["test_success"]), "test_failure_D_fail": len(m["test_failure"]),
    "versions": m["versions"], "success_rates": m["success_rates"],
}
path = Path(__file__).parent / "results" / f"dataset_{args.profile}.json"
path.write_text(json.dumps(out, indent=1))
print(json.dumps({k: v for k, v in out.items() if k not in ("success_rates", "versions")}), "->", path)
