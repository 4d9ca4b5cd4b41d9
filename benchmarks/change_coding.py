"""Change coding at quick (Meta-World): code flicker and the ceilings of each representation in the suites.

    .venv/bin/python benchmarks/change_coding.py train --out DIR [--set KEY=VALUE ...] [--seconds S]
    .venv/bin/python benchmarks/change_coding.py flicker [--change-tokenizer DIR]
    .venv/bin/python benchmarks/change_coding.py errors --change-tokenizer DIR [--tag T]
    .venv/bin/python benchmarks/change_coding.py suite --suite sensitivity [--change-tokenizer DIR] [--tag T]
        [--models oracle,copy-last,dworldeval,...]

``train``: a change tokenizer variant on the quick dataset, as ``harness train`` trains dworldeval's (the quick
profile's ``[models.dworldeval]`` values), with ``--set`` overriding ``ChangeTokenizerConfig`` fields (e.g.
``lfq_bits=14``); resumes from ``--out``; its summary (held-out PSNR/LPIPS) lands there.

``flicker``: over every chunk boundary (t, t + Δ) of the test split, both views, the share of cells that a
representation marks changed although their pixels and those of their one-cell neighbourhood are identical
(``adapters.change_coding.flicker``): dworldeval's frame tokenizer (a changed code), the baselines' VAE (a decoded
change of at least CHANGE_THRESHOLD grey levels, at its 4-pixel latent cell) and, with ``--change-tokenizer``, the
change tokenizer (a non-NULL cell; NULL is decided from the pixels, so its flicker is 0 by construction). The
frame tokenizer and VAE are the shipped quick checkpoints'. Writes ``results/change_coding/flicker.json``.

``errors``: where a change tokenizer's ΔLPIPS error comes from (``error_split``), into
``results/change_coding/error_split[_<tag>].json``.

``suite``: the suite with the oracle, copy-last, dworldeval and worldgym rows, so every ceiling row comes with them
(tokenized-oracle and [residual], vae-oracle and [residual]); ``--change-tokenizer`` adds
tokenized-oracle[change] of that change tokenizer. Writes every entry of every row, with its interval, to
``results/change_coding/<suite>[_<tag>].json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
OUT = ROOT / "results" / "change_coding"
CHANGE_TOKENIZER_ENV = "HARNESS_BENCH_CHANGE_TOKENIZER"


def shipped(model: str) -> Path:
    from harness.config import data_config_for, load_profile

    recipe = data_config_for(load_profile("quick")).recipe_hash()
    return ROOT.parent / "adapters" / "reference_checkpoints" / model / f"quick-{recipe}"


def flicker(change_dir: Path | None) -> dict:
    from adapters import change_coding as cc
    from adapters.dworldeval.model import DWorldEvalModel
    from adapters.latent_diffusion.vae import ConvVAE
    from harness.config import data_config_for, load_profile
    from harness.paths import default_dataset_dir
    from harness.data.reader import DatasetReader

    prof = load_profile("quick")
    reader = DatasetReader(default_dataset_dir(data_config_for(prof)))
    d = prof.eval.chunk
    dw = DWorldEvalModel.load(shipped("dworldeval"), with_weights=False)
    vae = ConvVAE.load(shipped("worldgym") / "vae")
    change = None
    if change_dir:
        from adapters.dworldeval.change_tokenizer import ChangeTokenizer

        change = ChangeTokenizer.load(change_dir)
    rows: dict = {}
    for v in reader.views:
        pairs = []
        for ref in sorted(reader.episodes(split="test"), key=lambda r: r.episode_id):
            f = reader.load_episode(ref, views=(v,)).frames[v]
            starts = np.arange(0, len(f) - d, d)
            pairs.append((f[starts], f[starts + d]))
        a = np.concatenate([p[0] for p in pairs])
        b = np.concatenate([p[1] for p in pairs])
        grid = dw.image.tokens_shape(reader.resolution)
        ca = dw.encode_frames(a).reshape(-1, *grid)
        cb = dw.encode_frames(b).reshape(-1, *grid)
        rows.setdefault("frame tokenizer (8-px cells, a changed code)", {})[v] = cc.flicker(ca != cb, a, b, dw.image.downsample)
        change_px = cc.decoded_change(vae.decode(vae.encode(b)), vae.decode(vae.encode(a)))
        marked = cc.cells_of((np.abs(change_px) >= cc.CHANGE_THRESHOLD).any(-1), vae.factor)
        rows.setdefault(f"VAE ({vae.factor}-px cells, a decoded change >= {cc.CHANGE_THRESHOLD} levels)", {})[v] = \
            cc.flicker(marked, a, b, vae.factor)
        if change is not None:
            ids = change.encode(b, a)
            rows.setdefault("change tokenizer (8-px cells, not NULL)", {})[v] = \
                cc.flicker(ids != change.null_id, a, b, change.downsample)
    return {"chunk": d, "pairs_per_view": int(len(a)), "dataset": reader.recipe_hash, "representations": rows,
            "checkpoints": {"dworldeval": str(shipped("dworldeval").relative_to(ROOT.parent)),
                            "vae": str((shipped("worldgym") / "vae").relative_to(ROOT.parent)),
                            "change_tokenizer": str(change_dir) if change_dir else None}}


def error_split(change_dir: Path, windows: int = 160) -> dict:
    """Where a change tokenizer's ΔLPIPS error comes from, on moving corner windows (t, t + Δ) of the test split
    (every 3rd episode, every 12th frame): its output; the true pixels in the cells it codes (what NULL costs);
    its residual values under the true pixel gate; the true values where its own gate opens; the gate's
    precision and recall against the pixels that moved by >= CHANGE_THRESHOLD levels."""
    import torch

    import metrics
    from adapters import change_coding as cc
    from adapters.dworldeval.change_tokenizer import ChangeTokenizer
    from adapters.dworldeval.image_tokenizer import _to_float
    from harness.config import data_config_for, load_profile
    from harness.data.reader import DatasetReader
    from harness.paths import default_dataset_dir

    prof = load_profile("quick")
    reader = DatasetReader(default_dataset_dir(data_config_for(prof)))
    d, view = prof.eval.chunk, "corner"
    tok, net = ChangeTokenizer.load(change_dir), metrics.lpips_net()
    a, b = [], []
    for ref in sorted(reader.episodes(split="test"), key=lambda r: r.episode_id)[::3]:
        f = reader.load_episode(ref, views=(view,)).frames[view]
        for t in range(0, len(f) - d, 12):
            if metrics.motion_rms(f[[t, t + d]])[0] >= metrics.MOTION_RMS_THRESHOLD:
                a.append(f[t])
                b.append(f[t + d])
    a, b = np.stack(a[:windows]), np.stack(b[:windows])

    def dl(pred):
        return float(metrics.delta_lpips_between(pred, a, b, a, net=net).mean())

    moved = cc.changed_pixels(a, b)
    coded = cc.upsample(cc.cells_of(moved, tok.downsample), tok.downsample)
    out = {"windows": len(a), "view": view, "chunk": d, "change_tokenizer": str(change_dir),
           "tokenizer": dl(tok.decode(tok.encode(b, a), a)), "true_pixels_in_coded_cells": dl(np.where(coded[..., None], b, a))}
    if tok.cfg.pixel_gate:
        with torch.inference_mode():
            t_, r_ = _to_float(b), _to_float(a)
            z, null = tok.code(t_, r_)
            rec = tok._decode(torch.where(z > 0, 1.0, -1.0), null, r_, moved=torch.from_numpy(moved[:, None].astype(np.float32)))
            opened = (tok.gate_logit >= 0)[:, 0].numpy() & coded
        out["its_values_true_gate"] = dl(((rec.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8).permute(0, 2, 3, 1).numpy())
        out["true_values_its_gate"] = dl(np.where(opened[..., None], b, a))
        out["gate_precision"] = float((opened & moved).sum() / max(int(opened.sum()), 1))
        out["gate_recall"] = float((opened & moved).sum() / max(int(moved.sum()), 1))
    return out


def train_variant(out: Path, overrides: list[str], seconds: float | None) -> dict:
    import dataclasses

    from adapters.dworldeval.change_tokenizer import ChangeTokenizerConfig, train_change_tokenizer
    from harness.config import data_config_for, load_profile
    from harness.data.reader import DatasetReader
    from harness.paths import default_dataset_dir

    prof = load_profile("quick")
    cfg = prof.model_config("dworldeval")
    base = ChangeTokenizerConfig(channels=cfg.tokenizer_channels, res_blocks=cfg.tokenizer_res_blocks,
                                 lfq_bits=cfg.change_lfq_bits, entropy_weight=cfg.tokenizer_entropy_weight,
                                 changed_pixel_weight=cfg.change_pixel_weight, unroll=cfg.change_unroll,
                                 lr=cfg.tokenizer_lr, batch_size=cfg.tokenizer_batch_size,
                                 steps=cfg.change_tokenizer_steps, seed=cfg.seed)
    fields = {f.name: f.type for f in dataclasses.fields(base)}
    changes = {}
    for item in overrides:
        key, _, value = item.partition("=")
        if key not in fields:
            raise SystemExit(f"--set {item}: {key!r} is not a ChangeTokenizerConfig field ({', '.join(fields)})")
        changes[key] = json.loads(value)
    reader = DatasetReader(default_dataset_dir(data_config_for(prof)))
    return train_change_tokenizer(reader, dataclasses.replace(base, **changes), out, reader.views,
                                  (cfg.chunk_min, cfg.chunk_max), prof.eval.chunk, show_progress=False,
                                  time_budget_s=seconds or cfg.change_tokenizer_seconds)


def register_change_oracle() -> None:
    """tokenized-oracle[change] as a model of its own (it normally comes with a dworldeval trained on change
    tokens), reading the change tokenizer named by CHANGE_TOKENIZER_ENV."""
    from adapters.dworldeval.change_tokenizer import ChangeTokenizer
    from adapters.dworldeval.reference import ChangeTokenizedOracleAdapter
    from harness.models import ADAPTERS

    class BenchChangeOracle(ChangeTokenizedOracleAdapter):
        @classmethod
        def load(cls, ctx):
            return cls(ChangeTokenizer.load(os.environ[CHANGE_TOKENIZER_ENV]), ctx.resolution)

    ADAPTERS.register(ChangeTokenizedOracleAdapter.name, BenchChangeOracle)


def suite(name: str, change_dir: Path | None, tag: str, models: list[str] | None = None,
          checkpoints: dict[str, str] | None = None) -> dict:
    from harness.results import RunResult
    from harness.runner import run_suite
    from reports import build_report

    models = list(models or ["oracle", "copy-last", "dworldeval", "worldgym"])
    if change_dir:
        os.environ[CHANGE_TOKENIZER_ENV] = str(change_dir)
        register_change_oracle()
        models.append("tokenized-oracle")
    out = Path("runs") / "change-coding" / f"{name}{'-' + tag if tag else ''}"
    t0 = time.time()
    build_report(run_suite(name, models=models, profile="quick", out=out, show_progress=False, overwrite=True,
                           checkpoints=checkpoints))
    res = RunResult.load(out)
    tokenizer = None
    if change_dir and (change_dir / "change_tokenizer_summary.json").is_file():
        tokenizer = json.loads((change_dir / "change_tokenizer_summary.json").read_text())
    from harness.paths import checkpoint_dir

    trained = {}  # the training summaries of the cache's learned models this run scored
    for model in models:
        path = checkpoint_dir(model, "quick", res.dataset["recipe_hash"]) / "train_summary.json"
        if model in res.models and path.is_file():
            trained[model] = json.loads(path.read_text())
    if tokenizer is None and "change_tokenizer" in trained.get("dworldeval", {}):
        tokenizer = trained["dworldeval"]["change_tokenizer"]
    return {"suite": name, "change_tokenizer_summary": tokenizer, "train_summaries": trained, "run_dir": str(out), "seconds": round(time.time() - t0, 1),
            "change_tokenizer": str(change_dir) if change_dir else None, "metric_backbone": res.metric_backbone,
            "models": {k: {"display_name": m.display_name,
                           "metrics": {e: {"value": x.value, "ci_low": x.ci_low, "ci_high": x.ci_high, "n": x.n,
                                           "labels": x.labels} for e, x in m.metrics.items()}}
                       for k, m in res.models.items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=("train", "flicker", "suite", "errors"))
    p.add_argument("--out", type=Path, help="train: the variant's directory")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="train: a ChangeTokenizerConfig field (JSON value), e.g. lfq_bits=14")
    p.add_argument("--seconds", type=float, help="train: the time budget (default: the quick profile's)")
    p.add_argument("--suite", default="sensitivity")
    p.add_argument("--change-tokenizer", type=Path)
    p.add_argument("--tag", default="")
    p.add_argument("--checkpoint", action="append", default=[], metavar="NAME=DIR",
                   help="score this checkpoint for NAME (e.g. the earlier frame-token dworldeval)")
    p.add_argument("--models", help="comma-separated models of the suite run (default: oracle, copy-last, "
                   "dworldeval, worldgym)")
    a = p.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    if a.what == "train":
        if a.out is None:
            raise SystemExit("train: --out DIR is required")
        doc = train_variant(a.out, a.set, a.seconds)
        print(json.dumps(doc["per_view"], indent=1))
        return
    if a.what == "flicker":
        doc, dest = flicker(a.change_tokenizer), OUT / "flicker.json"
    elif a.what == "errors":
        doc, dest = error_split(a.change_tokenizer), OUT / f"error_split{'_' + a.tag if a.tag else ''}.json"
    else:
        doc = suite(a.suite, a.change_tokenizer, a.tag, a.models.split(",") if a.models else None,
                    dict(c.split("=", 1) for c in a.checkpoint) or None)
        dest = OUT / f"{a.suite}{'_' + a.tag if a.tag else ''}.json"
    dest.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    print(f"wrote {dest}")


if __name__ == "__main__":
    main()
