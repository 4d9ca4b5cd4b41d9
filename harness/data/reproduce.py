"""Regenerate a few planned episodes of a profile's dataset and print their array digests, with a fingerprint of
the BLAS kernel this process runs: the worker of ``tests/test_reproducibility.py``, which runs it under two
OpenBLAS kernel choices and compares both with the shipped checkpoints' dataset record.

    python -m harness.data.reproduce --profile quick EPISODE_ID [EPISODE_ID ...]   # JSON on stdout
"""

from __future__ import annotations

import argparse
import hashlib
import json

import numpy as np


def blas_fingerprint() -> str:
    """Which summation order (and FMA use) this process's BLAS ``ddot`` has: the norms of fixed random 3-vectors
    through ``np.linalg.norm`` (BLAS), hashed. Kernels that order or fuse the sum differently give another value."""
    vectors = np.random.default_rng(0).normal(size=(256, 3)) * 0.05
    norms = np.array([np.linalg.norm(v) for v in vectors])
    return hashlib.sha256(norms.tobytes()).hexdigest()[:16]


def main(argv: list[str] | None = None) -> None:
    from harness.config import data_config_for, load_profile
    from harness.data.generate import planned_episode_digests

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--profile", default="quick")
    p.add_argument("episodes", nargs="+")
    args = p.parse_args(argv)
    cfg = data_config_for(load_profile(args.profile))
    digests = planned_episode_digests(cfg, args.episodes)
    print(json.dumps({"blas_fingerprint": blas_fingerprint(), "recipe_hash": cfg.recipe_hash(), "digests": digests}))


if __name__ == "__main__":
    main()
