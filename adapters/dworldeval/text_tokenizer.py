"""Text tokens of dWorldEval: instructions, absolute frame indices of history keyframes, progress scores.

Paper: dWorldEval, Sec. 3.2.1 (language is one modality of the unified token sequence), Sec. 3.2.2 ("we
encode absolute frame indices as text tokens and prepend them to the corresponding history keyframes") and
Sec. 3.2.3 (progress scores "are converted into discrete tokens (e.g., "1.0") and appended to the target
sequence"; decoded back into a numeric score at inference).

The paper uses LLaDA's language tokenizer; the harness trains from scratch on a handful of templated
instructions, so a word-level vocabulary built from the dataset's own instructions covers them exactly and
keeps the embedding table small.

Vocabulary layout (ids are stable for a given set of instructions, words sorted alphabetically):
    0 [PAD]   1 [UNK]   2 [SEP]   3..12 the digits "0".."9"   13 "frame"   14.. the instruction words
A frame index is the word "frame" followed by its decimal digits: 12 -> ["frame", "1", "2"].

Progress tokens form their own 11-symbol space, ``PROGRESS_VALUES = ("0.0", "0.1", ..., "1.0")``; the model
places them where it likes in its joint vocabulary.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from collections import Counter
from pathlib import Path

import numpy as np

from harness.errors import HarnessError

PAD, UNK, SEP = "[PAD]", "[UNK]", "[SEP]"
SPECIAL_TOKENS = (PAD, UNK, SEP)
DIGITS = tuple(str(d) for d in range(10))
FRAME_WORD = "frame"
RESERVED = SPECIAL_TOKENS + DIGITS + (FRAME_WORD,)
PROGRESS_VALUES = tuple(f"{i / 10:.1f}" for i in range(11))
TEXT_TOKENIZER_FILE = "text_tokenizer.json"
_FORMAT = "dworldeval-text-tokenizer"
_VERSION = 1
_WORD = re.compile(r"[^\W_]+")  # runs of letters/digits: everything else (spaces, '-', '_', '.') separates


class TextTokenError(HarnessError, ValueError):
    """A text, index, progress value or saved vocabulary is invalid."""


class InstructionTruncatedWarning(UserWarning):
    """An instruction had more words than ``max_len`` and was cut."""


def split_words(text: str) -> list[str]:
    """Lower-cased words of ``text``, split on non-alphanumerics: "Reach the goal-puck!" -> [reach, the, goal, puck]."""
    if not isinstance(text, str):
        raise TextTokenError(f"text: expected a str, got {type(text).__name__}")
    return _WORD.findall(text.lower())


def _check_index(name: str, v, low: int, high: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low or (high is not None and v > high):
        rng = f"in [{low}, {high}]" if high is not None else f">= {low}"
        raise TextTokenError(f"{name}: expected an int {rng}, got {v!r}")
    return int(v)


class TextTokenizer:
    """Word-level tokenizer (module docstring). Build with :meth:`fit` or :meth:`load`."""

    def __init__(self, words: list[str] | None = None) -> None:
        self._vocab: list[str] = []
        self._ids: dict[str, int] = {}
        if words is not None:
            self._set_words(words)
        # Usage records: the model trains on what it gets, so silent loss must at least be visible.
        self.unknown_words: Counter = Counter()
        self.truncated = 0

    def _set_words(self, words) -> None:
        words = sorted(set(words) - set(RESERVED))
        bad = [w for w in words if not isinstance(w, str) or split_words(w) != [w]]
        if bad:
            raise TextTokenError(f"words: expected lower-case alphanumeric words, got {bad[:5]!r}")
        self._vocab = list(RESERVED) + words
        self._ids = {w: i for i, w in enumerate(self._vocab)}

    def fit(self, instructions: list[str]) -> TextTokenizer:
        """Build the vocabulary from ``instructions`` (the dataset's instruction strings)."""
        if not isinstance(instructions, (list, tuple)) or not all(isinstance(s, str) for s in instructions):
            raise TextTokenError(f"instructions: expected a list of str, got {type(instructions).__name__}")
        self._set_words({w for s in instructions for w in split_words(s)})
        self.unknown_words.clear()
        self.truncated = 0
        return self

    def _require_fit(self) -> None:
        if not self._vocab:
            raise TextTokenError("TextTokenizer: not fitted; call fit() or load() first")

    @property
    def vocab_size(self) -> int:
        self._require_fit()
        return len(self._vocab)

    @property
    def vocab(self) -> tuple[str, ...]:
        self._require_fit()
        return tuple(self._vocab)

    @property
    def pad_id(self) -> int:
        return RESERVED.index(PAD)

    @property
    def unk_id(self) -> int:
        return RESERVED.index(UNK)

    @property
    def sep_id(self) -> int:
        return RESERVED.index(SEP)

    @property
    def unknown_count(self) -> int:
        """How many words mapped to [UNK] since fit/load."""
        return sum(self.unknown_words.values())

    def token_to_id(self, token: str) -> int:
        self._require_fit()
        if token not in self._ids:
            raise TextTokenError(f"token: {token!r} is not in the vocabulary of {len(self._vocab)} tokens")
        return self._ids[token]

    def encode_words(self, text: str) -> list[int]:
        """Ids of the words of ``text``, unpadded; unknown words -> [UNK], counted in :attr:`unknown_words`."""
        self._require_fit()
        ids = []
        for w in split_words(text):
            i = self._ids.get(w)
            if i is None:
                self.unknown_words[w] += 1
                i = self.unk_id
            ids.append(i)
        return ids

    def encode_instruction(self, text: str, max_len: int) -> list[int]:
        """``text`` -> exactly ``max_len`` ids: words, then [PAD]; longer texts are cut (a warning, and
        :attr:`truncated` counts them)."""
        max_len = _check_index("max_len", max_len, 1)
        ids = self.encode_words(text)
        if len(ids) > max_len:
            self.truncated += 1
            warnings.warn(f"instruction of {len(ids)} words truncated to max_len={max_len}: {text!r}",
                          InstructionTruncatedWarning, stacklevel=2)
            ids = ids[:max_len]
        return ids + [self.pad_id] * (max_len - len(ids))

    def encode_frame_index(self, index: int) -> list[int]:
        """Absolute frame ``index`` (int >= 0) -> ids of ["frame", digits...], e.g. 12 -> [frame, 1, 2]."""
        self._require_fit()
        index = _check_index("index", index, 0)
        return [self._ids[FRAME_WORD]] + [self._ids[d] for d in str(index)]

    def decode(self, ids, skip_pad: bool = True) -> list[str]:
        """Token ids (list[int]) -> token strings ([PAD] dropped when ``skip_pad``)."""
        self._require_fit()
        out = []
        for pos, i in enumerate(ids):
            i = _check_index(f"ids[{pos}]", i, 0, len(self._vocab) - 1)
            if not (skip_pad and i == self.pad_id):
                out.append(self._vocab[i])
        return out

    def decode_frame_index(self, ids) -> int:
        """Inverse of :meth:`encode_frame_index`."""
        toks = self.decode(ids, skip_pad=False)
        if len(toks) < 2 or toks[0] != FRAME_WORD or not all(t in DIGITS for t in toks[1:]):
            raise TextTokenError(f"ids: expected [frame, digit, ...], got tokens {toks!r}")
        return int("".join(toks[1:]))

    def save(self, directory) -> Path:
        """Write ``text_tokenizer.json`` (the vocabulary in id order) to ``directory``."""
        self._require_fit()
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        (d / TEXT_TOKENIZER_FILE).write_text(json.dumps({"format": _FORMAT, "version": _VERSION,
                                                         "vocab": self._vocab}, indent=1), encoding="utf-8")
        return d

    @classmethod
    def load(cls, directory) -> TextTokenizer:
        path = Path(directory) / TEXT_TOKENIZER_FILE
        if not path.is_file():
            raise TextTokenError(f"directory: expected {TEXT_TOKENIZER_FILE} in {directory} (written by save())")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise TextTokenError(f"{path}: not valid JSON ({e})") from e
        if not isinstance(data, dict):
            data = {}
        vocab = data.get("vocab")
        if data.get("format") != _FORMAT or data.get("version") != _VERSION or not isinstance(vocab, list) \
                or tuple(vocab[:len(RESERVED)]) != RESERVED:
            raise TextTokenError(f"{path}: expected format {_FORMAT} v{_VERSION} with a vocab list starting "
                                 f"{list(RESERVED)}")
        tok = cls(vocab[len(RESERVED):])
        if tok._vocab != vocab:
            raise TextTokenError(f"{path}: vocab words must be unique, sorted and alphanumeric")
        return tok


def progress_to_token(value: float) -> int:
    """Progress ``value`` in [0, 1] -> index 0..10 of the nearest of ``PROGRESS_VALUES`` (ties round up)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or math.isnan(value) or not 0.0 <= value <= 1.0:
        raise TextTokenError(f"value: expected a progress score in [0, 1], got {value!r}")
    # floor(10v + 0.5) rather than round(): Python's round() ties to even (0.25 -> 2, 0.35 -> 4).
    return int(math.floor(float(value) * 10.0 + 0.5))


def token_to_progress(token: int) -> float:
    """Progress token index 0..10 -> its value (0.0, 0.1, ..., 1.0)."""
    token = _check_index("token", token, 0, len(PROGRESS_VALUES) - 1)
    return float(PROGRESS_VALUES[token])
