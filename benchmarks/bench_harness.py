"""Harness overhead per imagined frame, and LPIPS throughput through the metric against raw ``lpips`` calls.

1. Overhead: the controllability suite's rollouts (open loop, ground-truth chunks, third-person view) through
   ``harness.rollout.imagine`` — the code ``harness run`` uses — with the adapter wrapped in a timer. Overhead =
   wall time of the loop minus time inside ``start``/``step``/``end`` (episode reads, batching, validation,
   stacking), per imagined frame and as a share of the adapter's own time. Scoring is timed separately.
2. LPIPS: pairs/s of ``metrics.lpips_distance`` on uint8 frames against ``lpips.LPIPS.forward`` on the same
   frames already converted to [-1, 1] tensors, same backbone, same batch size, alternating rounds.

    .venv/bin/python benchmarks/bench_harness.py [--dataset DIR] [--profile quick] [--rollouts 40]

Writes ``benchmarks/results/harness_overhead.json``.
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

import metrics
from harness.config import load_profile
from harness.data.reader import DatasetReader
from harness.models import ADAPTERS
from harness.paths import default_dataset_dir
from harness.rollout import imagine
from harness.suites.base import SuiteContext
from harness.suites.controllability import ControllabilitySuite
from harness.world_model import WorldModel

OUT = Path(__file__).parent / "results" / "harness_overhead.json"


class Timed(WorldModel, abstract=True):
    """Delegates to ``inner`` and accumulates the seconds spent inside it."""

    def __init__(self, inner: WorldModel):
        self.inner, self.seconds = inner, 0.0
        self.name = inner.name

    def _t(self, fn, *a):
        t0 = time.perf_counter()
        out = fn(*a)
        self.seconds += time.perf_counter() - t0
        return out

    def capabilities(self):
        return self.inner.capabilities()

    def start(self, batch):
        return self._t(self.inner.start, batch)

    def step(self, actions):
        return self._t(self.inner.step, actions)

    def end(self):
        return self._t(self.inner.end)

    @property
    def result_key(self):
        return self.inner.result_key


def bench_overhead(reader, profile, n_rollouts: int) -> dict:
    net = metrics.lpips_net()
    third = "corner"
    ctx = SuiteContext(reader=reader, eval=profile.eval, env=reader.config["env"], third_person_view=third,
                       views=(third,), lpips=net, run_dir=Path("/tmp"), show_progress=False)
    suite = ControllabilitySuite()
    requests = suite.requests(ctx)[:n_rollouts]
    out = {}
    for name in ("copy-last", "oracle"):
        model = Timed(ADAPTERS.get(name)())
        frames, score_s = 0, 0.0
        t0 = time.perf_counter()
        for batch, outputs, episodes in imagine(model, requests, reader, (third,), profile.eval.chunk,
                                                profile.eval.batch_size, ctx.env):
            frames += sum(r.n_chunks for r in batch)
            s0 = time.perf_counter()
            suite.score(ctx, batch, outputs, episodes)
            score_s += time.perf_counter() - s0
        loop = time.perf_counter() - t0 - score_s
        overhead = loop - model.seconds
        out[name] = {"rollouts": len(requests), "imagined_frames": frames,
                     "adapter_seconds": round(model.seconds, 3), "harness_seconds": round(overhead, 3),
                     "harness_ms_per_frame": round(1e3 * overhead / frames, 4),
                     "adapter_ms_per_frame": round(1e3 * model.seconds / frames, 4),
                     "overhead_share_of_adapter_time": round(overhead / model.seconds, 4),
                     "scoring_ms_per_frame": round(1e3 * score_s / frames, 3)}
        getattr(model.inner, "close", lambda: None)()
        print(name, out[name])
    return out


def bench_lpips(resolution: int, batch: int = 64, rounds: int = 30) -> dict:
    net = metrics.lpips_net()
    rng = np.random.default_rng(0)
    x = rng.integers(0, 256, (batch, resolution, resolution, 3), dtype=np.uint8)
    y = np.clip(x.astype(np.int16) + rng.integers(-20, 21, x.shape), 0, 255).astype(np.uint8)
    tx = torch.from_numpy(x).permute(0, 3, 1, 2).float() / 127.5 - 1
    ty = torch.from_numpy(y).permute(0, 3, 1, 2).float() / 127.5 - 1
    ours, raw = [], []
    metrics.lpips_distance(x, y, net=net, batch_size=batch)
    with torch.inference_mode():
        net.model(tx, ty)
    for _ in range(rounds):  # alternate so load changes hit both alike
        t0 = time.perf_counter()
        metrics.lpips_distance(x, y, net=net, batch_size=batch)
        ours.append(batch / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        with torch.inference_mode():
            net.model(tx, ty)
        raw.append(batch / (time.perf_counter() - t0))
    return {"resolution": resolution, "batch": batch, "rounds": rounds, "backbone": net.name,
            "metric_pairs_per_s_median": round(float(np.median(ours)), 1),
            "raw_lpips_pairs_per_s_median": round(float(np.median(raw)), 1),
            "ratio_median": round(float(np.median(ours) / np.median(raw)), 3),
            "raw_includes": "lpips.LPIPS.forward on [-1, 1] float tensors prepared outside the timing",
            "metric_includes": "uint8 (N, H, W, 3) -> tensors, forward, numpy result"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--dataset", help="dataset dir (default: the profile's cached one)")
    ap.add_argument("--rollouts", type=int, default=40)
    args = ap.parse_args()
    profile = load_profile(args.profile)
    data = Path(args.dataset) if args.dataset else default_dataset_dir(profile.data)
    reader = DatasetReader(data, verify=False)
    result = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                    "device": "cpu"},
        "profile": args.profile, "dataset": str(data), "recipe_hash": reader.recipe_hash,
        "resolution": reader.resolution, "chunk": profile.eval.chunk, "batch_size": profile.eval.batch_size,
        "overhead": bench_overhead(reader, profile, args.rollouts),
        "lpips": [bench_lpips(reader.resolution), bench_lpips(128, batch=32, rounds=15)],
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["lpips"], indent=1))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
