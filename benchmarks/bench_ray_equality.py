"""Every world-model suite on Ray actors gives the local run's records and results, to the bit.

    .venv/bin/python benchmarks/bench_ray_equality.py [--suites controllability,consistency,...] [--workers 2]

The default test suite checks this on controllability alone (its time budget); this runs every open-loop suite
(controllability, consistency, shuffle, fidelity, sensitivity) at the smoke profile, with the oracle, copy-last
and a dworldeval trained briefly on the smoke dataset (``harness train --profile smoke``, into the cache), once
through the local executor and once through ``--workers`` Ray actors. Per suite it records whether the sorted
records of ``episodes.jsonl`` and every metric entry of ``results.json`` are equal, the models and entries
compared, and both wall times. Writes ``benchmarks/results/ray_equals_local_smoke.json``; exits 1 on a
difference.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "results" / "ray_equals_local_smoke.json"
SUITES = ("controllability", "consistency", "shuffle", "fidelity", "sensitivity")


def records(run: Path) -> list[str]:
    """The run's records without the fields that say how it ran (the seconds a rollout took)."""
    from harness.results import EXECUTION_FIELDS

    return sorted(json.dumps({k: v for k, v in json.loads(line).items() if k not in EXECUTION_FIELDS}, sort_keys=True)
                  for line in (run / "episodes.jsonl").read_text().splitlines())


def metrics(run: Path) -> dict:
    from harness.results import EXECUTION_METRICS, RunResult

    res = RunResult.load(run)
    return {key: {k: v.to_json() for k, v in m.metrics.items() if k not in EXECUTION_METRICS}
            for key, m in res.models.items()}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suites", default=",".join(SUITES))
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args()

    import subprocess

    import ray

    from harness.config import data_config_for, load_profile
    from harness.data.reader import DatasetReader
    from harness.paths import checkpoint_dir, default_dataset_dir
    from harness.policy_eval.executors import make_executor
    from harness.runner import run_suite

    # the smoke dataset (generated when missing) and a dworldeval on it (resumed when there)
    subprocess.run([sys.executable, "-m", "harness.cli", "train", "--model", "dworldeval", "--profile", "smoke",
                    "--quiet"], check=True)
    prof = load_profile("smoke")
    dataset = default_dataset_dir(data_config_for(prof))
    trained = checkpoint_dir("dworldeval", "smoke", DatasetReader(dataset).recipe_hash)
    ray.init(num_cpus=a.workers, include_dashboard=False, logging_level="warning")
    ex = make_executor("ray", workers=a.workers)
    doc = {"profile": "smoke", "dataset": str(dataset), "workers": a.workers,
           "models": ["oracle", "copy-last", "dworldeval"], "suites": {}}
    ok = True
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for suite in a.suites.split(","):
                runs, seconds = {}, {}
                for name, executor in (("local", "local"), ("ray", ex)):
                    t0 = time.time()
                    runs[name] = run_suite(suite, models=doc["models"], profile=prof, dataset=dataset,
                                           out=Path(tmp) / suite / name, executor=executor, show_progress=False,
                                           say=lambda *_: None, checkpoints={"dworldeval": trained})
                    seconds[name] = round(time.time() - t0, 1)
                same_records = records(runs["local"]) == records(runs["ray"])
                local, remote = metrics(runs["local"]), metrics(runs["ray"])
                row = {"records_equal": same_records, "metrics_equal": local == remote,
                       "records": len(records(runs["local"])), "models": sorted(local),
                       "metric_entries": sum(len(m) for m in local.values()), "seconds": seconds}
                ok = ok and same_records and local == remote
                doc["suites"][suite] = row
                print(suite, row, flush=True)
    finally:
        ex.close()
        ray.shutdown()
    doc["all_equal"] = ok
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {OUT}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
