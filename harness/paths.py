"""Where things live on disk by default: one place, so the CLI, the runner and the docs agree.

``$HARNESS_CACHE`` (default ``~/.cache/dworldeval-harness``) holds datasets keyed by their config hash and
checkpoints keyed by model, profile and dataset recipe hash; run directories default to ``./runs/``.
"""

from __future__ import annotations

import os
from pathlib import Path

DATASETS = "datasets"
CHECKPOINTS = "checkpoints"
RUNS = "runs"


def default_cache() -> Path:
    return Path(os.environ.get("HARNESS_CACHE", Path.home() / ".cache" / "dworldeval-harness"))


def default_dataset_dir(cfg) -> Path:
    return default_cache() / DATASETS / f"{cfg.env}-{cfg.recipe_hash()}"


def checkpoint_dir(model: str, profile: str, recipe_hash: str) -> Path:
    """A checkpoint is keyed by the dataset manifest's hash, so a changed dataset is never silently reused."""
    return default_cache() / CHECKPOINTS / model / f"{profile}-{recipe_hash}"


def default_run_dir(suite: str, env: str, profile: str) -> Path:
    return Path(RUNS) / f"{suite}-{env}-{profile}"
