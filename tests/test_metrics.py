"""Pixel, ranking, aggregate and action-corruption metrics against references (skimage, scipy, hand values).

The LPIPS-based metrics are in test_metrics_lpips.py.
"""

import math
import warnings

import numpy as np
import pytest
from scipy import ndimage, stats

from metrics import (
    PSNR,
    PSNR_CAP_DB,
    SSIM,
    Aggregate,
    bootstrap_ci,
    bootstrap_paired,
    corrupt_chunks,
    derangement,
    fisher_z_interval,
    kendall_tau,
    leave_one_run_out,
    mmrv,
    mmrv_sign,
    pearson_r,
    permutation_p,
    psnr,
    shuffle_chunks,
    spearman_rho,
    ssim,
)
from metrics.ranking import EXACT_PERMUTATION_MAX, MMRV_CONVENTIONS, MMRV_METRIC

skm = pytest.importorskip("skimage.metrics")


def _frames(n, h=32, w=32, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, h, w, 3), dtype=np.uint8)


def _smooth(n, h=48, w=40, seed=0):
    """Smooth, correlated-looking images (blurred noise plus a gradient)."""
    rng = np.random.default_rng(seed)
    noise = ndimage.gaussian_filter(rng.normal(size=(n, h, w, 3)), sigma=(0, 4, 4, 0))
    ramp = np.linspace(0, 1, w)[None, None, :, None]
    img = 128 + 600 * noise + 80 * ramp
    return np.clip(img, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------- PSNR / SSIM


def test_psnr_matches_formula_and_skimage():
    x, y = _frames(4, seed=1), _frames(4, seed=2)
    got = psnr(x, y)
    assert got.shape == (4,) and got.dtype == np.float64
    for i in range(4):
        mse = np.mean((x[i].astype(np.float64) - y[i]) ** 2)
        assert got[i] == pytest.approx(10 * math.log10(255.0**2 / mse), abs=1e-10)
        assert got[i] == pytest.approx(skm.peak_signal_noise_ratio(y[i], x[i], data_range=255), abs=1e-10)


def test_psnr_identical_is_capped_and_cap_is_upper_bound():
    x = _frames(3)
    assert np.all(psnr(x, x) == PSNR_CAP_DB)
    y = x.copy()
    y[0, 0, 0, 0] ^= 1  # one grey level off in one channel of one pixel: large but finite
    p = psnr(x, y)
    assert p[0] < PSNR_CAP_DB and p[1] == PSNR_CAP_DB
    big = np.zeros((1, 400, 400, 3), np.uint8)
    big2 = big.copy()
    big2[0, 0, 0, 0] = 1  # would be 106 dB: clipped to the cap, never above it
    assert psnr(big, big2)[0] == PSNR_CAP_DB


@pytest.mark.parametrize("kind", ["random", "smooth"])
def test_ssim_matches_skimage(kind):
    if kind == "random":
        x, y = _frames(3, 32, 36, seed=3), _frames(3, 32, 36, seed=4)
    else:
        x = _smooth(3, seed=5)
        y = np.clip(x.astype(int) + np.random.default_rng(6).integers(-20, 21, x.shape), 0, 255).astype(np.uint8)
    got = ssim(x, y)
    assert got.shape == (3,) and got.dtype == np.float64
    for i in range(3):
        ref = skm.structural_similarity(
            x[i], y[i], gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=255, channel_axis=-1
        )
        assert got[i] == pytest.approx(ref, abs=1e-4)


def test_ssim_identical_is_one_and_small_frames_rejected():
    x = _smooth(2)
    np.testing.assert_allclose(ssim(x, x), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match="11x11"):
        ssim(x[:, :10], x[:, :10])


@pytest.mark.parametrize("fn", [psnr, ssim])
def test_pixel_metrics_validate_input(fn):
    x = _frames(2)
    with pytest.raises(ValueError, match=r"x: .*uint8.*float32"):
        fn(x.astype(np.float32), x)
    with pytest.raises(ValueError, match=r"y: .*\(N, H, W, 3\).*\(2, 32, 32\)"):
        fn(x, x[..., 0])
    with pytest.raises(ValueError, match=r"x and y: .*same shape"):
        fn(x, x[:1])
    with pytest.raises(ValueError, match="x: .*list"):
        fn(list(x), x)


@pytest.mark.parametrize("cls", [PSNR, SSIM])
def test_pixel_classes_accumulate_like_all_at_once(cls):
    x, y = _smooth(7, seed=7), _smooth(7, seed=8)
    once, parts = cls(), cls()
    once.update(x, y)
    for s in (slice(0, 2), slice(2, 5), slice(5, 7)):
        parts.update(x[s], y[s])
    a, b = once.compute(), parts.compute()
    assert a == b and a.n == 7 and cls.higher_is_better
    ref = psnr(x, y) if cls is PSNR else ssim(x, y)
    assert a.value == pytest.approx(ref.mean())
    parts.reset()
    assert parts.compute().n == 0 and math.isnan(parts.compute().value)


def test_metric_directions_are_one_table():
    """The metric classes and the suites' aggregates read the metrics package's directions."""
    from metrics import HIGHER_IS_BETTER, LPIPS, DeltaLPIPS, higher_is_better

    assert (PSNR.higher_is_better, SSIM.higher_is_better) == (HIGHER_IS_BETTER["psnr"], HIGHER_IS_BETTER["ssim"])
    assert (LPIPS.higher_is_better, DeltaLPIPS.higher_is_better) == (HIGHER_IS_BETTER["lpips"],
                                                                     HIGHER_IS_BETTER["delta_lpips"])
    assert higher_is_better("pearson_r") and not higher_is_better("mmrv") and not higher_is_better("round_trip")
    with pytest.raises(KeyError, match="'fvd' has no declared direction"):
        higher_is_better("fvd")

    from harness.suites import scoring

    assert not hasattr(scoring, "HIGHER_IS_BETTER")
    values = np.array([1.0, 2.0, 3.0])
    assert scoring.mean_metric("psnr", values, {}, 10, 0).higher_is_better is True
    assert scoring.mean_metric("fvd", values, {}, 10, 0, higher_is_better=False).higher_is_better is False
    with pytest.raises(KeyError, match="fvd"):
        scoring.mean_metric("fvd", values, {}, 10, 0)


# ---------------------------------------------------------------- Pearson r / MMRV


def test_pearson_matches_scipy():
    rng = np.random.default_rng(0)
    r, s = rng.random(8), rng.random(8)
    assert pearson_r(r, s) == pytest.approx(stats.pearsonr(r, s)[0], abs=1e-12)
    assert pearson_r([0.1, 0.5], [0.3, 0.2]) == pytest.approx(-1.0)
    assert isinstance(pearson_r(list(r), list(s)), float)


def test_pearson_undefined_is_nan_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert math.isnan(pearson_r([0.5, 0.5, 0.5], [0.1, 0.2, 0.3]))
        assert math.isnan(pearson_r([0.1, 0.2, 0.3], [0.0, 0.0, 0.0]))
        assert math.isnan(pearson_r([0.3], [0.2]))
        assert math.isnan(pearson_r([], []))
    with pytest.raises(ValueError, match="real and imagined"):
        pearson_r([0.1, 0.2], [0.1, 0.2, 0.3])


def test_mmrv_hand_cases():
    R = [0.1, 0.5, 0.9]
    assert mmrv(R, [0.2, 0.6, 0.7]) == 0.0  # same order
    # Fully reversed: i=0 worst violation vs j=2 (0.8), i=1 vs either (0.4), i=2 vs j=0 (0.8).
    assert mmrv(R, [0.9, 0.5, 0.1]) == pytest.approx((0.8 + 0.4 + 0.8) / 3)
    # One swapped pair (policies 1 and 2): 0.4 for each of them, 0 for policy 0.
    assert mmrv(R, [0.1, 0.9, 0.5]) == pytest.approx(0.8 / 3)


def test_mmrv_ties_and_edges():
    # Imagined tie where real differs (strict comparisons): pair (0, 1): S_0 > S_1 and R_0 > R_1 are both False,
    # no violation; pair (1, 0): S_1 > S_0 is False but R_1 > R_0 is True, a violation of |0.4| for i = 1.
    assert mmrv([0.1, 0.5], [0.3, 0.3]) == pytest.approx(0.4 / 2)
    # Real tie: magnitude |R_i - R_j| = 0, so any ordering of S costs nothing.
    assert mmrv([0.5, 0.5], [0.1, 0.9]) == 0.0
    assert mmrv([0.7], [0.1]) == 0.0
    assert math.isnan(mmrv([], []))
    with pytest.raises(ValueError, match="equal lengths"):
        mmrv([0.1, 0.2, 0.3], [0.1, 0.2])
    with pytest.raises(ValueError, match="real: .*1-D"):
        mmrv([[0.1, 0.2]], [0.1, 0.2])


# ---------------------------------------------------------------- bootstrap


def test_bootstrap_empty_single_and_nan_dropping():
    for e in (bootstrap_ci([]), bootstrap_ci([math.nan, math.nan])):
        assert isinstance(e, Aggregate) and e.n == 0
        assert all(math.isnan(v) for v in (e.value, e.ci_low, e.ci_high))
    assert bootstrap_ci([0.3]) == Aggregate(0.3, 0.3, 0.3, 1)
    a = bootstrap_ci([1.0, math.nan, 3.0, 2.0])
    assert a.n == 3 and a.value == pytest.approx(2.0)
    assert a == bootstrap_ci([1.0, 3.0, 2.0])


def test_bootstrap_deterministic_and_contains_mean():
    v = np.random.default_rng(1).exponential(size=50)
    a, b = bootstrap_ci(v, seed=3), bootstrap_ci(v, seed=3)
    assert a == b
    assert bootstrap_ci(v, seed=4) != a
    assert a.ci_low < a.value < a.ci_high and a.value == pytest.approx(v.mean())
    wide = bootstrap_ci(v, confidence=0.99)
    narrow = bootstrap_ci(v, confidence=0.5)
    assert wide.ci_low <= narrow.ci_low and narrow.ci_high <= wide.ci_high
    c = bootstrap_ci([0.25] * 9)
    assert c.ci_low == c.value == c.ci_high == 0.25
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_ci(v, confidence=95)


def test_bootstrap_paired():
    rng = np.random.default_rng(2)
    R = rng.random(10)
    S = R + 0.1 * rng.normal(size=10)
    for fn in (pearson_r, mmrv):
        a = bootstrap_paired(fn, R, S, seed=5)
        assert a == bootstrap_paired(fn, R, S, seed=5)
        assert a.n == 10 and a.value == pytest.approx(fn(R, S))
        assert a.ci_low <= a.value <= a.ci_high
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # constant resamples of r are NaN: ignored, and silent
        small = bootstrap_paired(pearson_r, [0.1, 0.9, 0.5], [0.2, 0.8, 0.4], n_resamples=200)
    assert small.n == 3 and math.isfinite(small.ci_low)
    assert bootstrap_paired(mmrv, [], []).n == 0
    assert math.isnan(bootstrap_paired(pearson_r, [0.5, 0.5], [0.1, 0.2]).ci_low)
    with pytest.raises(ValueError):
        bootstrap_paired(mmrv, [0.1], [0.1, 0.2])


# ---------------------------------------------------------------- action corruption (App. B)


def _episode_chunks(lengths, delta=3, dim=4):
    """Episode i's chunks all hold the value 10 i + k / 100 (episode and chunk index readable back)."""
    return [
        (10.0 * i + np.arange(k)[:, None, None] / 100.0) * np.ones((k, delta, dim), np.float32)
        for i, k in enumerate(lengths)
    ]


def test_derangement_is_a_fixed_point_free_permutation():
    for seed in range(200):
        n = 2 + seed % 9
        p = derangement(n, np.random.default_rng(seed))
        assert sorted(p.tolist()) == list(range(n))
        assert np.all(p != np.arange(n))
    # Uniform over the 2 derangements of 3 elements (there are exactly 2).
    rng = np.random.default_rng(0)
    counts = {}
    for _ in range(400):
        k = tuple(derangement(3, rng))
        counts[k] = counts.get(k, 0) + 1
    assert set(counts) == {(1, 2, 0), (2, 0, 1)} and min(counts.values()) > 150
    for bad in (0, 1):
        with pytest.raises(ValueError, match="n: "):
            derangement(bad, rng)


def test_shuffle_chunks_takes_the_permuted_episode_and_keeps_lengths():
    lengths = [4, 2, 5]
    chunks = _episode_chunks(lengths)
    perm = np.array([1, 2, 0])
    out = shuffle_chunks(chunks, perm)
    assert [o.shape for o in out] == [c.shape for c in chunks]
    for i, o in enumerate(out):
        j = perm[i]
        for k in range(lengths[i]):
            np.testing.assert_array_equal(o[k], chunks[j][k % lengths[j]])
    with pytest.raises(ValueError, match="perm"):
        shuffle_chunks(chunks, [0, 0, 1])
    with pytest.raises(ValueError, match=r"chunks\[1\]"):
        shuffle_chunks([chunks[0], chunks[1][:, :, :2]], [1, 0])


def test_corrupt_chunks_p0_p1_and_counts():
    lengths = [3, 6, 2, 4]
    chunks = _episode_chunks(lengths)
    same, n0 = corrupt_chunks(chunks, 0.0, np.random.default_rng(0))
    assert n0 == 0
    for a, b in zip(same, chunks):
        np.testing.assert_array_equal(a, b)
        assert a is not b
    out, n1 = corrupt_chunks(chunks, 1.0, np.random.default_rng(1))
    assert n1 == sum(lengths)
    donors_seen = set()
    for i, o in enumerate(out):
        assert o.shape == chunks[i].shape
        for k in range(lengths[i]):
            j = int(round(o[k, 0, 0] // 10))
            assert j != i  # every chunk from another episode...
            np.testing.assert_array_equal(o[k], chunks[j][k % lengths[j]])  # ...at position k mod K_j
            donors_seen.add(j)
    assert donors_seen == {0, 1, 2, 3}
    half, nh = corrupt_chunks(chunks, 0.5, np.random.default_rng(2))
    changed = sum(int(np.sum(np.any(a != b, axis=(1, 2)))) for a, b in zip(half, chunks))
    assert changed == nh and 0 < nh < sum(lengths)
    again, _ = corrupt_chunks(chunks, 0.5, np.random.default_rng(2))
    assert all(np.array_equal(a, b) for a, b in zip(half, again))
    for bad in (-0.1, 1.5, math.nan):
        with pytest.raises(ValueError, match="p: "):
            corrupt_chunks(chunks, bad, np.random.default_rng(0))


def test_progress_exact_match_on_the_token_grid():
    import numpy as np
    import pytest

    from metrics import progress_exact_match

    assert progress_exact_match([0.2, 0.4, 1.0], [0.2, 0.4, 1.0]) == 1.0
    assert progress_exact_match([0.3, 0.4], [0.25, 0.6]) == 0.5  # 0.25 rounds up to 0.3, as the progress token
    assert progress_exact_match(np.array([0.0, 0.1]), np.array([0.04, 0.16])) == 0.5
    assert np.isnan(progress_exact_match([], []))
    with pytest.raises(ValueError, match="same length"):
        progress_exact_match([0.1], [0.1, 0.2])


def test_delta_lpips_between_compares_changes_from_any_reference():
    import numpy as np

    import metrics

    rng = np.random.default_rng(0)
    a, b = (rng.integers(20, 230, (3, 32, 32, 3), dtype=np.uint8) for _ in range(2))
    still = metrics.delta_lpips_between(a, a, b, a)  # no predicted change: d(0, norm(b - a)) > 0
    exact = metrics.delta_lpips_between(b, a, b, a)
    assert np.all(still > 0.1) and np.allclose(exact, 0.0, atol=1e-6)
    # a constant offset of both frames (a re-rendered scene) cancels in the difference
    offset = rng.integers(-15, 15, (32, 32, 3))  # the same rendering error in the prediction and its reference
    render = lambda x: (x.astype(int) + offset).astype(np.uint8)  # noqa: E731
    assert np.allclose(metrics.delta_lpips_between(render(b), render(a), b, a), exact, atol=1e-6)
    # the same as ΔLPIPS's first step, where the reference of both is o_0
    (first,) = metrics.delta_lpips_many([b[:1]], [np.stack([a[0], b[0]])])
    assert np.isclose(metrics.delta_lpips_between(b[:1], a[:1], b[:1], a[:1])[0], 0.0, atol=1e-6)
    assert np.isclose(metrics.delta_lpips_between(a[:1], a[:1], b[:1], a[:1])[0],
                      metrics.delta_lpips_many([a[:1]], [np.stack([a[0], b[0]])])[0].value)
    assert first.value < 1e-6


# ---- ranking statistics for few policies (docs/metrics.md#ranking-over-few-policies) ---------------------------
def test_mmrv_conventions_differ_on_ties():
    R = [0.1, 0.5, 0.9]
    # an imagined tie between policies 0 and 1 (real 0.1 < 0.5): tie-inclusive, policy 1's row violates (0.4);
    # the sign convention never counts a tie
    assert mmrv(R, [0.2, 0.2, 0.8]) == pytest.approx(0.4 / 3)
    assert mmrv_sign(R, [0.2, 0.2, 0.8]) == 0.0
    # a constant estimator (copy-last): perfect under the sign convention, R_i - min R per row under the other
    assert mmrv_sign(R, [0.3, 0.3, 0.3]) == 0.0
    assert mmrv(R, [0.3, 0.3, 0.3]) == pytest.approx((0.0 + 0.4 + 0.8) / 3)
    # without ties the two agree (the reversed case of test_mmrv_hand_cases)
    assert mmrv_sign(R, [0.9, 0.5, 0.1]) == pytest.approx((0.8 + 0.4 + 0.8) / 3) == mmrv(R, [0.9, 0.5, 0.1])
    assert set(MMRV_METRIC) == set(MMRV_CONVENTIONS) and MMRV_METRIC["tie-inclusive"] == "mmrv"
    with pytest.raises(ValueError, match="convention 'strict' is not one of"):
        mmrv(R, R, convention="strict")


def test_rank_correlations_hand_values():
    # one adjacent swap among four: Σd² = 2, ρ = 1 - 6·2/(4·15) = 0.8; 5 concordant, 1 discordant: τ = 4/6
    assert spearman_rho([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)
    assert kendall_tau([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(4 / 6)
    # τ-b with a tie in S: 5 concordant, 0 discordant, 1 tied pair in S: 5 / sqrt(6 · 5)
    assert kendall_tau([1, 2, 3, 4], [1, 2, 2, 4]) == pytest.approx(5 / math.sqrt(30))
    assert math.isnan(spearman_rho([0.1, 0.2, 0.3], [0.5, 0.5, 0.5]))
    assert math.isnan(kendall_tau([0.1], [0.2]))


def test_fisher_z_interval_reference_values():
    # r = 0.5 over 10 policies: the textbook 95% interval (R's cor.test gives -0.189, 0.859)
    lo, hi = fisher_z_interval(0.5, 10)
    assert (lo, hi) == (pytest.approx(-0.18918, abs=1e-5), pytest.approx(0.85915, abs=1e-5))
    lo, hi = fisher_z_interval(-0.3, 12, confidence=0.99)
    assert (lo, hi) == (pytest.approx(-0.82367, abs=1e-5), pytest.approx(0.49984, abs=1e-5))
    assert fisher_z_interval(1.0, 10) == (1.0, 1.0)
    assert all(math.isnan(v) for v in fisher_z_interval(0.9, 3))
    assert all(math.isnan(v) for v in fisher_z_interval(math.nan, 10))


def test_permutation_p_is_exact_against_scipy():
    rng = np.random.default_rng(3)
    r = rng.random(7)
    s = r + rng.normal(0, 0.2, 7)
    for alternative in ("greater", "less"):
        ref = stats.permutation_test((s,), lambda x: np.corrcoef(r, x)[0, 1], permutation_type="pairings",
                                     n_resamples=np.inf, alternative=alternative).pvalue
        p, exact = permutation_p(r, s, alternative)
        assert exact and p == pytest.approx(ref, rel=1e-12)
    # two-sided: |r| at least as large as observed, by brute force over all 7! pairings
    import itertools
    obs = abs(np.corrcoef(r, s)[0, 1])
    brute = np.mean([abs(np.corrcoef(r, s[list(q)])[0, 1]) >= obs - 1e-12 for q in itertools.permutations(range(7))])
    assert permutation_p(r, s, "two-sided")[0] == pytest.approx(brute)


def test_permutation_p_smallest_values_and_ties():
    assert permutation_p([0.1, 0.2, 0.3, 0.4], [0.0, 0.1, 0.5, 0.9]) == (pytest.approx(1 / 24), True)
    # ties in the imagined rates: pairings equal to the observed one count as "as extreme"
    p, _ = permutation_p([0.1, 0.2, 0.3], [0.0, 0.0, 1.0])
    assert p == pytest.approx(2 / 6)  # the two pairings that put 1.0 on the best real policy
    assert math.isnan(permutation_p([0.1, 0.2, 0.3], [0.4, 0.4, 0.4])[0])
    with pytest.raises(ValueError, match="alternative must be"):
        permutation_p([0.1, 0.2, 0.3], [0.1, 0.2, 0.3], "both")


def test_permutation_p_beyond_exact_size_samples_and_says_so():
    n = EXACT_PERMUTATION_MAX + 2
    r = np.linspace(0, 1, n)
    p, exact = permutation_p(r, r[::-1].copy(), "greater")
    assert not exact and p == pytest.approx(1.0)
    p, exact = permutation_p(r, r, "greater")  # only the observed pairing (and no sample) reaches r = 1
    assert not exact and 0 < p < 1e-4


def test_leave_one_run_out_range():
    real = [0.1, 0.2, 0.3, 0.6, 0.7, 0.9]
    imagined = [0.1, 0.2, 0.3, 0.6, 0.7, 0.0]  # run "c" (the best real policy) is mis-ranked
    runs = ["a", "a", "b", "b", "c", "c"]
    lo, hi, per_run = leave_one_run_out(pearson_r, real, imagined, runs)
    assert list(per_run) == ["a", "b", "c"]
    assert per_run["c"] == pytest.approx(1.0)  # without run c the ranking is perfect
    assert per_run["a"] == pytest.approx(pearson_r(real[2:], imagined[2:]))
    assert lo == min(per_run.values()) and hi == pytest.approx(1.0) and lo < 0.5
    assert all(math.isnan(v) for v in leave_one_run_out(pearson_r, real, imagined, ["a"] * 6)[:2])  # one run
    with pytest.raises(ValueError, match="runs has 2 entries, expected one per policy"):
        leave_one_run_out(pearson_r, real, imagined, ["a", "b"])
