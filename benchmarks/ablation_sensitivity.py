"""The sensitivity suite on one ablation variant's checkpoint (``benchmarks/ablate_dworldeval.py``).

    .venv/bin/python benchmarks/ablation_sensitivity.py --name NAME [--guidance S] [--decode-steps N]

Runs ``harness run --suite sensitivity`` (quick profile, Meta-World) on ``$HARNESS_CACHE/ablation/NAME`` with
dworldeval alone: the oracle and copy-last rows are the quick run's own (``runs/sensitivity-metaworld-quick``),
and the tokenized-oracle row is the same for every variant (they share one image tokenizer), so it is left out
here. ``--guidance`` / ``--decode-steps`` score the same weights under another inference setting (a sibling
directory of hard links whose model.json says so). Writes
``benchmarks/results/dworldeval_ablation/NAME[_gS][_dN]_sensitivity.json``: every entry with its interval.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

from harness.paths import default_cache
from harness.results import RunResult
from harness.runner import run_suite

ROOT = Path(__file__).resolve().parent
KEYS = ("delta_lpips_own", "delta_lpips_other", "delta_lpips_noop", "lpips_own", "gap_delta_lpips_other",
        "gap_delta_lpips_noop", "gap_lpips_other", "response_other", "response_noop", "effect_delta_lpips_own",
        "effect_delta_lpips_other", "gap_effect_delta_lpips_other", "gap_effect_delta_lpips_inverse")


def variant_dir(src: Path, guidance: float | None, steps: int | None) -> tuple[Path, str]:
    if guidance is None and steps is None:
        return src, ""
    tag = (f"_g{guidance:g}" if guidance is not None else "") + (f"_d{steps}" if steps is not None else "")
    dst = default_cache() / "ablation" / (src.name + tag)
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst, copy_function=os.link, ignore=shutil.ignore_patterns("*.optim.*", "token_cache.npz"))
    meta_path = dst / "model.json"
    meta = json.loads(meta_path.read_text())
    if guidance is not None:
        meta["config"]["guidance_scale"] = guidance
    if steps is not None:
        meta["config"]["decode_steps"] = steps
    meta_path.unlink()  # a hard link: write a new file, never through the link into the original
    meta_path.write_text(json.dumps(meta, indent=1) + "\n")
    return dst, tag


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--name", required=True)
    p.add_argument("--guidance", type=float)
    p.add_argument("--decode-steps", type=int)
    p.add_argument("--checkpoint", metavar="DIR", help="score this checkpoint directory (default: the ablation's, "
                   "$HARNESS_CACHE/ablation/NAME)")
    args = p.parse_args()
    src = Path(args.checkpoint) if args.checkpoint else default_cache() / "ablation" / args.name
    ckpt, tag = variant_dir(src, args.guidance, args.decode_steps)
    from adapters.dworldeval.adapter import DWorldEvalAdapter

    DWorldEvalAdapter.reference_models = lambda self: []  # the same tokenized-oracle row for every variant
    out = Path("runs") / "ablation" / f"{args.name}{tag}-sensitivity"
    t0 = time.time()
    run_suite("sensitivity", models=["dworldeval"], profile="quick", out=out, checkpoints={"dworldeval": ckpt},
              show_progress=False, overwrite=True)
    seconds = time.time() - t0
    m = RunResult.load(out).models["dworldeval"].metrics
    doc = {"name": args.name, "guidance_scale": args.guidance, "decode_steps": args.decode_steps,
           "checkpoint": str(ckpt), "run_dir": str(out), "suite_seconds": round(seconds, 1),
           "metrics": {k: {"value": m[k].value, "ci_low": m[k].ci_low, "ci_high": m[k].ci_high, "n": m[k].n}
                       for k in KEYS}}
    dest = ROOT / "results" / "dworldeval_ablation" / f"{args.name}{tag}_sensitivity.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps(doc["metrics"], indent=1))


if __name__ == "__main__":
    main()
