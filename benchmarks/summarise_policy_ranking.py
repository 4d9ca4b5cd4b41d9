"""A policy-eval run's ranking in one Markdown table per estimator, for a results folder's README.

    .venv/bin/python benchmarks/summarise_policy_ranking.py RUN_DIR [--out FILE]

Rows: every model of the run under its own estimator and, where the run judged it, under the common judge
(``...@common-judge`` metrics): Pearson r, its Fisher-z interval and permutation p, the range of r with one
training run left out, Spearman ρ, Kendall τ, MMRV under both conventions, and the mean imagined success rate
over the policies beside the real one. A second table gives each policy's real rate with its training run and the
imagined rate of every model (own estimator / common judge). Values are read from ``results.json`` as the suite
wrote them; nothing is recomputed.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

COMMON = "@common-judge"


def _value(metrics: dict, key: str):
    mv = metrics.get(key)
    v = None if mv is None else mv.get("value")
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else mv


def _fmt(x, digits=3) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def _p(mv) -> str:
    if mv is None:
        return "—"
    v = mv["value"]
    return f"< {1 / 1000:.3f}" if v < 1e-3 else f"{v:.3f}"


def _interval(mv, sep: str) -> str:
    return "—" if mv is None else f"{mv['ci_low']:.2f}{sep}{mv['ci_high']:.2f}"


def _same_estimator(m: dict, policies: list[str]) -> bool:
    """Whether the common judge is the model's own estimator (a judged model): the same rate for every policy."""
    return all((m.get(f"imagined_success_{p}") or {}).get("value")
               == (m.get(f"imagined_success_{p}{COMMON}") or {}).get("value") for p in policies)


def _mean(xs: list[float]):
    return sum(xs) / len(xs) if xs else None


def ranking_rows(results: dict) -> list[str]:
    policies = list(results["policies"])
    rows = ["| model | estimator | Pearson r | Fisher-z 95% | permutation p | r, one run left out | Spearman ρ | "
            "Kendall τ | MMRV ties count / never | mean imagined success (real) |",
            "|---|---|---:|---|---:|---|---:|---:|---|---:|"]
    for name, model in results["models"].items():
        m = model["metrics"]
        for suffix in ("", COMMON):
            if f"mmrv{suffix}" not in m or (suffix and _same_estimator(m, policies)):
                continue
            estimator = "common judge" if suffix else (model.get("progress_judge") or "own estimate")
            r = _value(m, f"pearson_r{suffix}")
            real = [m[f"real_success_{p}"]["value"] for p in policies if f"real_success_{p}" in m]
            imag = [m[f"imagined_success_{p}{suffix}"]["value"] for p in policies
                    if f"imagined_success_{p}{suffix}" in m]
            cells = [name, estimator, _fmt(r and r["value"]),
                     "—" if r is None else "[" + _interval(_value(m, f"pearson_r_fisher_z{suffix}"), ", ") + "]",
                     _p(_value(m, f"permutation_p{suffix}")),
                     _interval(_value(m, f"pearson_r_leave_one_run_out{suffix}"), " – "),
                     _fmt((_value(m, f"spearman_rho{suffix}") or {}).get("value")),
                     _fmt((_value(m, f"kendall_tau{suffix}") or {}).get("value")),
                     f"{_fmt(m[f'mmrv{suffix}']['value'])} / {_fmt(m[f'mmrv_sign{suffix}']['value'])}",
                     f"{_fmt(_mean(imag), 2)} ({_fmt(_mean(real), 2)})"]
            rows.append("| " + " | ".join(cells) + " |")
    return rows


def per_policy_rows(results: dict) -> list[str]:
    models = results["models"]
    policies = list(results["policies"])
    rows = ["| policy | training run | real | " + " | ".join(models) + " |", "|---|---|---:|" + "---:|" * len(models)]
    first = next(iter(models.values()))["metrics"]
    # a model whose own estimator is the common judge shows one rate, the others both
    shows_both = {name: not _same_estimator(model["metrics"], policies) for name, model in models.items()}
    for pid, ident in results["policies"].items():
        cells = []
        for name, model in models.items():
            m = model["metrics"]
            own = (m.get(f"imagined_success_{pid}") or {}).get("value")
            judged = (m.get(f"imagined_success_{pid}{COMMON}") or {}).get("value")
            cells.append(_fmt(own, 2) + (f" / {_fmt(judged, 2)}" if judged is not None and shows_both[name] else ""))
        real = (first.get(f"real_success_{pid}") or {}).get("value")
        rows.append(f"| {pid} | {ident.get('training_run', '—')} | {_fmt(real, 2)} | " + " | ".join(cells) + " |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--out", help="write the tables here (default: print them)")
    args = ap.parse_args()
    results = json.loads((Path(args.run) / "results.json").read_text())
    text = "\n".join(["## Ranking across policies", "", *ranking_rows(results), "",
                      "## Success per policy (own estimator / common judge where the model has its own)", "",
                      *per_policy_rows(results), ""])
    if args.out:
        Path(args.out).write_text(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
