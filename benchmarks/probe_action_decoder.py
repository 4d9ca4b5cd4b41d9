"""Does a network that sees the action directly learn to follow it? A one-chunk probe (not a world model of the paper).

    .venv/bin/python benchmarks/probe_action_decoder.py [--seconds 600] [--threads 1]

Every learned model of the harness scores a sensitivity gap near 0 (its frames hardly follow its actions): its
actions reach the frame only through a denoiser or a token transformer. Delta-IRIS puts the action into the
image decoder itself: the decoder reconstructs o_{t+Δ} from o_t and the action chunk, and the tokens carry only
what those two do not determine. This probe measures the first half of that design alone, on the quick
dataset's train split: a small U-Net regresses the change o_{t+Δ} − o_t of the third-person view from o_t, the
proprio at t and the action chunk (broadcast as input planes and, through FiLM, into every stage), with the
changed pixels weighted up. Meta-World's dynamics are deterministic given the simulator state, so a regression
can in principle follow the actions exactly; no tokens, no noise, no memory.

It is then registered as an adapter (``probe-action-decoder``) and scored by the sensitivity suite beside the
oracle and copy-last (quick, Meta-World, the suite's 64 windows), so its gap is the suite's own number. Writes
``benchmarks/results/probe_action_decoder.json``: the training log and every sensitivity entry with its interval.
The weights go to ``$HARNESS_CACHE/probe-action-decoder/`` (safetensors + JSON); a second call with the same
settings scores them again without training.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from harness.world_model import Capabilities, Prediction, RolloutStart, WorldModel

ROOT = Path(__file__).resolve().parent
OUT = ROOT / "results" / "probe_action_decoder.json"
NAME = "probe-action-decoder"
CHANGED = 8 / 255  # a pixel whose value moves at least this much between o_t and o_{t+Δ} counts as changed
CHANGED_WEIGHT = 10.0  # loss weight of a changed pixel (a static one: 1); the arm is a few percent of the frame


class Film(nn.Module):
    def __init__(self, cond: int, ch: int) -> None:
        super().__init__()
        self.lin = nn.Linear(cond, 2 * ch)
        nn.init.zeros_(self.lin.weight)
        nn.init.zeros_(self.lin.bias)

    def forward(self, x, c):
        g, b = self.lin(c).chunk(2, dim=1)
        return x * (1 + g[:, :, None, None]) + b[:, :, None, None]


class Block(nn.Module):
    def __init__(self, cin: int, cout: int, cond: int) -> None:
        super().__init__()
        self.c1, self.c2 = nn.Conv2d(cin, cout, 3, padding=1), nn.Conv2d(cout, cout, 3, padding=1)
        self.n1, self.n2 = nn.GroupNorm(8, cout), nn.GroupNorm(8, cout)
        self.film = Film(cond, cout)

    def forward(self, x, c):
        x = F.silu(self.n1(self.c1(x)))
        return F.silu(self.film(self.n2(self.c2(x)), c))


class ActionDecoder(nn.Module):
    """(o_t, proprio_t, a[t:t+Δ]) -> o_{t+Δ} − o_t, at 64² (frames in [-1, 1]). A light full-resolution stem and
    skip, the conditioned blocks at 32², 16² and 8² (on 2 CPU cores the full-resolution blocks cost the most)."""

    def __init__(self, action_dim: int, chunk: int, proprio_dim: int, width: int = 32) -> None:
        super().__init__()
        self.planes = action_dim * chunk
        cond = self.planes + proprio_dim
        self.cond = nn.Sequential(nn.Linear(cond, 128), nn.SiLU(), nn.Linear(128, 128))
        w = (width, 2 * width, 3 * width)
        self.stem = nn.Conv2d(3 + self.planes, 16, 3, padding=1)
        self.down = nn.ModuleList([Block(16, w[0], 128), Block(w[0], w[1], 128), Block(w[1], w[2], 128)])
        self.up = nn.ModuleList([Block(w[2] + w[1], w[1], 128), Block(w[1] + w[0], w[0], 128)])
        self.head = nn.Conv2d(w[0] + 16, 16, 3, padding=1)
        self.out = nn.Conv2d(16, 3, 3, padding=1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, frame, actions, proprio):
        b, _, h, w = frame.shape
        flat = actions.reshape(b, -1)
        c = self.cond(torch.cat([flat, proprio], dim=1))
        full = F.silu(self.stem(torch.cat([frame, flat[:, :, None, None].expand(b, self.planes, h, w)], dim=1)))
        x, skips = F.avg_pool2d(full, 2), []
        for i, blk in enumerate(self.down):
            x = blk(x, c)
            if i < len(self.down) - 1:
                skips.append(x)
                x = F.avg_pool2d(x, 2)
        for blk in self.up:
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            x = blk(torch.cat([x, skips.pop()], dim=1), c)
        x = F.interpolate(x, scale_factor=2, mode="nearest")
        return self.out(F.silu(self.head(torch.cat([x, full], dim=1))))


def windows(reader, view: str, chunk: int, split: str):
    """Every (o_t, proprio_t, a[t:t+Δ], o_{t+Δ}) of a split, t at every step."""
    frames, targets, acts, props = [], [], [], []
    for ref in reader.episodes(split=split):
        ep = reader.load_episode(ref, views=(view,))
        f = ep.frames[view]
        for t in range(0, len(ep.actions) - chunk + 1):
            frames.append(f[t])
            targets.append(f[t + chunk])
            acts.append(ep.actions[t:t + chunk])
            props.append(ep.proprio[t])
    return (np.stack(frames), np.stack(targets), np.stack(acts).astype(np.float32),
            np.stack(props).astype(np.float32))


def to_unit(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(x).permute(0, 3, 1, 2).float() / 127.5 - 1.0


def train(reader, view: str, chunk: int, seconds: float, seed: int, updates: int = 0,
          say=print) -> tuple[ActionDecoder, dict]:
    """Until ``seconds`` of wall clock, or, with ``updates``, that many updates (the schedule on updates: a
    replicate that makes the same number of updates as a time-capped run, whatever else the machine runs)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    f0, f1, acts, props = windows(reader, view, chunk, "train")
    v0, v1, vacts, vprops = windows(reader, view, chunk, "val")
    mean, std = props.mean(0), props.std(0) + 1e-6
    net = ActionDecoder(acts.shape[-1], chunk, props.shape[-1])
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-4)
    say(f"probe: {len(f0)} train windows, {len(v0)} val; {sum(p.numel() for p in net.parameters())} parameters")

    def loss_of(a, b, ac, pr, shuffled: bool = False):
        x, y = to_unit(a), to_unit(b)
        ac = torch.from_numpy(ac)
        if shuffled:
            ac = ac[torch.randperm(len(ac))]
        pred = net(x, ac, torch.from_numpy((pr - mean) / std))
        change = y - x
        weight = 1 + (CHANGED_WEIGHT - 1) * (change.abs().amax(1, keepdim=True) > 2 * CHANGED).float()
        return ((pred - change) ** 2 * weight).mean()

    def val(shuffled: bool = False) -> float:
        with torch.no_grad():
            g = torch.Generator().manual_seed(0)
            idx = torch.randperm(len(v0), generator=g)[:512].numpy()
            torch.manual_seed(1)
            return float(loss_of(v0[idx], v1[idx], vacts[idx], vprops[idx], shuffled))

    log, step, t0, batch = [], 0, time.time(), 32
    while (step < updates) if updates else (time.time() - t0 < seconds):
        frac = step / updates if updates else (time.time() - t0) / seconds
        for g in opt.param_groups:
            g["lr"] = 1e-3 * (0.5 * (1 + math.cos(math.pi * frac)) if step > 100 else (step + 1) / 100)
        idx = rng.integers(0, len(f0), batch)
        loss = loss_of(f0[idx], f1[idx], acts[idx], props[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 250 == 0:
            own, other = val(), val(shuffled=True)
            log.append({"step": step, "seconds": round(time.time() - t0, 1),
                        "train": round(float(loss.detach()), 5), "val_own": round(own, 5),
                        "val_shuffled": round(other, 5)})
            say(f"probe: {log[-1]}")
    log.append({"step": step, "seconds": round(time.time() - t0, 1), "val_own": round(val(), 5),
                "val_shuffled": round(val(shuffled=True), 5)})
    return net, {"updates": step, "log": log, "proprio_mean": mean.tolist(), "proprio_std": std.tolist(),
                 "train_windows": len(f0)}


class ProbeAdapter(WorldModel):
    """The probe as a one-view world model: each step adds the regressed change to its own last frame."""

    name = NAME
    net: ActionDecoder | None = None
    meta: dict = {}
    view = "corner"

    def capabilities(self) -> Capabilities:
        return Capabilities(views=(self.view,), progress=False, memory=False, language=False,
                            chunk_lengths=(self.meta["chunk"], self.meta["chunk"]))

    def start(self, batch: RolloutStart) -> None:
        self.ids = list(batch.session_ids)
        self.frame = to_unit(batch.frames[self.view])
        mean, std = np.asarray(self.meta["proprio_mean"]), np.asarray(self.meta["proprio_std"])
        self.proprio = torch.from_numpy(((batch.proprio - mean) / std).astype(np.float32))

    def step(self, actions: np.ndarray) -> Prediction:
        with torch.no_grad():
            self.frame = (self.frame + self.net(self.frame, torch.from_numpy(actions), self.proprio)).clamp(-1, 1)
        out = ((self.frame + 1) * 127.5).round().clamp(0, 255).byte().permute(0, 2, 3, 1).numpy()
        return Prediction(session_ids=self.ids, frames={self.view: out})


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=1200.0, help="training wall-clock cap")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--updates", type=int, default=0, help="train for this many updates instead of --seconds")
    p.add_argument("--policy-eval", action="store_true", help="also rank the profile's policies in closed loop "
                   "through the probe (the common judge on its final frames)")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    from safetensors.torch import load_file, save_file

    from harness.config import data_config_for, load_profile
    from harness.data.reader import DatasetReader
    from harness.models import ADAPTERS
    from harness.paths import default_cache, default_dataset_dir
    from harness.results import RunResult
    from harness.runner import git_hash, run_suite

    prof = load_profile("quick")
    dataset = default_dataset_dir(data_config_for(prof))
    reader = DatasetReader(dataset)
    chunk, view = prof.eval.chunk, "corner"
    budget = f"u{a.updates}" if a.updates else f"s{a.seconds:g}"
    ckpt = default_cache() / NAME / f"{reader.recipe_hash}-{budget}-seed{a.seed}"
    # the first run's file keeps its name; every other setting gets one of its own
    out = OUT if (budget, a.seed) == ("s1200", 0) else OUT.with_name(f"{OUT.stem}_{budget}_seed{a.seed}.json")
    if (ckpt / "model.json").exists():
        meta = json.loads((ckpt / "model.json").read_text())
        net = ActionDecoder(meta["action_dim"], chunk, meta["proprio_dim"])
        net.load_state_dict(load_file(str(ckpt / "model.safetensors")))
    else:
        t0 = time.time()
        net, meta = train(reader, view, chunk, a.seconds, a.seed, a.updates)
        meta.update(chunk=chunk, action_dim=int(reader.load_episode(reader.episodes(split="train")[0],
                                                                     views=()).actions.shape[-1]),
                    proprio_dim=len(meta["proprio_mean"]), train_seconds=round(time.time() - t0, 1),
                    changed_weight=CHANGED_WEIGHT, threads=a.threads, seed=a.seed)
        ckpt.mkdir(parents=True, exist_ok=True)
        save_file(net.state_dict(), str(ckpt / "model.safetensors"))
        (ckpt / "model.json").write_text(json.dumps(meta, indent=1) + "\n")
    meta["chunk"] = chunk
    net.eval()
    ProbeAdapter.net, ProbeAdapter.meta = net, meta
    ADAPTERS.register(NAME, ProbeAdapter)
    run = run_suite("sensitivity", models=[NAME, "oracle", "copy-last"], profile=prof, dataset=dataset,
                    out=default_cache() / NAME / "sensitivity" / ckpt.name, show_progress=False, overwrite=True)
    res = RunResult.load(run)
    rows = {key: {k: {"value": m.value, "ci": [m.ci_low, m.ci_high], "n": m.n, "labels": m.labels}
                  for k, m in mr.metrics.items()} for key, mr in res.models.items()}
    doc = {"what": "probe: a U-Net regressing o_{t+Δ} − o_t from o_t, proprio and the action chunk (quick, "
                   "Meta-World, corner, 64²), scored by the sensitivity suite",
           "git": git_hash(), "dataset": reader.recipe_hash, "metric_backbone": res.metric_backbone,
           "training": {k: v for k, v in meta.items() if k not in ("proprio_mean", "proprio_std")},
           "sensitivity": rows}
    if a.policy_eval:
        from harness.policy_eval.runner import run_policy_suite

        run = run_policy_suite("policy-eval", models=[NAME], profile=prof, dataset=dataset, show_progress=False,
                               out=default_cache() / NAME / "policy-eval" / ckpt.name, overwrite=True)
        res = RunResult.load(run)
        doc["policy_eval"] = {"run_dir": str(run), "judge": res.models[NAME].progress_judge,
                              "metrics": {k: {"value": m.value, "ci": [m.ci_low, m.ci_high], "n": m.n,
                                              "labels": m.labels}
                                          for k, m in res.models[NAME].metrics.items()}}
    out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
