"""LPIPS, ΔLPIPS and round-trip against the ``lpips`` package itself, and the pretrained/random backbone logic."""

import math
import warnings

import lpips
import numpy as np
import pytest
import torch

from metrics import (
    LPIPS,
    DeltaLPIPS,
    delta_lpips,
    delta_lpips_many,
    lpips_distance,
    lpips_many,
    lpips_net,
    round_trip,
)

# The trunk's sources, its check and the random fallback are tested in test_lpips_trunk.py; here d(x, y) is
# compared with the lpips package itself on the pretrained trunk the harness uses.
@pytest.fixture(scope="module")
def net():
    n = lpips_net(require_pretrained=True)
    assert n.name == "lpips[alex]"
    return n


@pytest.fixture(scope="module")
def ref(net):
    """The package's own ``lpips.LPIPS.forward``, given the converted pretrained trunk our net loaded."""
    with torch.random.fork_rng(devices=[]), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = lpips.LPIPS(net="alex", version="0.1", pnet_rand=True, verbose=False)
    r.net.load_state_dict(net.model.net.state_dict())
    return r.eval()


def _ref_d(ref, x, y):
    """Reference d on float (N, 3, H, W) tensors in [-1, 1] units."""
    with torch.no_grad():
        return ref(x, y).flatten().double().numpy()


def _to_signed(a):
    return torch.from_numpy(a).permute(0, 3, 1, 2).float() / 127.5 - 1


def _frames(n, h=32, w=32, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, h, w, 3), dtype=np.uint8)


def _square_video(positions, size=32, seed=0):
    """Frames (len(positions), size, size, 3): a textured background and an 8x8 bright square at (r, c)."""
    rng = np.random.default_rng(seed)
    bg = rng.integers(40, 90, (size, size, 3), dtype=np.uint8)
    out = np.repeat(bg[None], len(positions), axis=0)
    for t, (r, c) in enumerate(positions):
        out[t, r : r + 8, c : c + 8] = (230, 200, 40)
    return out


# ---------------------------------------------------------------- d(x, y) against the package


def test_lpips_matches_reference_package(net, ref):
    x, y = _frames(6, seed=1), _frames(6, seed=2)
    y[3:] = x[3:] // 2 + 60  # some similar pairs as well as unrelated ones
    got = lpips_distance(x, y, net)
    assert got.shape == (6,) and got.dtype == np.float64
    np.testing.assert_allclose(got, _ref_d(ref, _to_signed(x), _to_signed(y)), atol=1e-5)
    np.testing.assert_allclose(lpips_distance(x, y, net, batch_size=4), got, atol=1e-6)
    np.testing.assert_array_equal(lpips_distance(x, x, net), 0.0)
    np.testing.assert_allclose(lpips_distance(x, y), got, atol=1e-6)  # net=None -> the cached lpips_net()
    assert lpips_distance(x[:0], y[:0], net).shape == (0,)


def test_lpips_validates_input(net):
    x = _frames(2)
    with pytest.raises(ValueError, match=r"x: .*uint8.*float64"):
        lpips_distance(x.astype(np.float64), x, net)
    with pytest.raises(ValueError, match=r"x and y: .*same shape"):
        lpips_distance(x, _frames(2, 40, 40), net)
    with pytest.raises(ValueError, match=r"y: .*\(N, H, W, 3\)"):
        lpips_distance(x, x[..., :1], net)
    with pytest.raises(ValueError, match="at least 31x31"):
        lpips_distance(x[:, :20, :20], x[:, :20, :20], net)
    with pytest.raises(ValueError, match="batch_size"):
        lpips_distance(x, x, net, batch_size=0)


def test_round_trip_is_d_of_first_and_last(net):
    first, last = _frames(3, seed=3), _frames(3, seed=4)
    np.testing.assert_allclose(round_trip(first, last, net), lpips_distance(first, last, net), atol=1e-7)
    with pytest.raises(ValueError, match="first and last"):
        round_trip(first, last[:2], net)


def test_lpips_many_equals_per_episode(net):
    preds = [_frames(k, h, h, seed=k) for k, h in ((3, 32), (5, 32), (0, 32), (2, 40))]
    gts = [_frames(p.shape[0], p.shape[1], p.shape[2], seed=10 + i) for i, p in enumerate(preds)]
    many = lpips_many(preds, gts, net, batch_size=4)  # batches cross episode boundaries
    assert [m.shape for m in many] == [(3,), (5,), (0,), (2,)]
    for m, p, g in zip(many, preds, gts):
        np.testing.assert_allclose(m, lpips_distance(p, g, net), atol=1e-6)
    with pytest.raises(ValueError, match=r"preds\[1\] and gts\[1\]"):
        lpips_many(preds[:2], [gts[0], gts[0]], net)


# ---------------------------------------------------------------- ΔLPIPS (Sec. 4.2.1)

# Square moves at steps 0 and 2 (and 4); o_2 = o_1 and o_4 = o_3 are static steps 1 and 3.
_POS = [(2, 2), (6, 9), (6, 9), (14, 12), (14, 12), (20, 20)]


def test_delta_exact_prediction_is_zero_and_static_steps_counted(net):
    gt = _square_video(_POS)
    res = delta_lpips(gt[1:], gt, net)
    assert res.n_used == 3 and res.n_excluded == 2 and res.value == 0.0
    assert res.per_step.shape == (5,) and res.per_step.dtype == np.float64
    assert np.isnan(res.per_step[[1, 3]]).all() and (res.per_step[[0, 2, 4]] == 0).all()


def test_delta_copy_last_is_positive(net):
    gt = _square_video(_POS)
    res = delta_lpips(np.repeat(gt[:1], 5, axis=0), gt, net)  # norm(0) = 0: d(0, norm(Δo)) > 0
    assert res.value > 0 and res.n_used == 3
    assert np.all(res.per_step[[0, 2, 4]] > 0)


def test_delta_step_matches_manual_normalisation(net, ref):
    gt = _square_video(_POS)
    pred = _square_video([(3, 3), (7, 8), (12, 12), (15, 12), (19, 21)], seed=1)
    res = delta_lpips(pred, gt, net)

    def norm(a, b):
        d = (a.astype(np.float32) - b.astype(np.float32)) / 127.5
        d = d / np.sqrt(np.mean(d**2) + 1e-8)
        return torch.from_numpy(d[None]).permute(0, 3, 1, 2)

    for k, prev in ((0, gt[0]), (2, pred[1])):  # ô_0 = o_0; later steps difference the prediction itself
        want = _ref_d(ref, norm(pred[k], prev), norm(gt[k + 1], gt[k]))[0]
        assert res.per_step[k] == pytest.approx(want, abs=1e-5)
    assert res.value == pytest.approx(np.nanmean(res.per_step))


def test_delta_all_static_is_nan_and_threshold_is_an_argument(net):
    gt = np.repeat(_square_video([(4, 4)]), 4, axis=0)
    res = delta_lpips(gt[1:], gt, net)
    assert math.isnan(res.value) and res.n_used == 0 and res.n_excluded == 3
    tiny = gt.copy()
    tiny[2, 0, 0, 0] += 1  # one grey level in one pixel: below half a grey level of RMS
    assert delta_lpips(tiny[1:], tiny, net).n_used == 0
    low = delta_lpips(tiny[1:], tiny, net, threshold=0.0)
    assert low.n_used == 3 and low.value == 0.0
    with pytest.raises(ValueError, match="threshold"):
        delta_lpips(tiny[1:], tiny, net, threshold=-1.0)
    empty = delta_lpips(gt[:0], gt[:1], net)  # a rollout of no steps: nothing to score, not 0
    assert math.isnan(empty.value) and (empty.n_used, empty.n_excluded) == (0, 0) and empty.per_step.shape == (0,)


def test_delta_validates_lengths(net):
    gt = _square_video(_POS)
    with pytest.raises(ValueError, match=r"pred: .*\(5, H, W, 3\).*\(6, 32, 32, 3\)"):
        delta_lpips(gt, gt, net)
    with pytest.raises(ValueError, match="pred and gt"):
        delta_lpips(_frames(5, 40, 40), gt, net)
    with pytest.raises(ValueError, match="gt: .*uint8"):
        delta_lpips(gt[1:], gt.astype(np.float32), net)


def test_delta_many_equals_one_at_a_time(net):
    gts = [_square_video(_POS, seed=s) for s in range(3)] + [_square_video([(0, 0), (9, 9), (20, 5)], size=40)]
    gts.append(np.repeat(gts[0][:1], 3, axis=0))  # all static
    preds = [np.roll(g[1:], 1, axis=2) for g in gts]
    many = delta_lpips_many(preds, gts, net, batch_size=2)
    for m, p, g in zip(many, preds, gts):
        one = delta_lpips(p, g, net)
        assert (m.n_used, m.n_excluded) == (one.n_used, one.n_excluded)
        np.testing.assert_allclose(m.per_step, one.per_step, atol=1e-6)
    assert math.isnan(many[-1].value) and many[-1].n_used == 0


# ---------------------------------------------------------------- stateful classes


def test_lpips_class_accumulates_like_all_at_once(net):
    x, y = _frames(7, seed=5), _frames(7, seed=6)
    once, parts = LPIPS(net), LPIPS(net)
    once.update(x, y)
    for s in (slice(0, 3), slice(3, 4), slice(4, 7)):
        parts.update(x[s], y[s])
    a, b = once.compute(), parts.compute()
    assert a.n == b.n == 7 and a.value == pytest.approx(b.value, abs=1e-6)
    assert a.value == pytest.approx(lpips_distance(x, y, net).mean(), abs=1e-9)
    assert once.name == net.name and LPIPS.higher_is_better is False
    once.reset()
    assert once.compute().n == 0


def test_delta_class_accumulates_like_all_at_once(net):
    gts = [_square_video(_POS, seed=s) for s in range(3)] + [np.repeat(_square_video([(1, 1)]), 3, axis=0)]
    preds = [np.roll(g[1:], 2, axis=1) for g in gts]
    once, parts = DeltaLPIPS(net), DeltaLPIPS(net)
    once.update_many(preds, gts)
    for p, g in zip(preds, gts):
        parts.update(p, g)
    a, b = once.compute(), parts.compute()
    assert a.n == b.n == 3  # the all-static rollout is NaN: not counted
    assert a.value == pytest.approx(b.value, abs=1e-6)
    assert (once.n_used, once.n_excluded) == (parts.n_used, parts.n_excluded) == (9, 8)
    assert once.name == "delta_" + net.name and DeltaLPIPS.higher_is_better is False
    once.reset()
    assert once.compute().n == 0 and once.n_excluded == 0
