"""dWorldEval tokenizers: FAST actions (Pertsch et al. 2025; paper Sec. 3.2.1), instruction / frame-index /
progress text tokens (paper Sec. 3.2.2, 3.2.3)."""

import json
import math
import warnings

import numpy as np
import pytest
from tokenizers import Tokenizer

from adapters.dworldeval.action_tokenizer import (CONFIG_FILE, SYMBOL_BASE, TOKENIZER_FILE, ActionStats,
                                                  ActionTokenError, ActionTokenizerError, FastActionTokenizer,
                                                  unmerged_vocab_size)
from adapters.dworldeval.text_tokenizer import (PROGRESS_VALUES, InstructionTruncatedWarning, TextTokenError,
                                                TextTokenizer, progress_to_token, token_to_progress)

A = 4
Q01 = np.array([-1.0, -0.5, 0.0, -2.0])
Q99 = np.array([1.0, 0.5, 2.0, 2.0])
STATS = ActionStats(Q01, Q99)


def _smooth(rng, n):
    """A random low-frequency chunk float32 (n, A) inside [Q01, Q99]."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    u = 0.5 + 0.45 * np.sin(2 * np.pi * (rng.uniform(0.1, 0.6, A) * t + rng.uniform(0, 1, A)))
    return (Q01 + u * (Q99 - Q01)).astype(np.float32)


def _noisy(rng, n):
    """White noise float32 (n, A) uniform inside [Q01, Q99]."""
    return (Q01 + rng.uniform(0.0, 1.0, (n, A)) * (Q99 - Q01)).astype(np.float32)


def _chunks(seed, kind, n=600, lengths=(2, 8)):
    rng = np.random.default_rng(seed)
    make = _smooth if kind == "smooth" else _noisy
    return [make(rng, int(rng.integers(lengths[0], lengths[1] + 1))) for _ in range(n)]


def _norm_unclipped(stats, a):
    """Normalised units without clipping (so the error is not hidden by the clip); constant dims: a - q01."""
    span = stats.q99 - stats.q01
    return np.where(span > 0, 2.0 * (a - stats.q01) / np.where(span > 0, span, 1.0) - 1.0, a - stats.q01)


@pytest.fixture(scope="module")
def fitted():
    """One tokenizer on smooth and noisy chunks of every Δ in [2, 8] (as the world model trains)."""
    return FastActionTokenizer().fit(_chunks(0, "smooth") + _chunks(1, "noisy"), vocab_size=512, stats=STATS)


@pytest.mark.parametrize("kind", ["smooth", "noisy"])
@pytest.mark.parametrize("delta", [2, 4, 8])
def test_round_trip_within_bound(fitted, kind, delta):
    worst = 0.0
    for chunk in _chunks(10 + delta, kind, n=50, lengths=(delta, delta)):
        ids = fitted.encode(chunk)
        assert all(0 <= i < fitted.vocab_size for i in ids) and fitted.pad_id not in ids
        out = fitted.decode(ids, delta, A)
        assert out.shape == (delta, A) and out.dtype == np.float32
        err = _norm_unclipped(STATS, out.astype(np.float64)) - STATS.normalize(chunk)
        per_dim = np.linalg.norm(err, axis=0)
        assert np.linalg.norm(err) <= fitted.reconstruction_bound(delta) + 1e-5
        assert np.all(per_dim <= 0.5 * math.sqrt(delta) / fitted.scale + 1e-5)
        worst = max(worst, np.linalg.norm(err) / fitted.reconstruction_bound(delta))
    assert 0.0 < worst <= 1.0  # the quantisation is real (not lossless) and the bound holds
    assert fitted.clip_counts["coefficient"] == 0  # Δ <= fitted Δ_max: provably no coefficient clipping


def test_error_shrinks_with_scale():
    chunks = _chunks(3, "noisy", n=200)
    errs = []
    for scale in (5.0, 50.0):
        tok = FastActionTokenizer().fit(chunks, vocab_size=2048, scale=scale, stats=STATS)
        errs.append(max(np.abs(tok.decode(tok.encode(c), *c.shape) - c).max() for c in chunks[:50]))
    assert errs[1] < errs[0] / 3


def test_bpe_compresses_smooth_chunks(fitted):
    smooth = fitted.compression_ratio(_chunks(20, "smooth", n=200))
    noisy = fitted.compression_ratio(_chunks(21, "noisy", n=200))
    print(f"\nFAST compression ratio (vocab {fitted.vocab_size}): smooth {smooth:.2f}, noisy {noisy:.2f}")
    assert smooth > 1.0 and smooth > noisy
    assert fitted.vocab_size <= 512


def test_max_tokens():
    chunks = _chunks(30, "noisy", n=300)
    tok = FastActionTokenizer().fit(chunks, stats=STATS)
    for delta in (2, 4, 8):
        longest = max(len(ids) for c, ids in zip(chunks, tok.encode_batch(chunks)) if len(c) == delta)
        assert tok.max_tokens(delta) == longest <= delta * A
    assert tok.max_tokens(12) == 12 * A  # never fitted: the one-token-per-coefficient upper bound
    assert tok.max_tokens(4, guaranteed=True) == 4 * A


@pytest.mark.parametrize("case", ["drop_last", "drop_first", "append", "unknown_high", "unknown_negative",
                                  "pad", "wrong_chunk_len_short", "wrong_chunk_len_long", "wrong_action_dim",
                                  "empty", "float_id"])
def test_malformed_sequences_raise(fitted, case):
    chunk = _noisy(np.random.default_rng(5), 4)
    ids = fitted.encode(chunk)
    assert len(ids) >= 2
    seq, delta, dim = list(ids), 4, A
    if case == "drop_last":
        seq = seq[:-1]
    elif case == "drop_first":
        seq = seq[1:]
    elif case == "append":
        seq = seq + [ids[0]]
    elif case == "unknown_high":
        seq[1] = fitted.vocab_size
    elif case == "unknown_negative":
        seq[0] = -1
    elif case == "pad":
        seq = seq + [fitted.pad_id]
    elif case == "wrong_chunk_len_short":
        delta = 3
    elif case == "wrong_chunk_len_long":
        delta = 5
    elif case == "wrong_action_dim":
        delta, dim = 8, 2  # same coefficient count, but not the fitted A
    elif case == "empty":
        seq = []
    elif case == "float_id":
        seq[0] = float(seq[0])
    with pytest.raises(ActionTokenError) as e:
        fitted.decode(seq, delta, dim)
    assert isinstance(e.value, ValueError)


def test_decode_is_not_zeros(fitted):
    chunk = np.full((4, A), 0.9, dtype=np.float32) * Q99.astype(np.float32)
    out = fitted.decode(fitted.encode(chunk), 4, A)
    assert np.all(np.abs(out - chunk) < 0.1) and not np.allclose(out, 0.0)


def test_save_load_identical(fitted, tmp_path):
    fitted.save(tmp_path / "tok")
    assert (tmp_path / "tok" / TOKENIZER_FILE).is_file()
    Tokenizer.from_file(str(tmp_path / "tok" / TOKENIZER_FILE))  # the library's own format
    config = json.loads((tmp_path / "tok" / CONFIG_FILE).read_text())
    assert config["scale"] == fitted.scale and config["vocab_size"] == fitted.vocab_size
    loaded = FastActionTokenizer.load(tmp_path / "tok")
    chunks = _chunks(40, "smooth", n=40) + _chunks(41, "noisy", n=40)
    assert loaded.encode_batch(chunks) == fitted.encode_batch(chunks)
    for c, ids in zip(chunks, fitted.encode_batch(chunks)):
        np.testing.assert_array_equal(loaded.decode(ids, *c.shape), fitted.decode(ids, *c.shape))
    assert [loaded.max_tokens(d) for d in range(2, 9)] == [fitted.max_tokens(d) for d in range(2, 9)]
    (tmp_path / "tok" / TOKENIZER_FILE).unlink()
    with pytest.raises(ActionTokenizerError, match=TOKENIZER_FILE):
        FastActionTokenizer.load(tmp_path / "tok")


def test_fit_is_deterministic():
    chunks = _chunks(50, "smooth", n=300) + _chunks(51, "noisy", n=100)
    a = FastActionTokenizer().fit(chunks, vocab_size=300)
    b = FastActionTokenizer().fit(chunks, vocab_size=300)
    assert a._bpe.to_str() == b._bpe.to_str()
    assert a.encode_batch(chunks[:50]) == b.encode_batch(chunks[:50])


def test_stats_normalisation_and_constant_dims():
    actions = np.stack([np.linspace(-3, 3, 201), np.zeros(201), np.linspace(0, 1, 201)], axis=1).astype(np.float32)
    stats = ActionStats.from_actions(actions)
    assert stats.constant_dims == (1,)
    np.testing.assert_allclose(stats.q01[[0, 2]], [-2.94, 0.01], atol=1e-6)
    x = stats.normalize(np.array([[-10.0, 5.0, 0.5]], dtype=np.float32))
    np.testing.assert_allclose(x, [[-1.0, 0.0, 0.0]], atol=1e-6)  # clipped; constant dim -> 0
    assert stats.out_of_range(np.array([[-10.0, 5.0, 0.5]], dtype=np.float32)) == 2
    np.testing.assert_allclose(stats.denormalize(np.zeros((1, 3))), [[0.0, 0.0, 0.5]], atol=1e-6)
    assert ActionStats.from_dict(stats.to_dict()).constant_dims == (1,)
    with pytest.raises(ValueError, match="q99 >= q01"):
        ActionStats(np.ones(2), np.zeros(2))


def test_clipping_counted_and_argument_errors():
    tok = FastActionTokenizer()
    with pytest.raises(ActionTokenizerError, match="not fitted"):
        tok.encode(np.zeros((2, A), np.float32))
    chunks = _chunks(60, "noisy", n=100, lengths=(2, 4))
    tok.fit(chunks, stats=STATS)
    assert tok.max_magnitude == math.ceil(10 * math.sqrt(4)) and tok.fit_report["clipped"]["coefficient"] == 0
    long = np.tile(Q99.astype(np.float32), (16, 1))  # Δ = 16 > Δ_max = 4: the DC coefficient exceeds M
    tok.encode(long)
    assert tok.clip_counts["coefficient"] >= 1
    tok.encode(np.tile((2 * Q99).astype(np.float32), (2, 1)))
    assert tok.clip_counts["normalize"] == 2 * A  # every entry of 2·q99 lies beyond q99
    with pytest.raises(ActionTokenizerError, match="last dimension A = 4"):
        tok.encode(np.zeros((4, 3), np.float32))
    with pytest.raises(ActionTokenizerError, match="non-finite"):
        tok.encode(np.full((4, A), np.nan, np.float32))
    with pytest.raises(ActionTokenizerError, match="vocab_size"):
        FastActionTokenizer().fit(chunks, vocab_size=20)
    with pytest.raises(ActionTokenizerError, match="scale"):
        FastActionTokenizer().fit(chunks, scale=0.0)
    with pytest.raises(ActionTokenizerError, match="chunks"):
        FastActionTokenizer().fit([])


def test_real_metaworld_actions(smoke_dataset, tmp_path):
    from harness.data.reader import DatasetReader

    root, _ = smoke_dataset
    reader = DatasetReader(root)
    episodes = [reader.load_episode(ref, views=()).actions for ref in reader.episodes()]
    stats = ActionStats.from_actions(np.concatenate(episodes))
    rng = np.random.default_rng(0)
    chunks = []
    for actions in episodes:
        t = 0
        while t + 8 <= len(actions):
            delta = int(rng.integers(2, 9))
            chunks.append(actions[t:t + delta])
            t += delta
    tok = FastActionTokenizer().fit(chunks, vocab_size=512, stats=stats)
    ratio = tok.compression_ratio(chunks)
    print(f"\nMeta-World reach-v3 smoke: {len(chunks)} chunks, vocab {tok.vocab_size}, compression {ratio:.2f}")
    assert ratio > 1.0
    checked = 0
    for c in chunks:
        if stats.out_of_range(c):
            continue  # the bound is for inputs inside the quantile range
        out = tok.decode(tok.encode(c), *c.shape)
        err = _norm_unclipped(stats, out.astype(np.float64)) - _norm_unclipped(stats, c.astype(np.float64))
        assert np.linalg.norm(err) <= tok.reconstruction_bound(c.shape[0]) + 1e-4
        checked += 1
    assert checked >= len(chunks) // 2


# ---- text tokens -------------------------------------------------------------------------------------
INSTRUCTIONS = ["Reach the red goal position", "press the button-top-down!", "Reach the puck"]


def test_text_vocabulary_and_encoding():
    tok = TextTokenizer().fit(INSTRUCTIONS)
    assert tok.vocab[:3] == ("[PAD]", "[UNK]", "[SEP]") and tok.vocab[3:13] == tuple("0123456789")
    assert tok.vocab[13] == "frame"
    assert tok.vocab[14:] == tuple(sorted({"reach", "the", "red", "goal", "position", "press", "button", "top",
                                           "down", "puck"}))
    ids = tok.encode_instruction("Press the BUTTON", max_len=6)
    assert len(ids) == 6 and ids[3:] == [tok.pad_id] * 3
    assert tok.decode(ids) == ["press", "the", "button"]
    assert tok.decode(ids, skip_pad=False)[-1] == "[PAD]"
    assert tok.unknown_count == 0 and tok.vocab_size == 14 + 10


def test_text_unknown_and_truncation():
    tok = TextTokenizer().fit(INSTRUCTIONS)
    ids = tok.encode_instruction("reach the blue blue cube", max_len=8)
    assert ids[:5] == [tok.token_to_id("reach"), tok.token_to_id("the"), tok.unk_id, tok.unk_id, tok.unk_id]
    assert tok.unknown_count == 3 and tok.unknown_words["blue"] == 2
    with pytest.warns(InstructionTruncatedWarning, match="max_len=2"):
        ids = tok.encode_instruction("reach the red goal", max_len=2)
    assert ids == [tok.token_to_id("reach"), tok.token_to_id("the")] and tok.truncated == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert tok.encode_instruction("", max_len=3) == [tok.pad_id] * 3
    with pytest.raises(TextTokenError, match="max_len"):
        tok.encode_instruction("reach", max_len=0)
    with pytest.raises(TextTokenError, match="not fitted"):
        TextTokenizer().encode_instruction("reach", 4)


def test_frame_index_tokens():
    tok = TextTokenizer().fit(INSTRUCTIONS)
    assert tok.decode(tok.encode_frame_index(12)) == ["frame", "1", "2"]
    assert tok.decode(tok.encode_frame_index(0)) == ["frame", "0"]
    assert tok.decode_frame_index(tok.encode_frame_index(np.int64(507))) == 507
    for bad in (-1, 1.0, True, "3"):
        with pytest.raises(TextTokenError, match="index"):
            tok.encode_frame_index(bad)


def test_text_save_load(tmp_path):
    tok = TextTokenizer().fit(INSTRUCTIONS)
    loaded = TextTokenizer.load(tok.save(tmp_path / "text"))
    assert loaded.vocab == tok.vocab
    assert loaded.encode_instruction(INSTRUCTIONS[1], 10) == tok.encode_instruction(INSTRUCTIONS[1], 10)
    (tmp_path / "text" / "text_tokenizer.json").write_text(json.dumps({"vocab": ["x"]}))
    with pytest.raises(TextTokenError, match="format"):
        TextTokenizer.load(tmp_path / "text")


def test_progress_tokens():
    assert PROGRESS_VALUES == ("0.0", "0.1", "0.2", "0.3", "0.4", "0.5", "0.6", "0.7", "0.8", "0.9", "1.0")
    assert progress_to_token(0.0) == 0 and progress_to_token(1.0) == 10 and progress_to_token(1) == 10
    assert progress_to_token(0.04) == 0 and progress_to_token(0.06) == 1 and progress_to_token(0.96) == 10
    assert progress_to_token(np.float32(0.3)) == 3
    for t, text in enumerate(PROGRESS_VALUES):
        assert token_to_progress(t) == float(text) and progress_to_token(float(text)) == t
    for v in np.linspace(0.0, 1.0, 101):
        assert abs(token_to_progress(progress_to_token(v)) - v) <= 0.05 + 1e-12
    for bad in (-0.01, 1.01, float("nan"), float("inf"), "0.5", None, True):
        with pytest.raises(TextTokenError, match="value"):
            progress_to_token(bad)
    for bad in (-1, 11, 1.0, True):
        with pytest.raises(TextTokenError, match="token"):
            token_to_progress(bad)


def test_the_unmerged_vocabulary_gives_one_token_per_coefficient():
    """``fast_vocab_size = 0`` (the alphabet size): no BPE merges, so every Δ chunk is exactly Δ·A tokens and
    each token is one quantised coefficient; the base symbols' ids run in value order."""
    chunks = _chunks(0, "smooth") + _chunks(1, "noisy")
    size = unmerged_vocab_size(10.0, 8)
    tok = FastActionTokenizer().fit(chunks, vocab_size=size, scale=10.0, stats=STATS)
    m = tok.max_magnitude
    assert tok.vocab_size == size == 2 * m + 2  # [PAD] and the 2M + 1 symbols, nothing merged
    for delta in (2, 4, 8):
        for chunk in _chunks(20 + delta, "noisy", n=20, lengths=(delta, delta)):
            assert len(tok.encode(chunk)) == delta * A
    ids = tok.base_symbol_ids()
    assert len(ids) == 2 * m + 1 and tok.pad_id not in ids
    assert [tok._bpe.id_to_token(i) for i in ids] == [chr(SYMBOL_BASE + j) for j in range(2 * m + 1)]
    zero = tok.encode(np.tile(((Q01 + Q99) / 2).astype(np.float32), (4, 1)))  # normalises to 0: every coefficient 0
    assert zero == [ids[m]] * (4 * A)
