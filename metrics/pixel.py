"""Pixel metrics: PSNR and SSIM per image pair, on uint8 RGB frames (data range 255)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from metrics._checks import check_pair

# Identical images have infinite PSNR. The oracle adapter is exact (docs/protocols.md: error metrics 0), so
# this happens in every table, and JSON cannot hold inf: cap at 100 dB, above what any non-identical 8-bit
# pair reaches at our sizes (one grey level off in one channel of a 64x64 image is 89 dB). Values above the
# cap (possible only for near-identical images over ~226x226 pixels) are clipped to it as well, so the cap
# is an upper bound, never a jump.
PSNR_CAP_DB = 100.0

# Wang et al. 2004 (as scikit-image's gaussian_weights=True): sigma 1.5, window 2*int(3.5*1.5 + 0.5) + 1 = 11.
SSIM_SIGMA = 1.5
SSIM_WIN = 11
SSIM_K1, SSIM_K2 = 0.01, 0.03
_DATA_RANGE = 255.0
# Images per SSIM/PSNR chunk scale with 1/(H*W) so a chunk's float64 maps stay ~100 MB at any resolution.
_PIXELS_PER_CHUNK = 1 << 20


def _chunk(h: int, w: int) -> int:
    return max(1, _PIXELS_PER_CHUNK // max(h * w, 1))


def psnr(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Peak signal-to-noise ratio per image pair, in dB.

    ``PSNR = 10 log10(255² / MSE)``, ``MSE = mean_{H,W,C}((x - y)²)``, capped at ``PSNR_CAP_DB`` (identical
    images give the cap, not inf). Args: ``x``, ``y``: uint8 (N, H, W, 3), same shape. Returns float64 (N,).
    """
    check_pair("x", x, "y", y)
    n, h, w, _ = x.shape
    sse = np.empty(n, dtype=np.int64)
    step = _chunk(h, w)
    for i in range(0, n, step):
        d = x[i : i + step].astype(np.int32) - y[i : i + step]
        sse[i : i + step] = np.einsum("nhwc,nhwc->n", d, d, dtype=np.int64)
    mse = sse / float(h * w * 3)
    with np.errstate(divide="ignore"):
        out = 10.0 * np.log10(_DATA_RANGE**2 / mse)
    return np.minimum(out, PSNR_CAP_DB)


def _gaussian_window() -> torch.Tensor:
    """Normalised 1-D Gaussian, float64 (11,), the taps scipy.ndimage.gaussian_filter uses for sigma 1.5."""
    r = (SSIM_WIN - 1) // 2
    t = torch.arange(-r, r + 1, dtype=torch.float64)
    g = torch.exp(-0.5 * (t / SSIM_SIGMA) ** 2)
    return g / g.sum()


def _ssim_chunk(x: np.ndarray, y: np.ndarray, g: torch.Tensor) -> torch.Tensor:
    X = torch.from_numpy(np.ascontiguousarray(x)).permute(0, 3, 1, 2).double()
    Y = torch.from_numpy(np.ascontiguousarray(y)).permute(0, 3, 1, 2).double()
    c = X.shape[1]
    # One grouped, separable, unpadded ("valid") convolution for all five moment maps of all channels: the
    # valid region is exactly what scikit-image keeps after cropping (win - 1) // 2 borders.
    maps = torch.cat([X, Y, X * X, Y * Y, X * Y], dim=1)
    k = maps.shape[1]
    maps = F.conv2d(maps, g.reshape(1, 1, -1, 1).expand(k, 1, -1, 1), groups=k)
    maps = F.conv2d(maps, g.reshape(1, 1, 1, -1).expand(k, 1, 1, -1), groups=k)
    ux, uy, uxx, uyy, uxy = maps.split(c, dim=1)
    # Population covariance (use_sample_covariance=False): no N/(N-1) factor.
    vx, vy, vxy = uxx - ux * ux, uyy - uy * uy, uxy - ux * uy
    c1, c2 = (SSIM_K1 * _DATA_RANGE) ** 2, (SSIM_K2 * _DATA_RANGE) ** 2
    s = ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    return s.mean(dim=(2, 3)).mean(dim=1)  # per channel, then over channels


def ssim(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Structural similarity (Wang et al. 2004) per image pair, Gaussian window.

    With Gaussian-weighted local means ``μ``, variances ``σ²`` and covariance ``σ_xy`` (σ = 1.5, 11 taps,
    population statistics), ``C1 = (0.01·255)²``, ``C2 = (0.03·255)²``::

        SSIM = mean_{valid pixels} ((2 μx μy + C1)(2 σxy + C2)) / ((μx² + μy² + C1)(σx² + σy² + C2))

    per channel, then averaged over the 3 channels. Equals ``skimage.metrics.structural_similarity(x, y,
    gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=255, channel_axis=-1)``.

    Args: ``x``, ``y``: uint8 (N, H, W, 3), same shape, H and W >= 11. Returns float64 (N,); identical -> 1.
    """
    check_pair("x", x, "y", y)
    n, h, w, _ = x.shape
    if h < SSIM_WIN or w < SSIM_WIN:
        raise ValueError(f"x: expected frames of at least {SSIM_WIN}x{SSIM_WIN} for SSIM's window, got {h}x{w}")
    g = _gaussian_window()
    out = np.empty(n, dtype=np.float64)
    step = _chunk(h, w) // 4 or 1  # the five moment maps of 3 channels: ~15 float64 maps per image
    with torch.inference_mode():
        for i in range(0, n, step):
            out[i : i + step] = _ssim_chunk(x[i : i + step], y[i : i + step], g).numpy()
    return out

