"""Ship a finished quick checkpoint into the repository (``adapters/reference_checkpoints/``), with provenance.

    .venv/bin/python benchmarks/ship_reference_checkpoint.py --model dworldeval [--profile quick]
        [--git-hash HASH] [--note TEXT]

Reads the cache's finished checkpoint for the profile's Meta-World dataset, copies its inference files and
writes ``provenance.json``: the sha256 of every file, the dataset recipe hash, the exact ``harness train`` command, the
git hash the training ran at, the minutes of each stage (from the checkpoint's own summaries) and the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

from harness.config import data_config_for, load_profile
from harness.data.reader import DatasetReader
from harness.paths import checkpoint_dir, default_dataset_dir
from harness.reference_checkpoints import ship
from harness.training import COMPLETE, is_trained


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True)
    p.add_argument("--profile", default="quick")
    p.add_argument("--git-hash", help="the commit the training ran at (default: recorded in the summary)")
    p.add_argument("--note", default="")
    p.add_argument("--tokenizer-from", metavar="DIR", help="the training directory whose image tokenizer and token "
                   "cache this checkpoint reused (their minutes are taken from its summary)")
    args = p.parse_args()
    prof = load_profile(args.profile)
    reader = DatasetReader(default_dataset_dir(data_config_for(prof)), verify=False)
    ckpt = checkpoint_dir(args.model, prof.name, reader.recipe_hash)
    if not is_trained(ckpt):
        raise SystemExit(f"{ckpt}: no finished checkpoint (run harness train --model {args.model} --profile {prof.name})")
    summary = json.loads((ckpt / "train_summary.json").read_text())
    if "denoiser_seconds" in summary:  # a video-diffusion baseline: the shared VAE counts a third to each of three
        vae = summary.get("vae", {}).get("seconds", 0.0)
        minutes = {"shared_vae": round(vae / 60, 2), "shared_vae_share": round(vae / 3 / 60, 2),
                   "latents": round(summary.get("encode_seconds", 0.0) / 60, 2),
                   "denoiser": round(summary["denoiser_seconds"] / 60, 2)}
        total = minutes["shared_vae_share"] + minutes["latents"] + minutes["denoiser"]
        updates = {"denoiser_updates": summary.get("denoiser_steps")}
    elif "train_seconds" in summary:  # the success judge: reading its frames (and rolling out policies), then updates
        minutes = {"frames": round(summary.get("load_seconds", 0.0) / 60, 2),
                   "judge": round(summary["train_seconds"] / 60, 2)}
        total = sum(minutes.values())
        updates = {"judge_updates": summary.get("steps")}
    else:
        tok = summary.get("image_tokenizer", {})
        stages = json.loads((Path(args.tokenizer_from) / "train_summary.json").read_text()) if args.tokenizer_from \
            else summary
        minutes = {"image_tokenizer": round(tok.get("seconds", 0.0) / 60, 2),
                   **({"change_tokenizer": round(summary["change_tokenizer"]["seconds"] / 60, 2)}
                      if "change_tokenizer" in summary else {}),
                   "token_cache": round(stages.get("tokenize_seconds", 0.0) / 60, 2),
                   "transformer": round(summary.get("transformer_seconds", 0.0) / 60, 2)}
        total = sum(minutes.values())
        updates = {"transformer_updates": summary.get("transformer_steps")}
    command = f"harness judge --profile {prof.name}" if "train_seconds" in summary else \
        f"harness train --model {args.model} --profile {prof.name}"
    about = {"command": command,
             "git_hash": args.git_hash or summary.get("git_hash"),
             "minutes": round(total, 1), "minutes_per_stage": minutes, **updates,
             "machine": f"{os.cpu_count()} CPU cores ({cpu_model()}), {platform.system()} {platform.machine()}, no GPU",
             "complete": json.loads((ckpt / COMPLETE).read_text()).get("seconds_this_call"),
             "note": args.note}
    dest = ship(ckpt, args.model, prof.name, reader, about)
    prov = json.loads((dest / "provenance.json").read_text())
    print(f"shipped {dest}: {len(prov['files'])} files, {prov['bytes'] / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
