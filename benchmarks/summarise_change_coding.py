"""The change-coding ablation table: ``benchmarks/results/change_coding.md`` from ``results/change_coding/*.json``.

    .venv/bin/python benchmarks/summarise_change_coding.py

One row per representation ceiling (G0: the reference rows of a sensitivity run), per change-tokenizer variant
(G1: its tokenized-oracle[change] row, with the tokenizer's held-out reconstruction) and per trained model (G2),
each with the sensitivity suite's gap, response and ΔLPIPS and their 95% intervals, and the share of the oracle's
gap and response. ``VARIANTS`` says what each run changed; a run file not listed there is left out.
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent
SRC = ROOT / "results" / "change_coding"
DEST = ROOT / "results" / "change_coding.md"

# (gate, run tag, result key, what it is) in table order
VARIANTS = [
    ("G0", "g1base", "oracle", "the simulator (the gap every other row is a share of)"),
    ("G0", "g1base", "copy-last", "no dynamics"),
    ("G0", "g1base", "tokenized-oracle", "frame tokenizer (shipped dworldeval), each frame decoded"),
    ("G0", "g1base", "tokenized-oracle[residual]", "the same codes decoded as changes (changed codes, 1-cell margin)"),
    ("G0", "g1base", "vae-oracle", "baselines' VAE (shipped), each frame decoded"),
    ("G0", "g1base", "vae-oracle[residual]", "the same VAE decoded as changes (≥ 3 levels, 2-px margin)"),
    ("G0", "g1base", "dworldeval", "shipped dworldeval (frame tokens, quick recipe)"),
    ("G0", "g1base", "worldgym", "shipped worldgym"),
    ("G1", "g1base", "tokenized-oracle[change]", "change tokenizer: 10 bits, unroll 2, changed pixels ×4, 300 s"),
    ("G1", "g1gate", "tokenized-oracle[change]", "+ pixel gate, soft in training (σ·residual), hard at decoding"),
    ("G1", "g1gatefix", "tokenized-oracle[change]", "pixel gate fixed: residual written where pixels moved in "
                                                      "training, where the gate opens at decoding"),
    ("G1", "g1unroll1", "tokenized-oracle[change]", "+ single-step windows (unroll 1): the quick recipe"),
    ("G1", "g1static", "tokenized-oracle[change]", "gate fix + residual also trained to 0 on static pixels "
                                                     "(unroll 2)"),
    ("G1", "g1bits14", "tokenized-oracle[change]", "the quick recipe with 14 LFQ bits (16384 codes), the same "
                                                     "1385 updates as the 10-bit quick recipe"),
    ("G1", "g1fsq", "tokenized-oracle[change]", "the quick recipe with FSQ, levels 7·5·5·5 (875 codes) for LFQ "
                                                "(1109 updates)"),
    ("G1", "g1fsqdl", "tokenized-oracle[change]", "FSQ + 0.1 × LPIPS of the normalised changes (what ΔLPIPS "
                                                  "compares), the same 1109 updates"),
    ("G1", "g1fsqrefmask", "tokenized-oracle[change]", "FSQ, the decoder without the reference's features inside "
                                                       "coded cells (reference_in_coded_cells = false), 1109 updates"),
    ("G2", "g2", "oracle", "the simulator, in the G2 run"),
    ("G2", "g2", "tokenized-oracle[change]", "the change tokenizer of the G2 model (trained by harness train)"),
    ("G2", "g2", "dworldeval", "dworldeval on change tokens: the quick recipe, harness train"),
    ("G2", "g2", "worldgym", "shipped worldgym (frames)"),
    ("G2", "g2", "ctrlworld", "shipped ctrlworld (frames)"),
    ("G2", "g2", "worldeval", "shipped worldeval (frames)"),
    ("G2", "g2seed1", "oracle", "the simulator, in the seed-1 run"),
    ("G2", "g2seed1", "tokenized-oracle[change]", "the change tokenizer of the seed-1 model"),
    ("G2", "g2seed1", "dworldeval", "dworldeval on change tokens, the quick recipe from seed 1 (each stage given "
     "the updates seed 0 made in its time caps)"),
    ("baselines", "g2wg", "vae-oracle[residual]", "its ceiling (the same VAE)"),
    ("baselines", "g2wg", "worldgym", "worldgym with change prediction, its usual 1200 s"),
    ("baselines", "g2bl", "ctrlworld", "ctrlworld with change prediction, its usual 1200 s (3680 updates: the "
                                       "machine was shared; its frame model had 6308)"),
    ("baselines", "g2bl", "worldeval", "worldeval with change prediction, its usual 1200 s (9953 updates; its frame "
                                       "model had 5794)"),
]
KEYS = [("gap_delta_lpips_other", "ΔLPIPS gap other − own"), ("response_other", "response own vs other"),
        ("delta_lpips_own", "ΔLPIPS own"), ("lpips_own", "LPIPS own"),
        ("effect_delta_lpips_own", "effect vs own no-op, ΔLPIPS own")]


def cell(m: dict | None, digits: int = 3) -> str:
    if not m or m.get("value") is None:
        return "—"
    f = f"{{:.{digits}f}}"
    return f"{f.format(m['value'])} [{f.format(m['ci_low'])}, {f.format(m['ci_high'])}]"


def tokenizer_cells(run: dict) -> tuple[str, str]:
    """(corner-view LPIPS / PSNR of the change tokenizer on held-out pairs, its training seconds)."""
    s = run.get("change_tokenizer_summary")
    if not s:
        return "—", "—"
    c = s["per_view"].get("corner", {})
    return f"{c.get('lpips', float('nan')):.4f} / {c.get('psnr_db', float('nan')):.1f} dB", f"{s['seconds']:.0f}"


def main() -> None:
    runs = {p.stem.split("_", 1)[1]: json.loads(p.read_text()) for p in sorted(SRC.glob("sensitivity_*.json"))}
    lines = ["# Change coding at quick (Meta-World, sensitivity suite, 64 windows, lpips[alex])", "",
             "Each row is one model or ceiling row of a sensitivity run (`benchmarks/change_coding.py suite`); cells "
             "are means with 95% bootstrap intervals; shares are of the oracle's value in the same run. The change "
             "tokenizer's own reconstruction is on 200 held-out test pairs at Δ = 4, one step from the real frame.", "",
             "| gate | row | what | " + " | ".join(h for _, h in KEYS) + " | share of oracle's gap | share of "
             "oracle's response | change tokenizer corner LPIPS / PSNR | tokenizer train s |",
             "|" + "---|" * (len(KEYS) + 7)]
    for gate, tag, key, what in VARIANTS:
        run = runs.get(tag)
        if run is None or key not in run["models"]:
            continue
        m, o = run["models"][key]["metrics"], run["models"]["oracle"]["metrics"]
        share = m["gap_delta_lpips_other"]["value"] / o["gap_delta_lpips_other"]["value"]
        resp = m["response_other"]["value"] / o["response_other"]["value"]
        tok = tokenizer_cells(run) if key == "tokenized-oracle[change]" else ("—", "—")
        lines.append(f"| {gate} | {key} | {what} | " + " | ".join(cell(m.get(k), 4 if k == "response_other" else 3)
                                                             for k, _ in KEYS)
                     + f" | {share:.0%} | {resp:.0%} | {tok[0]} | {tok[1]} |")
    lines += ["", "## Table 1 (controllability) of the same models", "",
              "Open loop on ground-truth chunks, corner view; from `results/change_coding/controllability_<tag>.json` "
              "(the rise Failure − Expert with its interval: `learned_models_quick_change_coding.md`).", "",
              "| run | row | ΔLPIPS Expert | ΔLPIPS Failure | rise | LPIPS Expert | LPIPS Failure |", "|---|---|---|---|---|---|---|"]
    for path in sorted(SRC.glob("controllability_*.json")):
        run, tag = json.loads(path.read_text()), path.stem.split("_", 1)[1]
        for key, model in run["models"].items():
            m = model["metrics"]
            rise = m["delta_lpips_failure"]["value"] - m["delta_lpips_expert"]["value"]
            lines.append(f"| {tag} | {key} | {cell(m.get('delta_lpips_expert'))} | {cell(m.get('delta_lpips_failure'))} "
                         f"| {rise:+.3f} | {cell(m.get('lpips_expert'))} | {cell(m.get('lpips_failure'))} |")
    DEST.write_text("\n".join(lines) + "\n")
    print(f"wrote {DEST}")


if __name__ == "__main__":
    main()
