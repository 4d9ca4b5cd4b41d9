"""What batch-invariant policy inference costs: a learned policy acting for a batch of closed-loop sessions one
observation at a time (``LearnedPolicy.act_batch``) against one batched forward pass, which is faster but gives
chunks that differ from the single-frame ones in their last bits (and so made the oracle inexact).

    .venv/bin/python benchmarks/bench_policy_batch_invariance.py [--batch 15] [--repeats 20]

Both architectures at the quick profile's shapes (random weights: the cost does not depend on them), one torch
thread as the policy suites run them. Writes ``benchmarks/results/policy_batch_invariance.json``: milliseconds
per act for the batch, both ways, the largest difference between the batched and per-observation chunks, and the
machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np


def main() -> None:
    import torch

    from harness.config import load_profile
    from harness.policies.learned import LearnedPolicy, build_network

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=15, help="sessions per job (the quick profile's sessions_per_job)")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "policy_batch_invariance.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = load_profile("quick").policies
    vocabulary = [f"task {k}" for k in range(10)]
    frames = np.random.default_rng(0).integers(0, 256, (args.batch, 64, 64, 3), dtype=np.uint8)
    instructions = [vocabulary[k % 10] for k in range(args.batch)]
    out = {"batch": args.batch, "repeats": args.repeats, "threads": 1, "machine": platform.machine(),
           "cpus": os.cpu_count(), "architectures": {}}
    torch.manual_seed(0)
    for arch in ("bc-cnn", "alexnet-mlp"):
        policy = LearnedPolicy("bench@1", build_network(arch, cfg, 1, 10, 4, 4), arch, vocabulary, ("corner",), 64,
                               4, 4, threads=1)
        ids = torch.from_numpy(policy.instruction_ids(instructions))
        per_obs = policy.act_batch({"corner": frames}, instructions)  # also builds alexnet-mlp's trunk
        with torch.inference_mode():
            batched = policy._forward([torch.from_numpy(frames)], ids).numpy()
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            policy.act_batch({"corner": frames}, instructions)
        t_per_obs = (time.perf_counter() - t0) / args.repeats
        with torch.inference_mode():
            t0 = time.perf_counter()
            for _ in range(args.repeats):
                policy._forward([torch.from_numpy(frames)], ids)
            t_batched = (time.perf_counter() - t0) / args.repeats
        out["architectures"][arch] = {
            "per_observation_ms": round(1000 * t_per_obs, 2), "one_batch_ms": round(1000 * t_batched, 2),
            "max_abs_difference_batched_vs_per_observation": float(np.abs(batched - per_obs).max())}
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
