"""The unified token sequence of dWorldEval (Sec. 3.2.1): one vocabulary, one flattened sequence.

    [text l][Δ][ (index_k, history keyframe k) for k = 1..K ][current views][action chunk] -> [future views][progress]

Every modality shares one id space (offsets below), so actions are tokens like any other and every visual
token attends to every action token (Sec. 3.2.1: no cross-attention, no AdaLN). Absolute frame indices of the
history keyframes are text tokens in front of each keyframe (Sec. 3.2.2). The layout is fixed for a trained
model: slots of a missing keyframe and the unused tail of the action segment hold ``[PAD]``, which attention
ignores.

Notation: b - batch, k - keyframe, v - view, h w - token grid, n - tokens.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PAD, MASK = 0, 1
N_SPECIAL = 2
INDEX_DIGITS = 3  # absolute frame indices up to 999 (Meta-World horizons are <= 500)

# modality ids (added as embeddings so the model knows which segment a slot belongs to)
TEXT, INDEX, HISTORY, CURRENT, ACTION, TARGET, PROGRESS = range(7)
N_MODALITIES = 7


@dataclass(frozen=True)
class Vocab:
    """Offsets of each modality in the unified id space.

    ``change_size`` 0 (the paper): the future views are image codes, as the current ones. Otherwise they are
    change tokens (``change_tokenizer.py``): ``change_size`` ids after the progress ids, the last of them NULL
    ("unchanged"), so current-view codes and future-view tokens never share an id."""

    text_size: int
    codebook_size: int
    action_size: int
    progress_size: int = 11
    change_size: int = 0

    @property
    def text0(self) -> int:
        return N_SPECIAL

    @property
    def image0(self) -> int:
        return self.text0 + self.text_size

    @property
    def action0(self) -> int:
        return self.image0 + self.codebook_size

    @property
    def progress0(self) -> int:
        return self.action0 + self.action_size

    @property
    def target0(self) -> int:
        """First id of the future-view tokens."""
        return self.progress0 + self.progress_size if self.change_size else self.image0

    @property
    def target_size(self) -> int:
        """How many tokens a future-view cell chooses from (the visual head's width)."""
        return self.change_size or self.codebook_size

    @property
    def null(self) -> int | None:
        """The NULL change token, relative to ``target0`` (None for image-code targets)."""
        return self.change_size - 1 if self.change_size else None

    @property
    def size(self) -> int:
        return self.progress0 + self.progress_size + self.change_size


@dataclass(frozen=True)
class SequenceLayout:
    """Slot counts of every segment; ``views`` are the current/target views, the history view is the first."""

    text_len: int
    history_frames: int
    history_tokens: int  # h*w of one history keyframe (reduced resolution)
    views: int
    frame_tokens: int  # h*w of one full-resolution view
    action_len: int  # the longest action encoding (FAST tokens) the model accepts

    @property
    def chunk_slot(self) -> int:
        return self.text_len

    @property
    def history_start(self) -> int:
        return self.text_len + 1

    @property
    def history_len(self) -> int:
        return self.history_frames * (INDEX_DIGITS + self.history_tokens)

    @property
    def current_start(self) -> int:
        return self.history_start + self.history_len

    @property
    def action_start(self) -> int:
        return self.current_start + self.views * self.frame_tokens

    @property
    def target_start(self) -> int:
        return self.action_start + self.action_len

    @property
    def target_len(self) -> int:
        """Future views then the progress token."""
        return self.views * self.frame_tokens + 1

    @property
    def length(self) -> int:
        return self.target_start + self.target_len

    def position_ids(self) -> np.ndarray:
        """Position-embedding id of every slot: a future-view token shares its id with the current-view token
        at the same view and grid cell (the modality embedding tells them apart); every other slot has its own.

        Why: most of a future frame is the current frame (about 80% of quick's target tokens equal the token
        at the same cell), and with one independent embedding per slot a small model spends its budget
        learning that alignment; sharing the spatial embedding makes "look at the same cell" the default, as
        video transformers share spatial embeddings across frames (measured when this layout was chosen; docs/dworldeval.md).
        """
        ids = np.arange(self.length, dtype=np.int64)
        frames = self.views * self.frame_tokens
        ids[self.target_start: self.target_start + frames] = ids[self.current_start: self.current_start + frames]
        return np.unique(ids, return_inverse=True)[1].astype(np.int64)  # compact: 0..distinct-1

    def modality_ids(self) -> np.ndarray:
        m = np.empty(self.length, dtype=np.int64)
        m[: self.text_len + 1] = TEXT
        for k in range(self.history_frames):
            s = self.history_start + k * (INDEX_DIGITS + self.history_tokens)
            m[s: s + INDEX_DIGITS] = INDEX
            m[s + INDEX_DIGITS: s + INDEX_DIGITS + self.history_tokens] = HISTORY
        m[self.current_start: self.action_start] = CURRENT
        m[self.action_start: self.target_start] = ACTION
        m[self.target_start: self.length - 1] = TARGET
        m[self.length - 1] = PROGRESS
        return m


def assemble(layout: SequenceLayout, vocab: Vocab, text: np.ndarray, chunk_digit: np.ndarray,
             history_index: np.ndarray | None, history_codes: np.ndarray | None, history_present: np.ndarray | None,
             current_codes: np.ndarray, actions: list[list[int]], target_codes: np.ndarray | None = None,
             progress: np.ndarray | None = None) -> np.ndarray:
    """Token ids ``int64 (b, n)`` of a batch; the target segment is ``[MASK]`` where no target is given.

    ``text``: int (b, text_len) text-vocab ids (padded with the text tokenizer's pad, mapped to [PAD] here if
    ``< 0``); ``chunk_digit``: int (b,) text-vocab id of the chunk length Δ; ``history_index``: int
    (b, K, INDEX_DIGITS) text-vocab digit ids; ``history_codes``: int (b, K, hh*hw); ``history_present``: bool
    (b, K) — absent keyframes become [PAD]; ``current_codes``: int (b, v, h*w) codebook ids; ``target_codes``:
    the same shape, codebook ids or change tokens (``Vocab.change_size``);
    ``actions``: per sample a list of FAST ids (at most ``layout.action_len``); ``progress``: int (b,) in 0..10.
    """
    b = current_codes.shape[0]
    out = np.full((b, layout.length), PAD, dtype=np.int64)
    if text.shape[1] != layout.text_len:
        raise ValueError(f"text: expected (b, {layout.text_len}) ids, got {text.shape}")
    out[:, : layout.text_len] = np.where(text >= 0, text + vocab.text0, PAD)
    out[:, layout.chunk_slot] = chunk_digit + vocab.text0
    K = layout.history_frames
    if K:
        if history_codes is None:
            history_present = np.zeros((b, K), dtype=bool)
        for k in range(K):
            s = layout.history_start + k * (INDEX_DIGITS + layout.history_tokens)
            present = history_present[:, k]
            if not present.any():
                continue
            idx = history_index[:, k] + vocab.text0
            codes = history_codes[:, k] + vocab.image0
            out[present, s: s + INDEX_DIGITS] = idx[present]
            out[present, s + INDEX_DIGITS: s + INDEX_DIGITS + layout.history_tokens] = codes[present]
    if current_codes.shape[1:] != (layout.views, layout.frame_tokens):
        raise ValueError(f"current_codes: expected (b, {layout.views}, {layout.frame_tokens}), got "
                         f"{current_codes.shape}")
    out[:, layout.current_start: layout.action_start] = current_codes.reshape(b, -1) + vocab.image0
    for i, a in enumerate(actions):
        if len(a) > layout.action_len:
            raise ValueError(f"actions[{i}]: {len(a)} FAST tokens, the model was built for at most "
                             f"{layout.action_len} (chunk longer than the trained range?)")
        out[i, layout.action_start: layout.action_start + len(a)] = np.asarray(a, dtype=np.int64) + vocab.action0
    out[:, layout.target_start:] = MASK
    if target_codes is not None:
        out[:, layout.target_start: layout.length - 1] = target_codes.reshape(b, -1) + vocab.target0
    if progress is not None:
        out[:, layout.length - 1] = progress + vocab.progress0
    return out


def digits(value: int, digit_ids: list[int]) -> list[int]:
    """``INDEX_DIGITS`` digit tokens of ``value`` (zero-padded), from the text tokenizer's ids of "0".."9"."""
    if not 0 <= value < 10 ** INDEX_DIGITS:
        raise ValueError(f"frame index {value} outside 0..{10 ** INDEX_DIGITS - 1}")
    return [digit_ids[int(c)] for c in f"{value:0{INDEX_DIGITS}d}"]


def no_change_targets(tokens, layout: SequenceLayout, vocab: Vocab):
    """int (b, v*h*w): per future-view cell of ``tokens`` (b, n) the target id (relative to ``vocab.target0``)
    that says "nothing changes here": the current code at the same cell for image-code targets, NULL for
    change tokens. Torch or numpy in, same out."""
    frames = layout.views * layout.frame_tokens
    current = tokens[:, layout.current_start: layout.current_start + frames] - vocab.image0
    return current * 0 + vocab.null if vocab.change_size else current


def unchanged_targets(tokens, layout: SequenceLayout, vocab: Vocab):
    """bool (b, v*h*w): the future-view cells of clean ``tokens`` (b, n) whose target is ``no_change_targets``."""
    frames = layout.views * layout.frame_tokens
    target = tokens[:, layout.target_start: layout.target_start + frames] - vocab.target0
    return target == no_change_targets(tokens, layout, vocab)
