"""The ablation table of dWorldEval at quick: one row per variant (``benchmarks/ablate_dworldeval.py``) with its
final teacher-forced diagnostic and its sensitivity-suite numbers (``benchmarks/ablation_sensitivity.py``).

    .venv/bin/python benchmarks/summarise_ablation.py [--oracle-run runs/sensitivity-metaworld-quick]

Writes ``benchmarks/results/dworldeval_ablation.md``. The oracle's other − own ΔLPIPS gap (from the quick
sensitivity run) is the scale of the "share of the oracle's gap" column.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from harness.results import RunResult

ROOT = Path(__file__).resolve().parent / "results"


def ci(m: dict | None, digits: int = 3) -> str:
    if not m or m.get("value") is None:
        return "—"
    return f"{m['value']:.{digits}f} [{m['ci_low']:.{digits}f}, {m['ci_high']:.{digits}f}]"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--oracle-run", default="runs/sensitivity-metaworld-quick")
    args = p.parse_args()
    oracle = RunResult.load(args.oracle_run).models["oracle"].metrics["gap_delta_lpips_other"].value
    rows = []
    for f in sorted((ROOT / "dworldeval_ablation").glob("*_sensitivity.json")):
        sens = json.loads(f.read_text())
        own = f.parent / f"{sens['name']}.json"
        if own.exists():
            train = json.loads(own.read_text())
        else:  # a checkpoint trained by harness train (the quick recipe itself): its own summary
            summary = json.loads((Path(sens["checkpoint"]) / "train_summary.json").read_text())
            train = {"overrides": {"(the committed quick recipe)": "harness train"},
                     "steps": summary["transformer_steps"], "seconds": summary["transformer_seconds"],
                     "diagnostic_curve": summary["diagnostic_curve"]}
        last = train["diagnostic_curve"][-1]
        m = sens["metrics"]
        gap = m["gap_delta_lpips_other"]
        inference = ", ".join(x for x in (f"guidance {sens['guidance_scale']:g}" if sens.get("guidance_scale") else "",
                                          f"{sens['decode_steps']} decode steps" if sens.get("decode_steps") else "")
                              if x)
        changes = ", ".join(f"{k}={v}" for k, v in train["overrides"].items()
                            if k not in ("steps", "diagnostic_every")) or "quick profile as committed"
        rows.append("| " + " | ".join([
            f.stem.removesuffix("_sensitivity"), changes + (f"; {inference}" if inference else ""),
            str(train["steps"]), f"{train['seconds'] / 60:.1f}",
            f"{last['own']['ce_changed']:.3f}", f"{last['gap_shuffled_ce_changed']:+.3f}",
            f"{last['own']['acc_changed']:.3f}", f"{last['own']['predicted_change_share']:.3f}",
            ci(m["delta_lpips_own"]), ci(gap), f"{gap['value'] / oracle:.0%}", ci(m["response_other"], 4)]) + " |")
    head = ("| variant | changes from the paper recipe | updates | train min | CE changed (own) | CE gap shuffled − own "
            "| acc changed (own) | predicted change share | ΔLPIPS own | ΔLPIPS gap other − own | share of oracle's gap "
            "| response own vs other (LPIPS) |")
    sep = "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"
    text = ("# dWorldEval ablations at quick (Meta-World, lpips[alex])\n\n"
            "Every variant trains only the transformer, on one shared image tokenizer (300 s) and token cache, for the "
            "same number of updates; the diagnostic is the teacher-forced one of training (Δ = 4, 128 fixed validation "
            "windows, whole target masked; CE and accuracy on cells whose code changes); the sensitivity numbers are "
            "the sensitivity suite (64 windows, 95% bootstrap intervals). The oracle's other − own ΔLPIPS gap is "
            f"{oracle:.3f}.\n\n" + head + "\n" + sep + "\n" + "\n".join(rows) + "\n")
    (ROOT / "dworldeval_ablation.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
