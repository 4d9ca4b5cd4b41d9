"""The paper profile on a GPU, briefly: every model at the paper's shapes trained for a few hundred steps and its
sampling timed, on a small dataset of the paper's frames (256², three views). For the machine with a GPU (one
script, a few minutes); it runs on the CPU too with small settings, which is how it is checked where there is none.

    python benchmarks/bench_paper_gpu.py --device cuda --steps 300                       # a GPU, ~10 min
    python benchmarks/bench_paper_gpu.py --device cpu --steps 2 --batch 2 --episodes 2   # the same code, on a CPU

Writes ``benchmarks/results/paper_gpu_<device>.json``: for each stage its wall seconds, steps, seconds per step
and peak GPU memory (``torch.cuda.max_memory_allocated``), and for each model the seconds to imagine one chunk of
a batch of sessions. The models train under a profile of their own (``paper-gpu-check``: the paper's
``[models.*]`` tables with the step counts and batch sizes given here), so nothing of the paper profile's own
checkpoints is touched. The figures say how far a GPU is from the caps ``harness plan --profile paper`` reports.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MODELS = ("dworldeval", "worldgym", "ctrlworld", "worldeval")


def brief_profile(steps: int, batch: int | None, tasks: int, episodes: int, sampling_steps: int | None = None):
    """The paper profile with a small dataset and every trainer capped at ``steps`` (and ``batch``; and the
    baselines' samplers at ``sampling_steps``, for a check on a CPU)."""
    from harness.config import load_profile

    paper = load_profile("paper")
    data = dataclasses.replace(paper.data, tasks=paper.data.tasks[:tasks], episodes_per_task=episodes,
                               failure_share=0.0, workers=1)
    models = {}
    for name in MODELS:
        cfg = paper.model_config(name)
        change = dict(steps=steps, seconds=3600.0)
        if name == "dworldeval":
            change.update(tokenizer_steps=steps, tokenizer_seconds=3600.0, diagnostic_every=0,
                          change_tokenizer_steps=steps, change_tokenizer_seconds=3600.0)
            if batch:
                change.update(batch_size=batch, tokenizer_batch_size=batch)
        else:
            change.update(vae_steps=steps, vae_seconds=3600.0)
            if batch:
                change.update(batch_size=batch, vae_batch_size=batch)
            if sampling_steps:
                change.update(sampling_steps=sampling_steps)
        models[name] = dataclasses.replace(cfg, **{k: v for k, v in change.items() if hasattr(cfg, k)})
    return dataclasses.replace(paper, name="paper-gpu-check", data=data, models=models)


def peak_gb(device: str) -> float | None:
    if not device.startswith("cuda"):
        return None
    return round(torch.cuda.max_memory_allocated() / 1e9, 2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--batch", type=int, help="batch size of every trainer (default: the paper profile's)")
    ap.add_argument("--tasks", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=4, help="episodes a task")
    ap.add_argument("--sessions", type=int, default=8, help="sessions imagined at once when timing sampling")
    ap.add_argument("--chunks", type=int, default=3, help="chunks each timed session imagines")
    ap.add_argument("--sampling-steps", type=int, help="the baselines' sampler steps (default: the paper profile's; "
                    "fewer for a check on a CPU)")
    ap.add_argument("--models", default=",".join(MODELS), help="comma-separated (default: all four)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()

    from harness.compute import resolve_device
    from harness.data.generate import generate_dataset
    from harness.data.reader import DatasetReader
    from harness.models import ADAPTERS
    from harness.paths import checkpoint_dir, default_dataset_dir
    from harness.rollout import imagine
    from harness.runner import load_context
    from harness.suites.base import RolloutRequest, ground_truth_chunks

    device = resolve_device(args.device)
    prof = brief_profile(args.steps, args.batch, args.tasks, args.episodes, args.sampling_steps)
    out = args.out or ROOT / "benchmarks" / "results" / f"paper_gpu_{device.split(':')[0]}.json"
    doc = {"command": " ".join(sys.argv), "device": device, "gpu": torch.cuda.get_device_name(0) if device.startswith("cuda") else None,
           "machine": platform.machine(), "torch": torch.__version__, "profile": prof.name, "steps": args.steps,
           "batch": args.batch, "dataset": {"tasks": list(prof.data.tasks), "episodes_per_task": args.episodes,
                                           "resolution": prof.data.resolution, "views": list(prof.data.views)},
           "stages": {}, "sampling": {}}

    t0 = time.time()
    data_dir = default_dataset_dir(prof.data)
    generate_dataset(prof.data, data_dir, show_progress=False)
    doc["stages"]["dataset"] = {"seconds": round(time.time() - t0, 1)}
    reader = DatasetReader(data_dir)
    refs = reader.episodes(split="test") or reader.episodes()

    for name in [m for m in args.models.split(",") if m]:
        cls = ADAPTERS.get(name)
        ctx = load_context(prof, reader, checkpoint_dir(name, prof.name, reader.recipe_hash), device=device)
        if device.startswith("cuda"):
            torch.cuda.reset_peak_memory_stats()
        t0 = time.time()
        summary = cls.train(ctx, resume=False, show_progress=False) or {}
        seconds = time.time() - t0
        steps = summary.get("transformer_steps", summary.get("denoiser_steps"))
        doc["stages"][name] = {"seconds": round(seconds, 1), "peak_gpu_gb": peak_gb(device), "steps": steps,
                               "seconds_per_step": round(seconds / max(1, steps or args.steps), 3),
                               "note": "every stage of the model's training (tokenizers / VAE, caches, validation)"}
        model = cls.load(ctx)
        chunk = prof.eval.chunk
        requests = []
        for i in range(args.sessions):
            ref = refs[i % len(refs)]
            chunks = ground_truth_chunks(reader.load_episode(ref, views=()), chunk)[:args.chunks]
            requests.append(RolloutRequest(key=f"s{i}", ref=ref, chunks=chunks))
        if device.startswith("cuda"):
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
        t0 = time.time()
        for _ in imagine(model, requests, reader, tuple(reader.views), chunk, len(requests), reader.config["env"]):
            pass
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        seconds = time.time() - t0
        n_chunks = sum(r.n_chunks for r in requests) / len(requests)
        doc["sampling"][name] = {"sessions": len(requests), "chunks": n_chunks,
                                 "seconds_per_chunk": round(seconds / n_chunks, 3),
                                 "peak_gpu_gb": peak_gb(device)}
        model.close()
        print(f"{name}: train {doc['stages'][name]}, sampling {doc['sampling'][name]}", flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
