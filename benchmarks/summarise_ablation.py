"""The ablation table of dWorldEval at quick: one row per variant (``benchmarks/ablate_dworldeval.py``) with its
final teacher-forced diagnostic and its sensitivity-suite numbers (``benchmarks/ablation_sensitivity.py``).

    .venv/bin/python benchmarks/summarise_ablation.py [--oracle-run runs/sensitivity-metaworld-quick]

Writes ``benchmarks/results/dworldeval_ablation.md``. The oracle's other − own ΔLPIPS gap (from the quick
sensitivity run) is the scale of the "share of the oracle's gap" column.
"""

from __future__ import annotations

import argparse
import json
import re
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
            train = {"overrides": {"the quick recipe (a1 + action_broadcast + action_dropout=0.1), by harness "
                                   "train": "1260 s"},
                     "steps": summary["transformer_steps"], "seconds": summary["transformer_seconds"],
                     "diagnostic_curve": summary["diagnostic_curve"]}
        last = train["diagnostic_curve"][-1]
        m = sens["metrics"]
        gap = m["gap_delta_lpips_other"]
        inference = ", ".join(x for x in (f"guidance {sens['guidance_scale']:g}" if sens.get("guidance_scale") else "",
                                          f"{sens['decode_steps']} decode steps" if sens.get("decode_steps") else "")
                              if x)
        changes = ", ".join(f"{k}={v}" if not k.startswith("the quick") else f"{k} ({v})"
                            for k, v in train["overrides"].items()
                            if k not in ("steps", "diagnostic_every")) or \
            "none: the quick profile before this change (FAST vocabulary 64, Δ ∈ [2, 8], no levers)"
        rows.append("| " + " | ".join([
            f.stem.removesuffix("_sensitivity"), changes + (f"; {inference}" if inference else ""),
            str(train["steps"]), f"{train['seconds'] / 60:.1f}",
            f"{last['own']['ce_changed']:.3f}", f"{last['gap_shuffled_ce_changed']:+.3f}",
            f"{last['own']['acc_changed']:.3f}", f"{last['own']['predicted_change_share']:.3f}",
            ci(m["delta_lpips_own"]), ci(gap), f"{gap['value'] / oracle:.0%}", ci(m["response_other"], 4),
            ci(m.get("effect_delta_lpips_own")), ci(m.get("gap_effect_delta_lpips_other"))]) + " |")
    head = ("| variant | changes from the paper recipe | updates | train min | CE changed (own) | CE gap shuffled − own "
            "| acc changed (own) | predicted change share | ΔLPIPS own | ΔLPIPS gap other − own | share of oracle's gap "
            "| response own vs other (LPIPS) | effect vs own no-op, ΔLPIPS own | effect gap other − own |")
    sep = "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"
    text = ("# dWorldEval ablations at quick (Meta-World, lpips[alex])\n\n"
            "Every variant trains only the transformer, on one shared image tokenizer (300 s) and token cache, for the "
            "same number of updates; the diagnostic is the teacher-forced one of training (Δ = 4, 128 fixed validation "
            "windows, whole target masked; CE and accuracy on cells whose code changes); the sensitivity numbers are "
            "the sensitivity suite (64 windows, 95% bootstrap intervals). The oracle's other − own ΔLPIPS gap is "
            f"{oracle:.3f}.\n\n" + head + "\n" + sep + "\n" + "\n".join(rows) + "\n")
    # every variant's teacher-forced curve, including variants stopped before their sensitivity run (the curve
    # is in the checkpoint's meta, so a partial run still says where it was going)
    from harness.paths import default_cache

    curves = []
    for d in sorted((default_cache() / "ablation").glob("*/transformer.json")):
        if re.search(r"_[gd][\d.]+$", d.parent.name) or d.parent.name.startswith("quick-"):
            continue  # an inference-setting copy of another checkpoint (benchmarks/ablation_sensitivity.py)
        meta = json.loads(d.read_text())
        for pt in meta.get("diagnostic_curve", []):
            curves.append(f"| {d.parent.name} | {pt['step']} | {pt['seconds'] / 60:.1f} | {pt['own']['ce_changed']:.3f} | "
                          f"{pt['gap_shuffled_ce_changed']:+.3f} | {pt['gap_zeroed_ce_changed']:+.3f} | "
                          f"{pt['own']['acc_changed']:.3f} | {pt['own']['predicted_change_share']:.3f} |")
    for f in sorted((ROOT / "dworldeval_ablation").glob("*_sensitivity.json")):
        sens = json.loads(f.read_text())
        ck = Path(sens["checkpoint"])
        if (ck / "train_summary.json").exists() and not (ck.parent.name == "ablation"):
            for pt in json.loads((ck / "train_summary.json").read_text()).get("diagnostic_curve", []):
                curves.append(f"| {sens['name']} (harness train) | {pt['step']} | {pt['seconds'] / 60:.1f} | "
                              f"{pt['own']['ce_changed']:.3f} | {pt['gap_shuffled_ce_changed']:+.3f} | "
                              f"{pt['gap_zeroed_ce_changed']:+.3f} | {pt['own']['acc_changed']:.3f} | "
                              f"{pt['own']['predicted_change_share']:.3f} |")
            break
    text += ("\n## Teacher-forced curves (every diagnostic point of every variant)\n\n"
             "Minutes are training seconds (contention from other jobs on the machine stretches them; the updates "
             "are the fair axis).\n\n| variant | update | train min | CE changed (own) | CE gap shuffled − own | "
             "CE gap zeroed − own | acc changed (own) | predicted change share |\n|---|---|---|---|---|---|---|---|\n"
             + "\n".join(curves) + "\n")
    (ROOT / "dworldeval_ablation.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
