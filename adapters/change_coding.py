"""Change coding: a predicted frame as the current frame plus a gated change (``docs/change_coding.md``).

A lossy image code re-renders every pixel of a frame, so a model that outputs decoded frames repaints the
static scene with the code's reconstruction error, while one action chunk moves a few percent of the pixels.
ΔLPIPS normalises difference images, so that error fills every difference image and hides the action's effect.
Change coding keeps the reference frame (the current one) exactly wherever a *gate* is closed and adds the
decoded change only where it is open: static pixels are copied bit-exactly and every bit of the code goes where
the arm and objects move.

Pure functions on uint8 frames ``(b, H, W, 3)`` and boolean masks; shared by the reference rows of both model
families (``tokenized-oracle[residual]``, ``vae-oracle[residual]``), by dworldeval's change tokenizer and by the
code-flicker diagnostic. Notation: b batch, H W pixels, h w cells (H / cell).
"""

from __future__ import annotations

import numpy as np

#: a pixel "changes" when one of its channels moves by at least this many grey levels (uint8); smaller
#: differences are within the rounding of any decoder and invisible in LPIPS
CHANGE_THRESHOLD = 3


def _check_frames(name: str, a) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype != np.uint8 or a.ndim != 4 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected uint8 frames (b, H, W, 3), got {a.dtype} {a.shape}")
    return a


def changed_pixels(a, b, threshold: int = CHANGE_THRESHOLD) -> np.ndarray:
    """bool (b, H, W): pixels where some channel of ``b`` differs from ``a`` by >= ``threshold`` grey levels."""
    a, b = _check_frames("a", a), _check_frames("b", b)
    if a.shape != b.shape:
        raise ValueError(f"a, b: expected frames of one shape, got {a.shape} and {b.shape}")
    return (np.abs(a.astype(np.int16) - b.astype(np.int16)) >= threshold).any(-1)


def cells_of(pixels: np.ndarray, cell: int) -> np.ndarray:
    """bool (b, h, w): cells of ``cell``×``cell`` pixels that hold any True pixel of ``pixels`` (b, H, W)."""
    b, H, W = pixels.shape
    if H % cell or W % cell:
        raise ValueError(f"pixels: {H}x{W} is not a multiple of the cell size {cell}")
    return pixels.reshape(b, H // cell, cell, W // cell, cell).any(axis=(2, 4))


def dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    """bool (b, h, w) grown by ``radius`` in the chessboard metric (a (2r+1)² square)."""
    if radius <= 0:
        return mask.copy()
    out = mask.copy()
    h, w = mask.shape[1:]
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            src = mask[:, max(0, -dy): h - max(0, dy), max(0, -dx): w - max(0, dx)]
            out[:, max(0, dy): h - max(0, -dy), max(0, dx): w - max(0, -dx)] |= src
    return out


def upsample(cells: np.ndarray, cell: int) -> np.ndarray:
    """bool (b, h, w) -> bool (b, h·cell, w·cell): each cell's value on its pixels."""
    return cells.repeat(cell, axis=1).repeat(cell, axis=2)


def composite(reference, change: np.ndarray, gate: np.ndarray) -> np.ndarray:
    """uint8 (b, H, W, 3): ``reference`` plus ``change`` (float, (b, H, W, 3), grey levels) where ``gate`` (bool
    (b, H, W)) is open, rounded and clamped; exactly ``reference`` where it is closed."""
    reference = _check_frames("reference", reference)
    moved = np.clip(np.rint(reference.astype(np.float32) + change), 0, 255).astype(np.uint8)
    return np.where(gate[..., None], moved, reference)


def decoded_change(decoded_next: np.ndarray, decoded_current: np.ndarray) -> np.ndarray:
    """float32 (b, H, W, 3): D(E(o_{t+Δ})) − D(E(o_t)), the change a code says happened, in grey levels."""
    return decoded_next.astype(np.float32) - decoded_current.astype(np.float32)


def code_gate(codes_current: np.ndarray, codes_next: np.ndarray, cell: int, margin: int = 1) -> np.ndarray:
    """bool (b, H, W): the pixels of the cells whose code changed (int (b, h, w)), dilated by ``margin`` cells."""
    return upsample(dilate(np.asarray(codes_current) != np.asarray(codes_next), margin), cell)


def pixel_gate(change: np.ndarray, threshold: int = CHANGE_THRESHOLD, margin_px: int = 2) -> np.ndarray:
    """bool (b, H, W): where a decoded change (float (b, H, W, 3)) reaches ``threshold`` grey levels in some
    channel, dilated by ``margin_px`` pixels (for continuous latents, which have no "unchanged code")."""
    return dilate((np.abs(change) >= threshold).any(-1), margin_px)


def flicker(gate_cells: np.ndarray, current, nxt, cell: int, margin: int = 1) -> dict:
    """How often a representation says "changed" where nothing changed.

    ``gate_cells``: bool (b, h, w), the cells the representation marks changed between frames ``current`` and
    ``nxt`` (uint8 (b, H, W, 3)). A cell is *static* when every pixel of it and of its ``margin``-cell
    neighbourhood is identical in the two frames. Returns the share of all cells that are static yet marked
    (``flicker``), the share of marked cells that are static (``flicker_of_marked``), the share of cells with a
    change of at least CHANGE_THRESHOLD grey levels that are not marked (``missed``: a code too coarse to see
    them), and the shares of marked and of changed cells, for context."""
    truly = cells_of(changed_pixels(current, nxt, threshold=1), cell)
    visible = cells_of(changed_pixels(current, nxt), cell)
    static = ~dilate(truly, margin)
    gate_cells = np.asarray(gate_cells, dtype=bool)
    if gate_cells.shape != truly.shape:
        raise ValueError(f"gate_cells: expected {truly.shape}, got {gate_cells.shape}")
    marked = int(gate_cells.sum())
    wrong = int((gate_cells & static).sum())
    return {"cells": int(truly.size), "flicker": wrong / truly.size,
            "flicker_of_marked": wrong / marked if marked else 0.0,
            "missed": float((visible & ~gate_cells).sum() / max(int(visible.sum()), 1)),
            "marked": marked / truly.size, "changed": float(truly.mean()), "visibly_changed": float(visible.mean())}
