"""FAST action tokenizer: DCT + BPE over continuous action chunks.

dWorldEval (Sec. 3.2.1, "Action Control via Unified Token Sequence") tokenizes each action chunk
``a_t .. a_{t+Δ-1}`` with FAST (Pertsch et al. 2025, "FAST: Efficient Action Tokenization for
Vision-Language-Action Models") so that actions live in the same discrete sequence as image and text tokens.

Encoding one chunk ``float32 (Δ, A)``:
  1. normalise each dimension so its training 1st..99th quantiles map to [-1, 1], clipped (:class:`ActionStats`);
  2. DCT-II over time, orthonormal, per dimension -> coefficients ``(Δ, A)`` (row k = frequency k);
  3. multiply by ``scale`` and round to integers;
  4. flatten frequency-major (all dims of frequency 0, then frequency 1, ...), so the BPE sees the
     low frequencies, which carry most of the signal, first — FAST's ordering;
  5. map each integer ``k`` in ``[-M, M]`` (``M = max_magnitude``) to the character ``chr(SYMBOL_BASE + k + M)``;
  6. BPE (Hugging Face ``tokenizers``) over that string, trained once on all chunks of all lengths Δ.

Symbol range: ``SYMBOL_BASE = U+4E00`` (CJK Unified Ideographs): letters only — no whitespace, control,
combining or surrogate code points that a tokenizer or JSON might treat specially — and 20992 of them, so
``M <= 10495``. By default ``M = ceil(scale * sqrt(Δ_max))`` with ``Δ_max`` the longest fitted chunk: a
normalised column has L2 norm <= sqrt(Δ), and an orthonormal coefficient is at most that norm, so no
coefficient of a chunk with Δ <= Δ_max is ever clipped. Longer chunks can clip; clips are counted.

Round-trip error bound (normalised units, inputs inside the quantile range, i.e. not clipped in step 1):
rounding moves each scaled coefficient by <= 0.5, i.e. each coefficient by <= 0.5/scale; the orthonormal
inverse DCT preserves L2 norms, so per chunk ``||x - x̂||_2 <= 0.5/scale * sqrt(Δ·A)`` and per dimension
``||x[:, j] - x̂[:, j]||_2 <= 0.5/scale * sqrt(Δ)`` (:meth:`FastActionTokenizer.reconstruction_bound`).
In action units multiply dimension j by ``(q99_j - q01_j) / 2``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.fft
from tokenizers import Tokenizer, models, trainers

from harness.errors import HarnessError

SYMBOL_BASE = 0x4E00
SYMBOL_COUNT = 0x9FFF - SYMBOL_BASE + 1  # size of the CJK Unified Ideographs block
PAD_TOKEN = "[PAD]"
SPECIAL_TOKENS = (PAD_TOKEN,)  # padding for batching; never part of an action encoding
TOKENIZER_FILE = "action_tokenizer.json"
CONFIG_FILE = "action_tokenizer_config.json"
_FORMAT = "fast-action-tokenizer"
_VERSION = 1


class ActionTokenizerError(HarnessError, ValueError):
    """An argument, saved file or usage of the action tokenizer is invalid."""


class ActionTokenError(ActionTokenizerError):
    """A token sequence does not decode to exactly one (chunk_len, action_dim) chunk."""


def _check_int(name: str, v, low: int, high: int | None = None, err=None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low or (high is not None and v > high):
        want = f"an int in [{low}, {high}]" if high is not None else f"an int >= {low}"
        raise (err or ActionTokenizerError)(f"{name}: expected {want}, got {v!r}")
    return int(v)


def _check_actions(name: str, a, action_dim: int | None = None, ndim: int | None = None) -> np.ndarray:
    if not isinstance(a, np.ndarray) or not np.issubdtype(a.dtype, np.floating) or a.ndim < 1:
        got = f"shape {a.shape}, dtype {a.dtype}" if isinstance(a, np.ndarray) else f"type {type(a).__name__}"
        raise ActionTokenizerError(f"{name}: expected a float numpy array (..., A), got {got}")
    if ndim is not None and a.ndim != ndim:
        raise ActionTokenizerError(f"{name}: expected {ndim} dimensions (Δ, A), got shape {a.shape}")
    if action_dim is not None and a.shape[-1] != action_dim:
        raise ActionTokenizerError(f"{name}: expected last dimension A = {action_dim}, got shape {a.shape}")
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise ActionTokenizerError(f"{name}: expected a non-empty array of finite values, got shape {a.shape} "
                                   f"with {int(np.sum(~np.isfinite(a)))} non-finite values")
    return a


@dataclass(frozen=True, eq=False)
class ActionStats:
    """Per-dimension quantiles q01, q99 (float64 (A,)) of the training actions (FAST's normalisation).

    A dimension with ``q99 == q01`` (constant in training, e.g. an unused gripper) has no scale to divide
    by: it normalises to 0 and denormalises to q01; its index is in :attr:`constant_dims`.
    """

    q01: np.ndarray
    q99: np.ndarray
    constant_dims: tuple[int, ...] = field(init=False)

    def __post_init__(self):
        q01, q99 = (np.asarray(q, dtype=np.float64) for q in (self.q01, self.q99))
        if q01.ndim != 1 or q01.shape != q99.shape or q01.size == 0:
            raise ActionTokenizerError(f"q01, q99: expected two float arrays of equal shape (A,), got {q01.shape} "
                                       f"and {q99.shape}")
        if not (np.all(np.isfinite(q01)) and np.all(np.isfinite(q99)) and np.all(q99 >= q01)):
            raise ActionTokenizerError(f"q01, q99: expected finite values with q99 >= q01, got {q01} and {q99}")
        object.__setattr__(self, "q01", q01)
        object.__setattr__(self, "q99", q99)
        object.__setattr__(self, "constant_dims", tuple(int(i) for i in np.flatnonzero(q99 == q01)))

    @classmethod
    def from_actions(cls, actions: np.ndarray) -> ActionStats:
        """Quantiles of ``actions`` float (N, A) — all training actions, one row per time step."""
        a = _check_actions("actions", actions, ndim=2)
        return cls(np.quantile(a, 0.01, axis=0), np.quantile(a, 0.99, axis=0))

    @property
    def action_dim(self) -> int:
        return int(self.q01.shape[0])

    def normalize(self, actions: np.ndarray) -> np.ndarray:
        """``actions`` float (..., A) -> float64 (..., A) in [-1, 1] (values beyond the quantiles are clipped)."""
        a = _check_actions("actions", actions, self.action_dim).astype(np.float64)
        span = self.q99 - self.q01
        safe = np.where(span > 0, span, 1.0)  # constant dims: avoid 0/0, their output is forced to 0 below
        x = np.where(span > 0, 2.0 * (a - self.q01) / safe - 1.0, 0.0)
        return np.clip(x, -1.0, 1.0)

    def denormalize(self, x: np.ndarray) -> np.ndarray:
        """Normalised ``x`` float (..., A) -> float64 actions (..., A); constant dims give q01."""
        x = _check_actions("x", x, self.action_dim).astype(np.float64)
        return (x + 1.0) * 0.5 * (self.q99 - self.q01) + self.q01

    def out_of_range(self, actions: np.ndarray) -> int:
        """How many entries of ``actions`` float (..., A) :meth:`normalize` clips (or, on a constant dim, loses)."""
        a = _check_actions("actions", actions, self.action_dim)
        return int(np.sum((a < self.q01) | (a > self.q99)))

    def to_dict(self) -> dict:  # constant_dims is derived; written for readers of the JSON only
        return {"q01": self.q01.tolist(), "q99": self.q99.tolist(), "constant_dims": list(self.constant_dims)}

    @classmethod
    def from_dict(cls, d: dict) -> ActionStats:
        try:
            return cls(np.asarray(d["q01"], dtype=np.float64), np.asarray(d["q99"], dtype=np.float64))
        except (KeyError, TypeError) as e:
            raise ActionTokenizerError(f"stats: expected a dict with lists 'q01' and 'q99', got {d!r}") from e


def default_max_magnitude(scale: float, max_len: int) -> int:
    """``M = ceil(scale · sqrt(Δ_max))``: provably no coefficient of a chunk with Δ <= ``max_len`` is clipped."""
    return math.ceil(scale * math.sqrt(max_len))


def unmerged_vocab_size(scale: float, max_len: int) -> int:
    """The vocabulary size at which :meth:`FastActionTokenizer.fit` (default ``max_magnitude``) learns no BPE
    merge: the special tokens plus the ``2M + 1`` base symbols, so every token is one quantised coefficient and
    a (Δ, A) chunk always encodes to Δ·A tokens."""
    return 2 * default_max_magnitude(scale, max_len) + 1 + len(SPECIAL_TOKENS)


class FastActionTokenizer:
    """FAST tokenizer (module docstring). Build with :meth:`fit` or :meth:`load`."""

    def __init__(self) -> None:
        self._bpe: Tokenizer | None = None
        self.stats: ActionStats | None = None
        self.scale = 0.0
        self.max_magnitude = 0
        self._max_tokens: dict[int, int] = {}  # Δ -> longest encoding among the fitted chunks
        self._pieces: list[str] = []
        self.fit_report: dict = {}
        # Clipping during encode (normalise step, coefficient step), accumulated over calls.
        self.clip_counts = {"normalize": 0, "coefficient": 0}

    # ---- fitting -----------------------------------------------------------------------------------
    def fit(self, chunks: list[np.ndarray], vocab_size: int = 512, scale: float = 10.0,
            stats: ActionStats | None = None, *, max_magnitude: int | None = None,
            min_frequency: int = 2) -> FastActionTokenizer:
        """Fit on ``chunks``: a list of float32 (Δ_i, A) arrays, Δ_i may differ; all go into one BPE.

        ``stats`` default: quantiles of all chunk rows (pass stats of the raw training actions to avoid
        counting overlapping chunks twice). ``min_frequency``: a merge must occur this often — merges
        seen once only memorise single training chunks.
        """
        if not isinstance(chunks, (list, tuple)) or not chunks:
            raise ActionTokenizerError(f"chunks: expected a non-empty list of (Δ, A) arrays, "
                                       f"got {type(chunks).__name__}")
        first = _check_actions("chunks[0]", chunks[0], ndim=2)
        arrays = [_check_actions(f"chunks[{i}]", c, first.shape[1], ndim=2) for i, c in enumerate(chunks)]
        if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
            raise ActionTokenizerError(f"scale: expected a finite number > 0, got {scale!r}")
        if stats is None:
            stats = ActionStats.from_actions(np.concatenate(arrays, axis=0))
        elif not isinstance(stats, ActionStats) or stats.action_dim != first.shape[1]:
            raise ActionTokenizerError(f"stats: expected ActionStats with action_dim {first.shape[1]}, got {stats!r}")
        max_len = max(a.shape[0] for a in arrays)
        if max_magnitude is None:
            max_magnitude = default_max_magnitude(scale, max_len)
        max_magnitude = _check_int("max_magnitude", max_magnitude, 1, (SYMBOL_COUNT - 1) // 2)
        alphabet = [chr(SYMBOL_BASE + i) for i in range(2 * max_magnitude + 1)]
        # The alphabet is always kept whole, so it must fit the vocabulary (a lower scale shrinks it).
        vocab_size = _check_int("vocab_size", vocab_size, len(alphabet) + len(SPECIAL_TOKENS))
        min_frequency = _check_int("min_frequency", min_frequency, 0)
        self.stats, self.scale, self.max_magnitude = stats, float(scale), max_magnitude
        self.clip_counts = {"normalize": 0, "coefficient": 0}
        strings = [self._symbols(a) for a in arrays]
        fit_clips = dict(self.clip_counts)
        bpe = Tokenizer(models.BPE())  # no normalizer, no pre-tokenizer: each chunk string is one "word"
        trainer = trainers.BpeTrainer(vocab_size=vocab_size, min_frequency=min_frequency, show_progress=False,
                                      initial_alphabet=alphabet, special_tokens=list(SPECIAL_TOKENS))
        bpe.train_from_iterator(strings, trainer=trainer, length=len(strings))
        self._set_bpe(bpe)
        self._max_tokens = {}
        for a, ids in zip(arrays, (e.ids for e in bpe.encode_batch(strings))):
            self._max_tokens[a.shape[0]] = max(self._max_tokens.get(a.shape[0], 0), len(ids))
        self.fit_report = {"chunks": len(arrays), "requested_vocab_size": vocab_size, "min_frequency": min_frequency,
                           "clipped": fit_clips}
        self.clip_counts = {"normalize": 0, "coefficient": 0}
        return self

    def _set_bpe(self, bpe: Tokenizer) -> None:
        """Install ``bpe`` after checking it holds every base symbol (else some integers could not be encoded)."""
        vocab = bpe.get_vocab(with_added_tokens=True)
        if sorted(vocab.values()) != list(range(len(vocab))):
            raise ActionTokenizerError(f"BPE vocabulary: expected contiguous ids 0..{len(vocab) - 1}")
        pieces = [""] * len(vocab)  # id -> symbols; "" marks a special token (decode rejects it)
        for piece, i in vocab.items():
            pieces[i] = "" if piece in SPECIAL_TOKENS else piece
        missing = [k for k in range(2 * self.max_magnitude + 1) if chr(SYMBOL_BASE + k) not in vocab]
        if missing:
            raise ActionTokenizerError(f"BPE vocabulary: expected all {2 * self.max_magnitude + 1} base symbols, "
                                       f"{len(missing)} are missing")
        self._bpe, self._pieces = bpe, pieces

    def base_symbol_ids(self) -> list[int]:
        """Token id of each base symbol, in value order: entry ``i`` is the one-coefficient token of the integer
        ``i - M`` (``M = max_magnitude``), so the list runs from -M to M."""
        bpe = self._require_fit()
        m = self.max_magnitude
        return [bpe.token_to_id(chr(SYMBOL_BASE + k + m)) for k in range(-m, m + 1)]

    def _require_fit(self) -> Tokenizer:
        if self._bpe is None:
            raise ActionTokenizerError("FastActionTokenizer: not fitted; call fit() or load() first")
        return self._bpe

    def _symbols(self, chunk: np.ndarray) -> str:
        """Steps 1-5 for one validated chunk float (Δ, A); updates :attr:`clip_counts`."""
        self.clip_counts["normalize"] += self.stats.out_of_range(chunk)
        coeff = scipy.fft.dct(self.stats.normalize(chunk), type=2, norm="ortho", axis=0)
        ints = np.rint(coeff * self.scale).astype(np.int64)
        m = self.max_magnitude
        self.clip_counts["coefficient"] += int(np.sum(np.abs(ints) > m))
        codes = np.clip(ints, -m, m) + (SYMBOL_BASE + m)
        return "".join(map(chr, codes.reshape(-1)))  # C order of (freq, dim): frequency-major

    # ---- encode / decode ---------------------------------------------------------------------------
    def encode(self, chunk: np.ndarray) -> list[int]:
        """``chunk`` float32 (Δ, A) -> token ids in [0, vocab_size)."""
        return self.encode_batch([chunk])[0]

    def encode_batch(self, chunks: list[np.ndarray]) -> list[list[int]]:
        """Encode each float32 (Δ_i, A) chunk of ``chunks``."""
        bpe = self._require_fit()
        if not isinstance(chunks, (list, tuple)):
            raise ActionTokenizerError(f"chunks: expected a list of (Δ, A) arrays, got {type(chunks).__name__}")
        arrays = [_check_actions(f"chunks[{i}]", c, self.action_dim, ndim=2) for i, c in enumerate(chunks)]
        strings = [self._symbols(a) for a in arrays]
        out = []
        for s, enc in zip(strings, bpe.encode_batch(strings)):
            # BPE without an unk token drops unknown characters silently; make sure nothing was dropped.
            if sum(len(self._pieces[i]) for i in enc.ids) != len(s):
                raise ActionTokenError(f"chunk: BPE encoding covers fewer than its {len(s)} symbols")
            out.append(list(enc.ids))
        return out

    def decode(self, tokens, chunk_len: int, action_dim: int) -> np.ndarray:
        """Token ids (list[int]) -> float32 (chunk_len, action_dim) actions.

        Raises :class:`ActionTokenError` for an unknown or special id, or when the ids do not spell exactly
        ``chunk_len * action_dim`` coefficients — a truncated or malformed sequence is never padded.
        """
        self._require_fit()
        chunk_len = _check_int("chunk_len", chunk_len, 1, err=ActionTokenError)
        action_dim = _check_int("action_dim", action_dim, 1, err=ActionTokenError)
        if action_dim != self.action_dim:
            raise ActionTokenError(f"action_dim: expected {self.action_dim} (the fitted action dimension), "
                                   f"got {action_dim}")
        tokens = tokens.tolist() if isinstance(tokens, np.ndarray) else tokens
        if not isinstance(tokens, (list, tuple)):
            raise ActionTokenError(f"tokens: expected a list of int token ids, got {type(tokens).__name__}")
        pieces = []
        for pos, t in enumerate(tokens):
            if isinstance(t, bool) or not isinstance(t, (int, np.integer)):
                raise ActionTokenError(f"tokens[{pos}]: expected an int id, got {t!r}")
            if not 0 <= t < len(self._pieces) or not self._pieces[t]:
                what = "a special token" if 0 <= t < len(self._pieces) else "unknown"
                raise ActionTokenError(f"tokens[{pos}]: id {t} is {what}; expected an action token id in "
                                       f"[{len(SPECIAL_TOKENS)}, {len(self._pieces)}) (strip padding first)")
            pieces.append(self._pieces[t])
        symbols = "".join(pieces)
        want = chunk_len * action_dim
        if len(symbols) != want:
            raise ActionTokenError(f"tokens: spell {len(symbols)} coefficients, expected chunk_len·action_dim = "
                                   f"{chunk_len}·{action_dim} = {want} (truncated or malformed sequence)")
        codes = np.frombuffer(symbols.encode("utf-32-le"), dtype=np.uint32).astype(np.int64)
        ints = codes - (SYMBOL_BASE + self.max_magnitude)
        x = scipy.fft.idct(ints.reshape(chunk_len, action_dim) / self.scale, type=2, norm="ortho", axis=0)
        return self.stats.denormalize(x).astype(np.float32)

    # ---- sizes ---------------------------------------------------------------------------------------
    @property
    def vocab_size(self) -> int:
        """Actual vocabulary size (specials + base symbols + merges); may be below the requested size."""
        return self._require_fit().get_vocab_size(with_added_tokens=True)

    @property
    def pad_id(self) -> int:
        return self._require_fit().token_to_id(PAD_TOKEN)

    @property
    def action_dim(self) -> int:
        self._require_fit()
        return self.stats.action_dim

    def max_tokens(self, chunk_len: int, guaranteed: bool = False) -> int:
        """Longest fitted encoding of a Δ = ``chunk_len`` chunk, or Δ·A if Δ was not fitted or ``guaranteed``.

        The fitted maximum is typical, not a bound: an unseen chunk can need a token or two more. Δ·A is a
        bound (every token spells >= 1 symbol); size fixed-length token slots with ``guaranteed=True``.
        """
        chunk_len = _check_int("chunk_len", chunk_len, 1)
        bound = chunk_len * self.action_dim
        return bound if guaranteed else self._max_tokens.get(chunk_len, bound)

    def compression_ratio(self, chunks: list[np.ndarray]) -> float:
        """Mean over ``chunks`` (float32 (Δ_i, A) arrays) of Δ_i·A / number of tokens."""
        encoded = self.encode_batch(chunks)
        if not encoded:
            raise ActionTokenizerError("chunks: expected at least one chunk")
        return float(np.mean([c.size / len(ids) for c, ids in zip(chunks, encoded)]))

    def reconstruction_bound(self, chunk_len: int) -> float:
        """Bound on ``||x - x̂||_2`` of one (chunk_len, A) chunk in normalised units (module docstring)."""
        self._require_fit()
        return 0.5 / self.scale * math.sqrt(chunk_len * self.action_dim)

    # ---- persistence -------------------------------------------------------------------------------
    def save(self, directory) -> Path:
        """Write ``action_tokenizer.json`` (the tokenizers library's JSON) and ``action_tokenizer_config.json``."""
        bpe = self._require_fit()
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        (d / TOKENIZER_FILE).write_text(bpe.to_str(), encoding="utf-8")
        config = {"format": _FORMAT, "version": _VERSION, "scale": self.scale, "max_magnitude": self.max_magnitude,
                  "symbol_base": SYMBOL_BASE, "special_tokens": list(SPECIAL_TOKENS), "vocab_size": self.vocab_size,
                  "stats": self.stats.to_dict(), "max_tokens": {str(k): v for k, v in sorted(self._max_tokens.items())},
                  "fit_report": self.fit_report}
        (d / CONFIG_FILE).write_text(json.dumps(config, indent=2), encoding="utf-8")
        return d

    @classmethod
    def load(cls, directory) -> FastActionTokenizer:
        d = Path(directory)
        try:
            config = json.loads((d / CONFIG_FILE).read_text(encoding="utf-8"))
            bpe = Tokenizer.from_str((d / TOKENIZER_FILE).read_text(encoding="utf-8"))
        except Exception as e:  # missing file, bad JSON, or JSON the tokenizers library rejects
            raise ActionTokenizerError(f"directory: expected readable {TOKENIZER_FILE} and {CONFIG_FILE} in {d} "
                                       f"(written by save()): {e}") from e
        if config.get("format") != _FORMAT or config.get("version") != _VERSION or \
                config.get("symbol_base") != SYMBOL_BASE or config.get("special_tokens") != list(SPECIAL_TOKENS):
            raise ActionTokenizerError(f"{d / CONFIG_FILE}: expected format {_FORMAT} v{_VERSION} with symbol_base "
                                       f"{SYMBOL_BASE} and special tokens {list(SPECIAL_TOKENS)}")
        tok = cls()
        tok.stats = ActionStats.from_dict(config.get("stats", {}))
        tok.scale, tok.max_magnitude = float(config["scale"]), int(config["max_magnitude"])
        tok._set_bpe(bpe)
        if tok.vocab_size != config.get("vocab_size"):
            raise ActionTokenizerError(f"{d / TOKENIZER_FILE}: vocabulary has {tok.vocab_size} entries, "
                                       f"expected {config.get('vocab_size')} (files from different fits?)")
        tok._max_tokens = {int(k): int(v) for k, v in config.get("max_tokens", {}).items()}
        tok.fit_report = config.get("fit_report", {})
        return tok
