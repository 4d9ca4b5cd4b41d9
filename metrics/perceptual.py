"""LPIPS, ΔLPIPS (Sec. 4.2.1) and round-trip (Sec. 4.2.2) distances on uint8 frames.

Every function takes uint8 RGB frames, channels last, and returns float64 numpy arrays. Pairs from many
episodes are scored in shared batches of ``batch_size`` pairs, so a suite pays for few large forward passes
instead of many small ones (``lpips_many``, ``delta_lpips_many``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from metrics._checks import check_batch_size, check_frames, check_list, check_pair
from metrics.lpips_model import LpipsNet, lpips_net

# ΔLPIPS drops ground-truth steps without motion (docs/metrics.md): norm() of a near-zero difference image is noise
# blown up to unit RMS. The threshold is an RMS in [-1, 1] units; one grey level is 2/255 there, so 1/255 is
# half a grey level -- below what 8-bit frames can express as a consistent change.
MOTION_RMS_THRESHOLD = 1.0 / 255.0
# norm(x) = x / sqrt(mean(x^2) + eps) (docs/metrics.md); eps keeps norm(0) = 0 finite.
NORM_EPS = 1e-8


@dataclass(frozen=True, eq=False)
class DeltaLpipsResult:
    """ΔLPIPS of one rollout.

    ``value``: mean of ``per_step`` over used steps (NaN if none); ``n_used`` / ``n_excluded``: steps scored /
    dropped for lack of ground-truth motion (``n_used + n_excluded == K``); ``per_step``: float64 (K,), the
    distance of step k, NaN where excluded.
    """

    value: float
    n_used: int
    n_excluded: int
    per_step: np.ndarray


def _net(net: LpipsNet | None) -> LpipsNet:
    return lpips_net() if net is None else net


def _u8(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a))


def lpips_distance(x: np.ndarray, y: np.ndarray, net: LpipsNet | None = None, batch_size: int = 64) -> np.ndarray:
    """``d(x_i, y_i)`` for each pair: LPIPS (AlexNet, v0.1) of the frames scaled to [-1, 1] (``u8 / 127.5 - 1``).

    Args: ``x``, ``y``: uint8 (N, H, W, 3), same shape; ``net``: an :class:`LpipsNet` (default
    :func:`lpips_net`); ``batch_size``: pairs per forward pass. Returns float64 (N,); ``d(x, x) == 0``.
    """
    check_pair("x", x, "y", y)
    bs = check_batch_size(batch_size)
    net = _net(net)
    out = np.empty(x.shape[0], dtype=np.float64)
    for i in range(0, x.shape[0], bs):
        out[i : i + bs] = net.distance_uint8(_u8(x[i : i + bs]), _u8(y[i : i + bs])).cpu().numpy()
    return out


def round_trip(first: np.ndarray, last: np.ndarray, net: LpipsNet | None = None) -> np.ndarray:
    """Round-trip error (Sec. 4.2.2): ``d(o_0, ô_{2HΔ})`` per item of one view; the caller averages views.

    Args: ``first``: uint8 (N, H, W, 3) real start frames ``o_0``; ``last``: uint8 (N, H, W, 3) final predicted
    frames after the H forward and H inverse chunks. Returns float64 (N,).
    """
    check_pair("first", first, "last", last)
    return lpips_distance(first, last, net)


def _slices(lengths: list[int], batch_size: int):
    """Cover episodes' items in order with batches of at most ``batch_size``: yields [(episode, start, stop)]."""
    batch, room = [], batch_size
    for e, n in enumerate(lengths):
        s = 0
        while s < n:
            t = min(n, s + room)
            batch.append((e, s, t))
            room -= t - s
            s = t
            if room == 0:
                yield batch
                batch, room = [], batch_size
    if batch:
        yield batch


def _by_frame_shape(frames: list[np.ndarray]) -> dict[tuple, list[int]]:
    """Episode indices grouped by frame size (H, W): only same-size frames can share a forward batch."""
    groups: dict[tuple, list[int]] = {}
    for i, a in enumerate(frames):
        groups.setdefault(a.shape[1:3], []).append(i)
    return groups


def lpips_many(
    preds: list, gts: list, net: LpipsNet | None = None, batch_size: int = 64
) -> list[np.ndarray]:
    """Per-step LPIPS of many rollouts, pairs of all episodes sharing forward batches.

    Args: ``preds[i]``, ``gts[i]``: uint8 (K_i, H_i, W_i, 3), same shape per episode (aligned frames ô_t, o_t).
    Returns a list of float64 (K_i,) arrays; the LPIPS of rollout i (docs/metrics.md) is ``out[i].mean()``.
    """
    preds, gts = check_list("preds", preds), check_list("gts", gts)
    if len(preds) != len(gts):
        raise ValueError(f"preds and gts: expected equal lengths (one per episode), got {len(preds)} and {len(gts)}")
    for i, (p, g) in enumerate(zip(preds, gts)):
        check_pair(f"preds[{i}]", p, f"gts[{i}]", g)
    bs, net = check_batch_size(batch_size), _net(net)
    out = [np.empty(p.shape[0], dtype=np.float64) for p in preds]
    for members in _by_frame_shape(preds).values():
        for batch in _slices([preds[e].shape[0] for e in members], bs):
            xs = [_u8(preds[members[e]][s:t]) for e, s, t in batch]
            ys = [_u8(gts[members[e]][s:t]) for e, s, t in batch]
            x, y = (xs[0], ys[0]) if len(xs) == 1 else (torch.cat(xs), torch.cat(ys))
            d = net.distance_uint8(x, y).cpu().numpy()
            k = 0
            for e, s, t in batch:
                out[members[e]][s:t] = d[k : k + t - s]
                k += t - s
    return out


def _check_rollout(i: int | None, pred, gt) -> None:
    tag = "" if i is None else f"[{i}]"
    check_frames(f"gt{tag}", gt)
    if gt.shape[0] < 1:
        raise ValueError(f"gt{tag}: expected at least the start frame o_0, got shape {gt.shape}")
    check_frames(f"pred{tag}", pred, n=gt.shape[0] - 1)
    if pred.shape[1:] != gt.shape[1:]:
        raise ValueError(
            f"pred{tag} and gt{tag}: expected frames of the same size, got {pred.shape[1:]} and {gt.shape[1:]}"
        )


def motion_rms(gt: np.ndarray) -> np.ndarray:
    """RMS of the ground-truth difference images in [-1, 1] units.

    ``gt``: uint8 (K+1, H, W, 3) = o_0, o_Δ, ..., o_KΔ. Returns float64 (K,): ``sqrt(mean((o_{k+1} - o_k)^2))``
    with frames scaled by 1/127.5 (the -1 offset cancels in a difference). Computed on integers, exactly.
    """
    d = np.diff(gt.astype(np.int32), axis=0).reshape(max(gt.shape[0] - 1, 0), int(np.prod(gt.shape[1:])))
    return np.sqrt(np.einsum("ij,ij->i", d, d, dtype=np.int64) / max(d.shape[1], 1)) / 127.5


def _normalised_diff(nxt: np.ndarray, prv: np.ndarray, device: torch.device) -> torch.Tensor:
    """``norm(Δ)`` as float32 (n, 3, H, W): ``Δ = (nxt - prv) / 127.5``, ``norm(Δ) = Δ / sqrt(mean(Δ²) + 1e-8)``."""
    d = (_u8(nxt).to(device).float() - _u8(prv).to(device).float()).div_(127.5)
    rms = torch.sqrt(d.square().mean(dim=(1, 2, 3), keepdim=True) + NORM_EPS)
    return (d / rms).permute(0, 3, 1, 2)


def delta_lpips_many(
    preds: list,
    gts: list,
    net: LpipsNet | None = None,
    threshold: float = MOTION_RMS_THRESHOLD,
    batch_size: int = 64,
) -> list[DeltaLpipsResult]:
    """ΔLPIPS (Sec. 4.2.1) of many rollouts, their steps sharing forward batches.

    With ground truth ``o_0, o_Δ, ..., o_KΔ`` and prediction ``ô_Δ, ..., ô_KΔ`` (``ô_0 = o_0``)::

        Δo_k = o_{(k+1)Δ} - o_{kΔ},  Δô_k = ô_{(k+1)Δ} - ô_{kΔ}       (frames in [-1, 1])
        norm(x) = x / sqrt(mean_{C,H,W}(x²) + 1e-8)
        ΔLPIPS = mean_{k used} d(norm(Δô_k), norm(Δo_k))

    A step is used iff ``motion_rms(gt)[k] >= threshold``. ``norm(0) = 0``, so a prediction that does not
    move scores ``d(0, norm(Δo)) > 0``; an exact prediction scores 0.

    Args: ``preds[i]``: uint8 (K_i, H, W, 3) = ô_Δ..ô_KΔ; ``gts[i]``: uint8 (K_i + 1, H, W, 3) = o_0..o_KΔ;
    ``threshold``: RMS in [-1, 1] units (default ``MOTION_RMS_THRESHOLD`` = 1/255). Returns one
    :class:`DeltaLpipsResult` per rollout (value NaN and ``n_used = 0`` when every step is excluded).
    """
    preds, gts = check_list("preds", preds), check_list("gts", gts)
    if len(preds) != len(gts):
        raise ValueError(f"preds and gts: expected equal lengths (one per episode), got {len(preds)} and {len(gts)}")
    for i, (p, g) in enumerate(zip(preds, gts)):
        _check_rollout(i, p, g)
    if not isinstance(threshold, (int, float, np.floating, np.integer)) or not threshold >= 0 or math.isinf(threshold):
        raise ValueError(f"threshold: expected a finite RMS >= 0 in [-1, 1] units, got {threshold!r}")
    bs, net = check_batch_size(batch_size), _net(net)
    per_step = [np.full(p.shape[0], np.nan) for p in preds]
    used = [np.flatnonzero(motion_rms(g) >= threshold) for g in gts]
    for members in _by_frame_shape(gts).values():
        for batch in _slices([used[e].size for e in members], bs):
            dps, dgs = [], []
            for e, s, t in batch:
                i = members[e]
                k = used[i][s:t]
                # ô_{kΔ} is o_0 for k = 0 (the rollout starts from the real frame), else pred[k - 1].
                prev = np.where((k == 0)[:, None, None, None], gts[i][0][None], preds[i][np.maximum(k - 1, 0)])
                dps.append(_normalised_diff(preds[i][k], prev, net.device))
                dgs.append(_normalised_diff(gts[i][k + 1], gts[i][k], net.device))
            d = net.distance(torch.cat(dps), torch.cat(dgs)).cpu().numpy()
            j = 0
            for e, s, t in batch:
                i = members[e]
                per_step[i][used[i][s:t]] = d[j : j + t - s]
                j += t - s
    results = []
    for ps, u in zip(per_step, used):
        value = float(ps[u].mean()) if u.size else math.nan
        results.append(DeltaLpipsResult(value, int(u.size), int(ps.size - u.size), ps))
    return results


def delta_lpips_between(pred: np.ndarray, pred_reference: np.ndarray, gt: np.ndarray, gt_reference: np.ndarray,
                        net: LpipsNet | None = None, batch_size: int = 64) -> np.ndarray:
    """``d(norm(pred − pred_reference), norm(gt − gt_reference))`` per pair: ΔLPIPS's comparison of normalised
    changes, for changes measured from any reference frames (``norm`` as in :func:`delta_lpips_many`).

    The sensitivity suite's action effect: the change a model makes under a chunk relative to its own no-op
    prediction, against the real change — the model's rendering of the static scene cancels, so a model whose
    frames pass through a lossy tokenizer is judged on its response to the actions alone. All four: uint8
    (N, H, W, 3). Returns float64 (N,); a pair with no predicted change scores ``d(0, norm(gt − gt_reference))``.
    """
    for name, a in (("pred_reference", pred_reference), ("gt", gt), ("gt_reference", gt_reference)):
        check_pair("pred", pred, name, a)
    bs, net = check_batch_size(batch_size), _net(net)
    out = np.empty(len(pred), dtype=np.float64)
    for s in range(0, len(pred), bs):
        e = min(s + bs, len(pred))
        d = net.distance(_normalised_diff(pred[s:e], pred_reference[s:e], net.device),
                         _normalised_diff(gt[s:e], gt_reference[s:e], net.device))
        out[s:e] = d.cpu().numpy()
    return out


def delta_lpips(
    pred: np.ndarray,
    gt: np.ndarray,
    net: LpipsNet | None = None,
    threshold: float = MOTION_RMS_THRESHOLD,
    batch_size: int = 64,
) -> DeltaLpipsResult:
    """ΔLPIPS (Sec. 4.2.1) of one rollout; see :func:`delta_lpips_many` for the formula.

    Args: ``pred``: uint8 (K, H, W, 3) = ô_Δ..ô_KΔ; ``gt``: uint8 (K + 1, H, W, 3) = o_0..o_KΔ.
    """
    _check_rollout(None, pred, gt)
    return delta_lpips_many([pred], [gt], net, threshold, batch_size)[0]
