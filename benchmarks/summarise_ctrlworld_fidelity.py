"""Ctrl-World before and after its originals' mechanisms: ``benchmarks/results/ctrlworld_fidelity_quick.md``.

    .venv/bin/python benchmarks/summarise_ctrlworld_fidelity.py

Before: the shipped ctrlworld of the earlier design (history frames without pose, clean context in training, the
"canvas" under learned 1-D positions), scored in the change-coding runs ``results/change_coding/*_g2.json``.
After: ctrlworld with every frame conditioned on the robot's pose, the context noise augmentation and the canvas
under 2-D positions, at the same 6308 updates, scored by ``benchmarks/change_coding.py suite --suite S --models
oracle,copy-last,ctrlworld --tag ctrlpose`` into ``results/change_coding/*_ctrlpose.json``. Both on this
machine's quick dataset (recipe e548c6d002748133, content cc3915ba2c1fcdaf), ``lpips[alex]``, 95% bootstrap
intervals. The earlier checkpoint was trained on another machine's dataset of the same recipe whose frames,
actions and proprio are identical to this one's (the run's content check; its first-frame record and 27 of 300
episodes' progress labels differ, which the baselines do not train on), so the two rows differ by the design alone, at equal updates.
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent
SRC = ROOT / "results" / "change_coding"
DEST = ROOT / "results" / "ctrlworld_fidelity_quick.md"
RUNS = (("before: earlier design (shipped until now)", "g2"), ("after: pose, augmentation, 2-D canvas", "ctrlpose"))
TABLES = {
    "sensitivity": [("gap_delta_lpips_other", "ΔLPIPS gap other − own"), ("response_other", "response own vs other"),
                    ("delta_lpips_own", "ΔLPIPS own"), ("lpips_own", "LPIPS own")],
    "controllability": [("delta_lpips_expert", "ΔLPIPS Expert"), ("delta_lpips_failure", "ΔLPIPS Failure"),
                        ("lpips_expert", "LPIPS Expert"), ("lpips_failure", "LPIPS Failure"),
                        ("success_accuracy_expert", "judge accuracy Expert"),
                        ("success_accuracy_failure", "judge accuracy Failure")],
}


def cell(m: dict | None, digits: int = 3) -> str:
    if not m:
        return "—"
    f = f"{{:.{digits}f}}"
    return f"{f.format(m['value'])} [{f.format(m['ci_low'])}, {f.format(m['ci_high'])}]"


def main() -> None:
    lines = ["# Ctrl-World at quick: before and after its originals' mechanisms", "",
             __doc__.split("\n\n", 2)[2].strip().replace("\n", " "), ""]
    for suite, keys in TABLES.items():
        lines += [f"## {suite}", "", "| row | " + " | ".join(h for _, h in keys) + " |",
                  "|" + "---|" * (len(keys) + 1)]
        for label, tag in RUNS:
            path = SRC / f"{suite}_{tag}.json"
            if not path.is_file():
                lines.append(f"| {label} | " + " | ".join("(not run)" for _ in keys) + " |")
                continue
            models = json.loads(path.read_text())["models"]
            for key in ("ctrlworld", "oracle") if tag == RUNS[-1][1] else ("ctrlworld",):
                metrics = models.get(key, {}).get("metrics", {})
                name = label if key == "ctrlworld" else "oracle (the same run)"
                lines.append(f"| {name} | " + " | ".join(cell(metrics.get(k), 4 if k.startswith("response") else 3)
                                                   for k, _ in keys) + " |")
        lines.append("")
    DEST.write_text("\n".join(lines) + "\n")
    print(f"wrote {DEST}")


if __name__ == "__main__":
    main()
