"""dWorldEval on a profile's data: training summary, imagined frames/s at batch 1 and 16, progress-token accuracy.

    .venv/bin/python benchmarks/bench_dworldeval.py [--profile quick] [--episodes 40]

Needs a trained checkpoint (``harness train --model dworldeval --profile quick``). Progress accuracy: open-loop
rollouts on the ground-truth chunks of test episodes; after every chunk the predicted progress token is compared
with the simulator's label of the real frame at that step (exact match of the nearest milestone, and the mean
absolute error), and the final token's success call (1.0) with the episode's simulator verdict.
Writes ``benchmarks/results/dworldeval_<profile>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from adapters.dworldeval.adapter import DWorldEvalAdapter
from harness.config import load_profile
from harness.data.reader import DatasetReader
from harness.paths import checkpoint_dir, default_dataset_dir
from harness.rollout import imagine
from harness.suites.base import RolloutRequest, capped, ground_truth_chunks
from harness.world_model import LoadContext

MILESTONES = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])


def frames_per_second(adapter, reader, chunk: int, batch: int, chunks: int = 5) -> float:
    refs = sorted(reader.episodes(split="test"), key=lambda r: r.episode_id)
    refs = (refs * (batch // len(refs) + 1))[:batch]
    reqs = [RolloutRequest(key=f"b{i}/{r.episode_id}", ref=r,
                           chunks=ground_truth_chunks(reader.load_episode(r, views=()), chunk)[:chunks])
            for i, r in enumerate(refs)]
    reqs = [r for r in reqs if r.n_chunks == chunks]
    t0 = time.perf_counter()
    n = 0
    for batch_reqs, _, _ in imagine(adapter, reqs, reader, reader.views, chunk, batch, reader.config["env"]):
        n += sum(r.n_chunks for r in batch_reqs)
    return n / (time.perf_counter() - t0)


def progress_accuracy(adapter, reader, chunk: int, episodes: int, batch: int) -> dict:
    refs = capped(reader.test_success(), episodes // 2) + capped(reader.test_failure(), episodes // 2)
    reqs = [RolloutRequest(key=f"p/{r.episode_id}", ref=r, chunks=ground_truth_chunks(reader.load_episode(r, views=()), chunk))
            for r in refs]
    exact, err, final_ok, n_final = [], [], 0, 0
    for batch_reqs, outputs, eps in imagine(adapter, reqs, reader, reader.views, chunk, batch, reader.config["env"]):
        for r, o in zip(batch_reqs, outputs):
            truth = eps[r.ref.episode_id].progress[chunk: r.n_chunks * chunk + 1: chunk]
            pred = o.progress
            nearest = MILESTONES[np.abs(pred[:, None] - MILESTONES[None]).argmin(1)]
            exact.extend((np.isclose(nearest, truth)).tolist())
            err.extend(np.abs(pred - truth).tolist())
            final_ok += int(bool(np.isclose(pred[-1], 1.0)) == r.ref.success)
            n_final += 1
    return {"episodes": n_final, "steps": len(exact), "milestone_exact_match": float(np.mean(exact)),
            "mean_abs_error": float(np.mean(err)), "success_call_accuracy": final_ok / max(n_final, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--episodes", type=int, default=10)
    args = ap.parse_args()
    prof = load_profile(args.profile)
    data = default_dataset_dir(prof.data)
    reader = DatasetReader(data, verify=False)
    ckpt = checkpoint_dir("dworldeval", prof.name, reader.recipe_hash)
    ctx = LoadContext(profile=prof, dataset_dir=data, recipe_hash=reader.recipe_hash, resolution=reader.resolution,
                      views=reader.views, checkpoint_dir=ckpt)
    adapter = DWorldEvalAdapter.load(ctx)
    chunk = prof.eval.chunk
    out = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                       "device": "cpu"},
           "profile": prof.name, "recipe_hash": reader.recipe_hash, "checkpoint": str(ckpt),
           "train_summary": json.loads((ckpt / "train_summary.json").read_text()),
           "chunk": chunk, "decode_steps": adapter.model.cfg.decode_steps}
    out["frames_per_second"] = {f"batch_{b}": round(frames_per_second(adapter, reader, chunk, b), 2) for b in (1, 16)}
    print(out["frames_per_second"])
    out["progress"] = progress_accuracy(adapter, reader, chunk, args.episodes, prof.eval.batch_size)
    out["truncated_action_chunks"] = adapter.model.truncated_action_chunks
    print(json.dumps(out["progress"], indent=1))
    path = Path(__file__).parent / "results" / f"dworldeval_{prof.name}.json"
    path.write_text(json.dumps(out, indent=1, default=float) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
