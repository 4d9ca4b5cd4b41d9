"""Does dWorldEval's keyframe memory lower the round-trip error? A paired comparison per rollout.

    .venv/bin/python benchmarks/paired_memory.py [RUN_DIR]   (default runs/consistency-metaworld-quick)

For each H: the round-trip LPIPS (views averaged, as Table 2) of ``dworldeval`` minus that of
``dworldeval[no-memory]`` on the same rollout, with a bootstrap 95% interval over rollouts (below 0: the
memory helps). Writes ``benchmarks/results/dworldeval_memory_paired_quick.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

import metrics
from harness.results import RunResult
from harness.runner import EPISODES, EpisodeLog


def main() -> None:
    run = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/consistency-metaworld-quick")
    log = EpisodeLog(run / EPISODES)

    def per_key(model: str) -> dict:
        return {r["key"]: (r["H"], float(np.mean([v["round_trip"] for v in r["values"].values()])))
                for r in log.of(model)}

    mem, nomem = per_key("dworldeval"), per_key("dworldeval[no-memory]")
    res = RunResult.load(run)
    out = {"run_dir": str(run), "recipe_hash": res.dataset.get("recipe_hash"), "metric_backbone": res.metric_backbone,
           "git_hash": res.git_hash, "by_H": {}}
    for H in sorted({h for h, _ in mem.values()}):
        keys = sorted(k for k in mem if mem[k][0] == H and k in nomem)
        diff = np.array([mem[k][1] - nomem[k][1] for k in keys])
        agg = metrics.bootstrap_ci(diff, n_resamples=1000, seed=0)
        out["by_H"][str(H)] = {"memory": float(np.mean([mem[k][1] for k in keys])),
                               "no_memory": float(np.mean([nomem[k][1] for k in keys])),
                               "memory_minus_no_memory": agg.value, "ci_low": agg.ci_low, "ci_high": agg.ci_high,
                               "n": agg.n}
    dest = Path(__file__).resolve().parent / "results" / "dworldeval_memory_paired_quick.json"
    dest.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out["by_H"], indent=1))


if __name__ == "__main__":
    main()
