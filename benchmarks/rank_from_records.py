"""Ranking statistics of a policy-eval run's finished rows from its episode records, before (or without) the
run's own aggregation: for a run that was stopped, or one whose real arm lives in another run directory.

    .venv/bin/python benchmarks/rank_from_records.py RUN_DIR --real OTHER_RUN_DIR --json OUT.json

Real success per policy is the oracle's imagined success in ``--real`` (the oracle is exact: equal to the
simulator's by construction, "An exact oracle" in ``docs/protocols.md#policy-evaluation``). A row counts only
when every policy has all of its episodes. The statistics are ``metrics.ranking``'s, as the suite computes them.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from metrics.ranking import fisher_z_interval, kendall_tau, mmrv, pearson_r, permutation_p, spearman_rho


def _rates(run_dir: Path, key: str) -> dict[str, dict[str, list[bool]]]:
    rows: dict = defaultdict(lambda: defaultdict(list))
    for line in (run_dir / "episodes.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r.get("model"):
            rows[r["model"]][r["policy"]].append(bool(r.get(key)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--real", type=Path, required=True, help="a run directory with the oracle's row")
    ap.add_argument("--json", type=Path, required=True)
    args = ap.parse_args()
    oracle = _rates(args.real, "imagined_success")["oracle"]
    policies = sorted(oracle)
    per_policy = {len(v) for v in oracle.values()}
    real = np.array([np.mean(oracle[p]) for p in policies])
    out = {"run": str(args.run_dir), "real_from": str(args.real), "policies": policies,
           "real": dict(zip(policies, real.round(4).tolist())), "rows": {}}
    for model, by_policy in _rates(args.run_dir, "imagined_success").items():
        if sorted(by_policy) != policies or {len(v) for v in by_policy.values()} != per_policy:
            out["rows"][model] = {"finished": False, "episodes": sum(len(v) for v in by_policy.values())}
            continue
        imagined = np.array([np.mean(by_policy[p]) for p in policies])
        r = pearson_r(real, imagined)
        p, exact = permutation_p(real, imagined)
        out["rows"][model] = {"finished": True, "pearson_r": r, "fisher_z": list(fisher_z_interval(r, len(policies))),
                              "permutation_p": p, "permutation_exact": exact,
                              "spearman_rho": spearman_rho(real, imagined), "kendall_tau": kendall_tau(real, imagined),
                              "mmrv_ties_count": mmrv(real, imagined),
                              "mmrv_ties_never": mmrv(real, imagined, convention="sign"),
                              "imagined": dict(zip(policies, imagined.round(4).tolist()))}
        print(f"{model:<24} r {r:.3f} {[round(x, 2) for x in out['rows'][model]['fisher_z']]} p {p:.3f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1) + "\n")
    print("->", args.json)


if __name__ == "__main__":
    main()
