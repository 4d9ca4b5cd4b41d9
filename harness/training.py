"""Training trainable adapters: ``harness train --model M`` and the implicit step of ``harness run``.

A checkpoint directory is keyed by (model, profile, dataset recipe hash) (``harness.paths.checkpoint_dir``). The
adapter's ``train`` writes safetensors + JSON config there and may resume from what it finds; the harness
writes ``complete.json`` only after ``train`` returns, so a killed training is resumed, never mistaken for a
finished one.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

from harness.world_model import LoadContext, WorldModel

COMPLETE = "complete.json"


def config_changes(current: dict, recorded: dict, resumable) -> str:
    """The keys outside ``resumable`` whose values differ between a recorded training config and the current
    one (both as JSON reads them back), as ``"key: recorded -> current, ..."``; "" when none differ. Every
    trainer refuses a resume under such changes, naming them with this."""
    changed = sorted(k for k in set(current) | set(recorded)
                     if k not in resumable and current.get(k) != recorded.get(k))
    return ", ".join(f"{k}: {recorded.get(k)!r} -> {current.get(k)!r}" for k in changed)


def is_trained(checkpoint_dir: Path | None) -> bool:
    return checkpoint_dir is not None and (Path(checkpoint_dir) / COMPLETE).exists()


def train_model(cls: type[WorldModel], ctx: LoadContext, resume: bool = True, show_progress: bool = True,
                say=print) -> dict:
    """Train ``cls`` into ``ctx.checkpoint_dir`` and mark it complete; returns the adapter's summary."""
    ckpt = Path(ctx.checkpoint_dir)
    ckpt.mkdir(parents=True, exist_ok=True)
    (ckpt / COMPLETE).unlink(missing_ok=True)
    say(f"training {cls.name} (profile {ctx.profile.name}, dataset recipe {ctx.recipe_hash}) into {ckpt}"
        + (" — resuming from its last checkpoint" if resume and any(ckpt.iterdir()) else ""))
    t0 = time.time()
    summary = cls.train(ctx, resume=resume, show_progress=show_progress) or {}
    summary = {"model": cls.name, "profile": ctx.profile.name, "recipe_hash": ctx.recipe_hash,
               "seconds_this_call": round(time.time() - t0, 2), **summary}
    tmp = ckpt / (COMPLETE + ".tmp")
    tmp.write_text(json.dumps(summary, indent=1, default=str) + "\n")
    tmp.replace(ckpt / COMPLETE)
    say(f"trained {cls.name} in {summary['seconds_this_call']:.0f} s: {ckpt}")
    return summary


def ensure_trained(cls: type[WorldModel], ctx: LoadContext, show_progress: bool = True, say=print) -> LoadContext:
    """The context to load ``cls`` from, training it first when no finished checkpoint exists (saying so)."""
    if not cls.trainable:
        return replace(ctx, checkpoint_dir=None)
    if not is_trained(ctx.checkpoint_dir):
        say(f"{cls.name}: no finished checkpoint for profile {ctx.profile.name} and dataset recipe {ctx.recipe_hash}; "
            "training one first")
        train_model(cls, ctx, resume=True, show_progress=show_progress, say=say)
    return ctx
