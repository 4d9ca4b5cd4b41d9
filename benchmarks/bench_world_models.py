"""Imagined frames/s of every learned world model at batch 1 and 16, measured in one run, with parameter counts.

    .venv/bin/python benchmarks/bench_world_models.py [--profile quick] [--models dworldeval,worldgym,...]

The paper's efficiency claim is that parallel decoding (a handful of passes of one transformer) is cheaper than
tens of denoising steps; this puts the four learned models side by side on one machine, one after another in
one process (same threads, same data, a warm-up rollout first). A frame is one imagined step of every view.
Each model is loaded from its finished checkpoint for the profile's dataset (trained or shipped). Writes
``benchmarks/results/world_models_speed_<profile>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_dworldeval import frames_per_second  # noqa: E402
from ship_reference_checkpoint import cpu_model  # noqa: E402

from harness.config import data_config_for, load_profile  # noqa: E402
from harness.data.reader import DatasetReader  # noqa: E402
from harness.models import ADAPTERS  # noqa: E402
from harness.paths import checkpoint_dir, default_dataset_dir  # noqa: E402
from harness.reference_checkpoints import use_shipped  # noqa: E402
from harness.runner import load_context  # noqa: E402
from harness.training import is_trained  # noqa: E402

LEARNED = ("dworldeval", "worldgym", "ctrlworld", "worldeval")


def parameters(model) -> dict:
    """Parameter counts by part (the image tokenizer / VAE counted beside the generator)."""
    inner = model.model
    if hasattr(inner, "parameter_count"):
        counts = inner.parameter_count()
        if isinstance(counts, dict):
            return counts
    return {"transformer": sum(p.numel() for p in inner.net.parameters()),
            "image_tokenizer": sum(p.numel() for p in inner.image.parameters())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--profile", default="quick")
    p.add_argument("--models", default=",".join(LEARNED))
    p.add_argument("--chunks", type=int, default=5, help="chunks per rollout")
    args = p.parse_args()
    prof = load_profile(args.profile)
    reader = DatasetReader(default_dataset_dir(data_config_for(prof)), verify=False)
    chunk = prof.eval.chunk
    rows = {}
    for name in args.models.split(","):
        ckpt = checkpoint_dir(name, prof.name, reader.recipe_hash)
        if not is_trained(ckpt):
            use_shipped(name, prof.name, reader.recipe_hash, ckpt, print)
        if not is_trained(ckpt):
            print(f"{name}: no finished checkpoint for {prof.name}; skipped (harness train --model {name})")
            continue
        model = ADAPTERS.get(name).load(load_context(prof, reader, ckpt))
        frames_per_second(model, reader, chunk, 1, chunks=2)  # warm-up
        counts = parameters(model)
        rows[name] = {"fps_batch_1": round(frames_per_second(model, reader, chunk, 1, args.chunks), 2),
                      "fps_batch_16": round(frames_per_second(model, reader, chunk, 16, args.chunks), 2),
                      "parameters": counts, "parameters_total": int(sum(counts.values())),
                      "passes_per_frame": passes_per_frame(model)}
        print(name, rows[name], flush=True)
    out = Path(__file__).resolve().parent / "results" / f"world_models_speed_{prof.name}.json"
    out.write_text(json.dumps({
        "profile": prof.name, "recipe_hash": reader.recipe_hash, "chunk": chunk, "chunks_per_rollout": args.chunks,
        "views": list(reader.views), "resolution": reader.resolution, "models": rows,
        "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                    "python": platform.python_version(), "torch": torch.__version__},
        "command": f"python benchmarks/bench_world_models.py --profile {prof.name} --models {args.models}",
    }, indent=1) + "\n")
    print(f"wrote {out}")


def passes_per_frame(model) -> int:
    """Transformer passes one imagined frame costs (guidance doubles them)."""
    cfg = model.model.cfg
    if hasattr(cfg, "decode_steps"):
        return cfg.decode_steps * (2 if cfg.guidance_scale != 1.0 else 1)
    return cfg.sampling_steps * (2 if cfg.guidance_scale != 1.0 else 1)


if __name__ == "__main__":
    main()
