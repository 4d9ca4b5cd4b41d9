"""Wall time of training the profile's learned policy family with ``[policies] workers = N``, and whether the
policies equal, bitwise, those already trained in the cache (the reference: its worker count is recorded beside,
1 where its training predates the key).

The family trains into a temporary folder, with the cached recording of the extra demonstrations copied in when
there is one (``recorded_demonstrations`` says whether the time includes recording them); each family's own
``train_seconds`` is kept beside the wall time, and beside the ``train_seconds`` the reference training recorded
(summed over its calls when it was resumed). Writes ``benchmarks/results/policy_training_<profile>.json``.

    .venv/bin/python benchmarks/bench_policy_training.py --profile quick --workers 2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from safetensors.numpy import load_file

    from harness.config import load_profile
    from harness.data.reader import DatasetReader
    from harness.paths import default_dataset_dir
    from harness.policies.learned import WEIGHTS, policy_root
    from harness.policies.training import SUMMARY, TRAIN_DIR, families, train_policies

    prof = load_profile(args.profile)
    prof = dataclasses.replace(prof, policies=dataclasses.replace(prof.policies, workers=args.workers))
    reader = DatasetReader(default_dataset_dir(prof.data))
    reference = policy_root(prof.name, reader.recipe_hash)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        copied = list(reference.glob(f"{TRAIN_DIR}/demonstrations-*.npz"))
        for rec in copied:
            (root / TRAIN_DIR).mkdir(parents=True, exist_ok=True)
            shutil.copy(rec, root / TRAIN_DIR / rec.name)
        load_before, t0 = os.getloadavg()[0], time.perf_counter()
        summary = train_policies(prof, reader, show_progress=False, root=root)
        wall = time.perf_counter() - t0
        rows = {}
        for fam in families(prof.policies):
            ref_summary = reference / TRAIN_DIR / fam.name / SUMMARY
            ref = json.loads(ref_summary.read_text()) if ref_summary.is_file() else None
            equal = None  # no reference
            if ref is not None:
                equal = ref["policies"] == summary[fam.name]["policies"] and all(
                    _same(load_file(reference / p / f"{WEIGHTS}.safetensors"),
                          load_file(root / p / f"{WEIGHTS}.safetensors")) for p in summary[fam.name]["policies"])
            config = reference / TRAIN_DIR / fam.name / "train_config.json"
            rows[fam.name] = {"policies": summary[fam.name]["policies"],
                              "updates": summary[fam.name]["updates"],
                              "stopped_by": summary[fam.name]["stopped_by"],
                              "train_seconds": summary[fam.name]["train_seconds"],
                              "reference_updates": ref["updates"] if ref else None,
                              "reference_stopped_by": ref["stopped_by"] if ref else None,
                              "reference_train_seconds": ref["train_seconds"] if ref else None,
                              "reference_workers": (json.loads(config.read_text()).get("workers", 1)
                                                    if config.is_file() else None),
                              "bitwise_equal_to_reference": equal}
    doc = {"benchmark": "learned policy family training, wall time with [policies] workers",
           "profile": prof.name, "workers": args.workers, "threads_each": prof.policies.threads,
           "wall_seconds": round(wall, 1), "recorded_demonstrations": not copied,
           "sum_of_family_seconds": round(sum(r["train_seconds"] for r in rows.values()), 1),
           "reference_sum_of_family_seconds": (round(sum(r["reference_train_seconds"] for r in rows.values()), 1)
                                               if all(r["reference_train_seconds"] for r in rows.values()) else None),
           "reference": str(reference), "families": rows,
           "host": socket.gethostname(), "cpus": os.cpu_count(), "load_average_before": round(load_before, 2),
           "git": subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                 text=True).stdout.strip(),
           "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    out = Path(args.out or Path(__file__).parent / "results" / f"policy_training_{prof.name}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps({k: v for k, v in doc.items() if k != "families"}, indent=1))
    for name, r in rows.items():
        print(f"{name:<20} {r['train_seconds']:>7.1f} s (reference {r['reference_train_seconds']}) "
              f"bitwise equal: {r['bitwise_equal_to_reference']}")
    print("->", out)


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


if __name__ == "__main__":
    main()
