"""Action corruption for the action-shuffle sanity check (App. B).

Chunks are per-episode float arrays ``(K_i, Δ, A)``: K_i chunks of Δ actions of dimension A. Episodes have
different lengths, so a chunk taken from another episode ``j`` at position ``k`` is its chunk ``k mod K_j``
(wrapping around a shorter donor), and every result keeps the receiving episode's own ``K_i``.
"""

from __future__ import annotations

import numpy as np

from metrics._checks import check_list


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def derangement(n: int, rng) -> np.ndarray:
    """A uniformly random permutation ``π`` of ``range(n)`` with ``π(i) ≠ i`` for all i (App. B).

    Rejection sampling of uniform permutations is exactly uniform over derangements and needs ~e tries.
    Args: ``n`` >= 2; ``rng``: a ``np.random.Generator`` (or a seed). Returns int64 (n,).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ValueError(f"n: expected an int >= 2 (one episode has no other to take actions from), got {n!r}")
    g = _rng(rng)
    ar = np.arange(n)
    while True:
        p = g.permutation(n)
        if not np.any(p == ar):
            return p.astype(np.int64)


def _check_chunks(chunks) -> list[np.ndarray]:
    chunks = [np.asarray(c) for c in check_list("chunks", chunks)]
    shape = None
    for i, c in enumerate(chunks):
        if c.ndim != 3:
            raise ValueError(f"chunks[{i}]: expected a float array (K, Δ, A), got shape {c.shape}")
        if shape is not None and c.shape[1:] != shape:
            raise ValueError(f"chunks[{i}]: expected chunks of shape (Δ, A) = {shape} like chunks[0], got {c.shape[1:]}")
        shape = c.shape[1:]
    return chunks


def _take(src: np.ndarray, k: np.ndarray, donor: int) -> np.ndarray:
    if src.shape[0] == 0:
        raise ValueError(f"chunks[{donor}]: expected at least one chunk to give, got shape {src.shape}")
    return src[k % src.shape[0]]


def shuffle_chunks(chunks: list, perm) -> list[np.ndarray]:
    """Episode i receives episode ``perm[i]``'s chunks: ``out[i][k] = chunks[perm[i]][k mod K_perm[i]]``.

    Args: ``chunks``: list of float (K_i, Δ, A) arrays; ``perm``: int (n,), a permutation of ``range(n)``
    (a :func:`derangement` for App. B). Returns a new list of (K_i, Δ, A) arrays (copies).
    """
    chunks = _check_chunks(chunks)
    p = np.asarray(perm)
    n = len(chunks)
    if p.shape != (n,) or not np.issubdtype(p.dtype, np.integer) or not np.array_equal(np.sort(p), np.arange(n)):
        raise ValueError(f"perm: expected a permutation of range({n}) (one entry per episode), got {p!r}")
    return [_take(chunks[j], np.arange(c.shape[0]), int(j)) for c, j in zip(chunks, p)]


def corrupt_chunks(chunks: list, p: float, rng) -> tuple[list[np.ndarray], int]:
    """The p-sweep (App. B): each chunk is swapped, with probability ``p``, for one of another episode.

    For every episode i and chunk k independently: with probability p, ``out[i][k] = chunks[j][k mod K_j]``
    for a uniformly chosen ``j ≠ i``; otherwise ``out[i][k] = chunks[i][k]``. Args: ``chunks``: list of float
    (K_i, Δ, A) arrays; ``p`` in [0, 1]; ``rng``: a ``np.random.Generator`` (or a seed). Returns
    ``(out, n_swapped)``: new (K_i, Δ, A) arrays (copies; equal to the input for p = 0) and the number of
    chunks swapped.
    """
    chunks = _check_chunks(chunks)
    if not isinstance(p, (int, float, np.floating, np.integer)) or not 0.0 <= p <= 1.0:
        raise ValueError(f"p: expected a swap probability in [0, 1], got {p!r}")
    n = len(chunks)
    if p > 0 and n < 2:
        raise ValueError(f"chunks: expected at least 2 episodes to swap chunks between (p = {p}), got {n}")
    g = _rng(rng)
    out, n_swapped = [], 0
    for i, c in enumerate(chunks):
        res = c.copy()
        swap = np.flatnonzero(g.random(c.shape[0]) < p)
        if swap.size:
            donors = g.integers(0, n - 1, size=swap.size)
            donors += donors >= i  # uniform over the n - 1 episodes other than i
            for j in np.unique(donors):
                ks = swap[donors == j]
                res[ks] = _take(chunks[j], ks, int(j))
            n_swapped += int(swap.size)
        out.append(res)
    return out, n_swapped
