"""Input validation shared by the metric functions: every error names the argument and what was expected."""

from __future__ import annotations

import numpy as np


def _describe(a) -> str:
    if isinstance(a, np.ndarray):
        return f"shape {a.shape}, dtype {a.dtype}"
    return f"type {type(a).__name__}"


def check_frames(name: str, a, n: int | None = None) -> np.ndarray:
    """Check that ``a`` is a uint8 numpy array (N, H, W, 3) (``N == n`` if given) and return it.

    Raises ``ValueError`` naming ``name``, the actual shape/dtype and the expected ones.
    """
    want = f"a numpy uint8 array of shape ({'N' if n is None else n}, H, W, 3)"
    if not isinstance(a, np.ndarray) or a.dtype != np.uint8 or a.ndim != 4 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected {want} (RGB frames, channels last), got {_describe(a)}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name}: expected {want}, got shape {a.shape}")
    return a


def check_pair(xname: str, x, yname: str, y) -> tuple[np.ndarray, np.ndarray]:
    """Check two frame arrays (see :func:`check_frames`) of identical shape."""
    check_frames(xname, x)
    check_frames(yname, y)
    if x.shape != y.shape:
        raise ValueError(f"{xname} and {yname}: expected the same shape, got {x.shape} and {y.shape}")
    return x, y


def check_list(name: str, a) -> list:
    if not isinstance(a, (list, tuple)):
        raise ValueError(f"{name}: expected a list of per-episode arrays, got {_describe(a)}")
    return list(a)


def check_batch_size(batch_size) -> int:
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ValueError(f"batch_size: expected a positive int, got {batch_size!r}")
    return int(batch_size)


def as_vector(name: str, a) -> np.ndarray:
    """``a`` as a 1-D float64 array; ``ValueError`` naming ``name`` if it is not 1-D."""
    v = np.asarray(a, dtype=np.float64)
    if v.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D sequence of numbers, got shape {v.shape}")
    return v


def as_pair_vectors(real, imagined) -> tuple[np.ndarray, np.ndarray]:
    """``real`` and ``imagined`` success rates as 1-D float64 arrays of equal length (one entry per policy)."""
    r, s = as_vector("real", real), as_vector("imagined", imagined)
    if r.shape != s.shape:
        raise ValueError(
            f"real and imagined: expected one entry per policy in both (equal lengths), got {r.size} and {s.size}"
        )
    return r, s
