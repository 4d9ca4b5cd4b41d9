"""MAGVIT-v2-style image tokenizer with lookup-free quantization (LFQ).

Paper: dWorldEval (``docs/dworldeval.md``), Sec. 3.2.1 -- RGB observations become discrete codes
through a MAGVIT-v2 tokenizer -- and Sec. 3.2.2 -- history keyframes are tokenized at reduced resolution. LFQ:
Yu et al. 2023, "Language Model Beats Diffusion -- Tokenizer is Key to Visual Generation" (arXiv:2310.05737),
Sec. 3.1. The paper uses a pretrained MAGVIT-v2; on a 2-core CPU we train a small one from scratch
(``docs/dworldeval.md``: at 64² the tokenizer is the binding limit, so it gets most of its budget).

Einstein notation: b - batch, c - channels, d - LFQ bits (code dimension), n - codebook size 2**d,
m - flattened positions (b h w), H W - pixel grid, h w - token grid (H / 2**len(channels)).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from harness.checkpoints import load_checkpoint, read_meta, save_checkpoint, write_json
from harness.data.reader import FRAME_CACHE_MAX_BYTES, frame_stride
from harness.schedule import budget_fraction, warmup_cosine
from harness.errors import CheckpointError

CHECKPOINT = "image_tokenizer"  # the checkpoint's stem (harness.checkpoints): its three files below
WEIGHTS_FILE = f"{CHECKPOINT}.safetensors"
CONFIG_FILE = f"{CHECKPOINT}.json"
OPTIM_FILE = f"{CHECKPOINT}.optim.safetensors"
SUMMARY_FILE = "image_tokenizer_summary.json"
FORMAT_VERSION = 1
# Soft code assignment p(c | z) = softmax(-||z - c||² / T): T = 1/100 as in MAGVIT-v2's open re-implementations;
# small enough that p is ~one-hot at sign(z) except for channels near 0, which is where usage gradients act.
ENTROPY_TEMPERATURE = 0.01
# Up to 2**12 = 4096 codes the batch-mean code distribution is enumerated exactly; above, it is approximated by
# the product of per-bit marginals (an upper bound on its entropy; per-sample entropy is exact at any size).
EXACT_ENTROPY_MAX_BITS = 12
HISTORY_EVERY = 4  # every 4th training batch is history-view frames at reduced resolution (Sec. 3.2.2)
CHECKPOINT_EVERY = 200
EVAL_FRAMES_PER_VIEW = 200
INFER_CHUNK = 256  # frames per forward pass in encode/decode: bounded memory at any batch size


@dataclasses.dataclass(frozen=True)
class ImageTokenizerConfig:
    """Architecture and training hyper-parameters (JSON-serialisable; stored next to every checkpoint)."""

    channels: tuple[int, ...] = (32, 64, 128)  # encoder widths; every stage halves H, W: 2**len downsampling
    res_blocks: int = 1  # residual blocks per stage (encoder and decoder)
    lfq_bits: int = 10  # d: codebook size 2**d = 1024, as the feasibility study's FSQ (1000 codes)
    # MAGVIT-v2 uses 0.1; measured here (64² quick data, equal steps): 0.02 gives +0.9 dB PSNR at ~40% codebook
    # usage instead of ~99%, and 0 collapses to <1% of the codes.
    entropy_weight: float = 0.02
    commitment_weight: float = 0.25  # VQ-VAE's beta
    # LPIPS term; 0 by default because offline the project's LPIPS trunk is random (lpips[alex-random]).
    perceptual_weight: float = 0.0
    lr: float = 1e-3  # measured: 3e-3 is worse (-0.7 dB at equal steps)
    batch_size: int = 16  # measured: 16 beats 32 at equal compute (twice the updates), +1.7 dB
    steps: int = 2000  # ~300 s on 2 idle cores; under a time budget the lr schedule also ends on time
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(self.channels))
        if not self.channels or any(not isinstance(c, int) or c < 1 for c in self.channels):
            raise ValueError(f"channels: expected a non-empty tuple of positive ints, got {self.channels!r}")
        if not 1 <= self.lfq_bits <= 20:
            raise ValueError(f"lfq_bits: expected 1..20 (codebook 2**bits), got {self.lfq_bits}")
        for name, low in (("res_blocks", 1), ("batch_size", 1), ("steps", 0), ("entropy_weight", 0),
                          ("commitment_weight", 0), ("perceptual_weight", 0), ("lr", 1e-12)):
            if getattr(self, name) < low:
                raise ValueError(f"{name}: expected >= {low}, got {getattr(self, name)}")

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "channels": list(self.channels)}

    @classmethod
    def from_json(cls, d: dict) -> "ImageTokenizerConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        if set(d) - known:
            raise ValueError(f"ImageTokenizerConfig: unknown keys {sorted(set(d) - known)}; known: {sorted(known)}")
        return cls(**d)


def _entropy(p: torch.Tensor) -> torch.Tensor:
    return -(p * torch.log(p.clamp_min(1e-12))).sum(-1)


class LookupFreeQuantizer(nn.Module):
    """LFQ (MAGVIT-v2 Sec. 3.1): each of d channels is quantized to sign(z) in {-1, +1}; the codebook is
    implicit, code index = sum_k bit_k 2**k with bit_k = (z_k > 0). No codebook lookup, no dead codes."""

    def __init__(self, bits: int):
        super().__init__()
        self.bits = bits
        self.register_buffer("powers", 2 ** torch.arange(bits, dtype=torch.long), persistent=False)

    @property
    def codebook_size(self) -> int:
        return 2**self.bits

    def indices_to_codes(self, indices: torch.Tensor) -> torch.Tensor:
        """indices: long (...) in [0, n) -> float32 (..., d) codes in {-1, +1}."""
        if not isinstance(indices, torch.Tensor) or indices.dtype != torch.long:
            raise ValueError(f"indices: expected a torch.long tensor, got {getattr(indices, 'dtype', indices)}")
        if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= self.codebook_size):
            raise ValueError(f"indices: expected values in [0, {self.codebook_size}), "
                             f"got [{int(indices.min())}, {int(indices.max())}]")
        return self._codes(indices)

    def _codes(self, indices: torch.Tensor) -> torch.Tensor:
        """``indices_to_codes`` unchecked: for indices that are valid by construction (the check waits on the
        device)."""
        return ((indices.unsqueeze(-1) & self.powers.to(indices.device)) > 0).float() * 2 - 1

    def codes_to_indices(self, z: torch.Tensor) -> torch.Tensor:
        """z: float (..., d), codes or latents (only the signs count) -> long (...)."""
        return ((z > 0).long() * self.powers.to(z.device)).sum(-1)

    def entropy_loss(self, z: torch.Tensor) -> torch.Tensor:
        """z: float (m, d) pre-quantization latents -> scalar: E_m[H(p(c|z))] - H(E_m[p(c|z)]).

        The first term makes each position commit to one code; subtracting the entropy of the batch-mean
        distribution rewards using many codes (MAGVIT-v2 eq. 3). Since ||z - c||² = ||z||² + d - 2 z.c, the
        softmax over all codes factorises over bits: p(c_k = +1 | z_k) = sigmoid(4 z_k / T).
        """
        p_bit = torch.sigmoid(4 * z / ENTROPY_TEMPERATURE)  # (m, d): P(bit_k = 1)
        per_bit = torch.stack([p_bit, 1 - p_bit], -1)  # (m, d, 2)
        per_sample = _entropy(per_bit).sum(-1).mean()  # exact: entropy of a product = sum of entropies
        if self.bits <= EXACT_ENTROPY_MAX_BITS:
            codes = self._codes(torch.arange(self.codebook_size, device=z.device)).to(z.dtype)  # (n, d)
            logits = 2 * z @ codes.T / ENTROPY_TEMPERATURE  # (m, n); -||z||² - d is constant over codes
            codebook = _entropy(logits.softmax(-1).mean(0))
        else:  # product of marginals: H(mean p) <= sum_k H(mean p_k)
            codebook = _entropy(per_bit.mean(0)).sum()
        return per_sample - codebook

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """z: float (b, d, h, w) -> (q float (b, d, h, w) in {-1, +1} with straight-through gradient,
        indices long (b, h, w), {"commitment", "entropy"} unweighted scalar losses; entropy 0 in eval mode)."""
        if z.ndim != 4 or z.shape[1] != self.bits:
            raise ValueError(f"z: expected (b, {self.bits}, h, w), got {tuple(z.shape)}")
        q = torch.where(z > 0, 1.0, -1.0).to(z.dtype)  # sign, with 0 -> -1 to match bit_k = (z_k > 0)
        losses = {"commitment": F.mse_loss(z, q.detach()),
                  "entropy": self.entropy_loss(rearrange(z, "b d h w -> (b h w) d")) if self.training
                  else z.new_zeros(())}
        indices = self.codes_to_indices(rearrange(q, "b d h w -> b h w d"))
        return z + (q - z).detach(), indices, losses  # straight-through estimator


def _norm(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(c, 8), c)  # groups must divide c; 8 for every width used here



class FiniteScalarQuantizer(nn.Module):
    """FSQ (Mentzer et al., 2023): each of d channels is bounded by tanh to (−1, 1) and rounded to one of L_k
    evenly spaced levels (odd L_k, so 0 is a level); the codebook is the grid of ∏ L_k codes, a code's index
    the mixed-radix number of its level indices. Every code is reachable by construction, so there is no
    codebook to collapse and no entropy or commitment term."""

    def __init__(self, levels) -> None:
        super().__init__()
        self.levels = tuple(int(n) for n in levels)
        if not self.levels or any(n < 3 or n % 2 == 0 for n in self.levels):
            raise ValueError(f"FSQ levels: expected odd counts >= 3, got {self.levels}")
        basis = [1]
        for n in self.levels[:-1]:
            basis.append(basis[-1] * n)
        self.register_buffer("half_width", torch.tensor([(n - 1) / 2 for n in self.levels]), persistent=False)
        self.register_buffer("basis", torch.tensor(basis, dtype=torch.long), persistent=False)

    @property
    def bits(self) -> int:  # the channels a code has (LFQ's name for them)
        return len(self.levels)

    @property
    def codebook_size(self) -> int:
        return int(np.prod(self.levels))

    def quantize(self, z: torch.Tensor) -> torch.Tensor:
        """z float (..., d) -> codes in [−1, 1] with a straight-through gradient through the rounding."""
        half = self.half_width.to(z.device, z.dtype)
        bounded = torch.tanh(z) * half
        return (bounded + (bounded.round() - bounded).detach()) / half

    def codes_to_indices(self, z: torch.Tensor) -> torch.Tensor:
        """z float (..., d), codes or latents -> long (...)."""
        half = self.half_width.to(z.device)
        level = (torch.tanh(z.float()) * half).round() + half
        return (level.long() * self.basis.to(z.device)).sum(-1)

    def indices_to_codes(self, indices: torch.Tensor) -> torch.Tensor:
        if not isinstance(indices, torch.Tensor) or indices.dtype != torch.long:
            raise ValueError(f"indices: expected a torch.long tensor, got {getattr(indices, 'dtype', indices)}")
        levels = torch.tensor(self.levels, device=indices.device)
        level = (indices.unsqueeze(-1) // self.basis.to(indices.device)) % levels
        half = self.half_width.to(indices.device)
        return (level.float() - half) / half

class ResBlock(nn.Module):
    """x + conv3x3(SiLU(GN(conv3x3(SiLU(GN(x)))))): MAGVIT-v2's residual block, 2-D."""

    def __init__(self, c: int):
        super().__init__()
        self.net = nn.Sequential(_norm(c), nn.SiLU(), nn.Conv2d(c, c, 3, padding=1),
                                 _norm(c), nn.SiLU(), nn.Conv2d(c, c, 3, padding=1))
        # Each block starts as the identity, so the stack trains like a shallow net first (measured +0.3 dB).
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, x):
        return x + self.net(x)


class ImageTokenizer(nn.Module):
    """Fully convolutional encoder -> LFQ -> decoder: one set of weights tokenizes 64² current views and 32²
    history keyframes (Sec. 3.2.2). Encoder: a stem conv at full resolution, then per stage a stride-2 conv
    and ``res_blocks`` residual blocks; the decoder mirrors it with nearest-neighbour upsampling + conv."""

    def __init__(self, cfg: ImageTokenizerConfig = ImageTokenizerConfig()):
        super().__init__()
        self.cfg, ch = cfg, cfg.channels
        enc = [nn.Conv2d(3, ch[0], 3, padding=1)]
        for i, c in enumerate(ch):
            enc.append(nn.Conv2d(ch[max(i - 1, 0)], c, 3, stride=2, padding=1))
            enc += [ResBlock(c) for _ in range(cfg.res_blocks)]
        self.encoder = nn.Sequential(*enc, _norm(ch[-1]), nn.SiLU(), nn.Conv2d(ch[-1], cfg.lfq_bits, 1))
        self.quantizer = LookupFreeQuantizer(cfg.lfq_bits)
        dec = [nn.Conv2d(cfg.lfq_bits, ch[-1], 3, padding=1)]
        for i in reversed(range(len(ch))):
            dec += [ResBlock(ch[i]) for _ in range(cfg.res_blocks)]
            dec += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv2d(ch[i], ch[max(i - 1, 0)], 3, padding=1)]
        # Final 1x1 conv at full resolution: a per-pixel colour readout after the last upsampling conv.
        self.decoder = nn.Sequential(*dec, _norm(ch[0]), nn.SiLU(), nn.Conv2d(ch[0], 3, 1))
        self.training_state: dict = {}  # set by load() and the trainer: step, seconds, stop reason, RNG state

    @property
    def codebook_size(self) -> int:
        return self.quantizer.codebook_size

    @property
    def downsample(self) -> int:
        return 2 ** len(self.cfg.channels)

    def tokens_shape(self, resolution) -> tuple[int, int]:
        """Token grid (h, w) for frames of ``resolution`` (int for square frames, or (H, W))."""
        H, W = (resolution, resolution) if isinstance(resolution, (int, np.integer)) else tuple(resolution)
        f = self.downsample
        if H % f or W % f or H < f or W < f:
            raise ValueError(f"resolution: expected multiples of the downsampling factor {f}, got {H}x{W}")
        return H // f, W // f

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """x: float32 (b, 3, H, W) in [-1, 1] -> (recon float32 (b, 3, H, W), losses {"recon", "commitment",
        "entropy", "perceptual", "total"}: scalars, "total" the weighted sum to minimise)."""
        if x.ndim != 4 or x.shape[1] != 3 or not x.is_floating_point():
            raise ValueError(f"x: expected float (b, 3, H, W) in [-1, 1], got {x.dtype} {tuple(x.shape)}")
        self.tokens_shape(tuple(x.shape[2:]))
        q, _, losses = self.quantizer(self.encoder(x))
        recon = self.decoder(q)
        # MSE on [-1, 1] pixels is what PSNR measures; L1 adds gradient for small residuals (sharper edges).
        losses["recon"] = F.mse_loss(recon, x) + F.l1_loss(recon, x)
        losses["perceptual"] = x.new_zeros(())
        if self.cfg.perceptual_weight > 0 and min(x.shape[2:]) >= 31:  # AlexNet's trunk needs >= 31 pixels
            from metrics import lpips_net

            losses["perceptual"] = lpips_net(device=x.device).model(recon, x).mean()
        c = self.cfg
        losses["total"] = (losses["recon"] + c.commitment_weight * losses["commitment"]
                           + c.entropy_weight * losses["entropy"] + c.perceptual_weight * losses["perceptual"])
        return recon, losses

    # ---- inference: uint8 in / out, batched, under inference_mode -------------------------------------------
    def encode(self, frames) -> torch.Tensor:
        """frames: uint8 (b, H, W, 3), numpy or torch -> token indices long (b, h, w) in [0, codebook_size)."""
        if isinstance(frames, np.ndarray):
            frames = torch.from_numpy(np.ascontiguousarray(frames))
        if not isinstance(frames, torch.Tensor) or frames.dtype != torch.uint8 or frames.ndim != 4 \
                or frames.shape[-1] != 3:
            raise ValueError(f"frames: expected uint8 (b, H, W, 3), got "
                             f"{getattr(frames, 'dtype', type(frames))} {tuple(getattr(frames, 'shape', ()))}")
        h, w = self.tokens_shape(tuple(frames.shape[1:3]))
        dev, out = next(self.parameters()).device, torch.empty((frames.shape[0], h, w), dtype=torch.long)
        with torch.inference_mode():
            for i in range(0, frames.shape[0], INFER_CHUNK):
                z = self.encoder(_to_float(frames[i:i + INFER_CHUNK].to(dev)))
                out[i:i + INFER_CHUNK] = self.quantizer.codes_to_indices(rearrange(z, "b d h w -> b h w d")).cpu()
        return out

    def decode(self, indices: torch.Tensor) -> np.ndarray:
        """indices: long (b, h, w) -> frames uint8 (b, h * f, w * f, 3), f = downsample (clamped, rounded)."""
        if not isinstance(indices, torch.Tensor) or indices.ndim != 3:
            raise ValueError(f"indices: expected a torch.long tensor (b, h, w), got "
                             f"{getattr(indices, 'shape', type(indices).__name__)}")
        dev, f = next(self.parameters()).device, self.downsample
        out = np.empty((indices.shape[0], indices.shape[1] * f, indices.shape[2] * f, 3), np.uint8)
        with torch.inference_mode():
            for i in range(0, indices.shape[0], INFER_CHUNK):
                q = self.quantizer.indices_to_codes(indices[i:i + INFER_CHUNK].to(dev))
                x = self.decoder(rearrange(q, "b h w d -> b d h w")).add_(1.0).mul_(127.5).round_().clamp_(0, 255)
                out[i:i + INFER_CHUNK] = x.to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()
        return out

    # ---- checkpoint I/O: the shared safetensors + JSON checkpoint (harness.checkpoints) -----------
    def save(self, directory, optimizer: torch.optim.Optimizer | None = None) -> None:
        """Write WEIGHTS_FILE, CONFIG_FILE (config + ``training_state``) and, with ``optimizer``, OPTIM_FILE."""
        save_checkpoint(Path(directory), CHECKPOINT, self, optimizer,
                        {"format_version": FORMAT_VERSION, "config": self.cfg.to_json(),
                         "training": self.training_state}, step=self.training_state.get("step", 0))

    @classmethod
    def load(cls, directory) -> "ImageTokenizer":
        """Read a :meth:`save`'d tokenizer (eval mode, CPU); ``training_state`` holds its training record."""
        model = cls(_saved_config(Path(directory)))
        meta = load_checkpoint(Path(directory), CHECKPOINT, model)
        model.training_state = meta.get("training", {})
        return model.eval()


def _saved_config(directory: Path) -> ImageTokenizerConfig:
    """The config a tokenizer checkpoint was saved with, refused by name when of another format version."""
    doc = read_meta(directory, CHECKPOINT)
    if doc.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{directory / CONFIG_FILE}: format_version {doc.get('format_version')}, expected "
                              f"{FORMAT_VERSION}; delete {directory} to train the tokenizer again")
    try:
        return ImageTokenizerConfig.from_json(doc["config"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{directory / CONFIG_FILE}: not a tokenizer config this version reads ({e})") from None


def _to_float(frames) -> torch.Tensor:
    """uint8 (b, H, W, 3), numpy or torch -> float32 (b, 3, H, W) in [-1, 1]."""
    frames = torch.from_numpy(frames) if isinstance(frames, np.ndarray) else frames
    return frames.permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)


def downsample_frames(frames: np.ndarray, resolution: int) -> np.ndarray:
    """Area-average uint8 (b, H, W, 3) frames to uint8 (b, r, r, 3), r = ``resolution`` (Sec. 3.2.2: history
    keyframes at reduced resolution). H / r must be an integer factor; r == H returns ``frames`` itself."""
    if not isinstance(frames, np.ndarray) or frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames: expected numpy uint8 (b, H, W, 3), got {getattr(frames, 'dtype', type(frames))} "
                         f"{getattr(frames, 'shape', '')}")
    b, H, W, _ = frames.shape
    if resolution < 1 or H % resolution or W % resolution or H // resolution != W // resolution:
        raise ValueError(f"resolution: expected an integer factor of the {H}x{W} frames, got {resolution}")
    f = H // resolution
    if f == 1:
        return frames
    s = frames.reshape(b, resolution, f, resolution, f, 3).sum(axis=(2, 4), dtype=np.uint32)
    return ((s + f * f // 2) // (f * f)).astype(np.uint8)  # integer round-half-up: exact on every platform


def _load_frames(reader, split, views, history_view, history_resolution, log, per_view=None):
    """Training: ({"full": uint8 (N, H, W, 3) of all views, "history": uint8 (M, r, r, 3)}, frame stride).
    Evaluation (``per_view``): ({view: uint8 (per_view, H, W, 3), evenly spaced over the split}, 1)."""
    refs = sorted(reader.episodes(split=split), key=lambda r: r.episode_id)
    if not refs:
        raise ValueError(f"reader: split {split!r} has no episodes")
    need = tuple(dict.fromkeys(views + ((history_view,) if history_view else ())))
    n = sum(r.length + 1 for r in refs)
    # the frame cache every trainer shares (harness.data.reader.FRAME_CACHE_MAX_BYTES): every k-th frame above it
    stride = 1 if per_view else frame_stride(reader, refs, len(views))
    if stride > 1:
        log(f"image tokenizer: {n} frames per view exceed the {FRAME_CACHE_MAX_BYTES >> 20} MiB cache; keeping one "
            f"frame in {stride}")
    chunks: dict[str, list] = {v: [] for v in need}
    for ref in refs:  # stride each episode as it arrives (a copy), so the full split is never in memory at once
        ep = reader.load_episode(ref, views=need).frames
        for v in need:
            chunks[v].append(ep[v][::stride].copy() if stride > 1 else ep[v])
    frames = {v: np.concatenate(c) for v, c in chunks.items()}
    if per_view:
        return {v: a[np.unique(np.linspace(0, len(a) - 1, min(per_view, len(a))).round().astype(np.int64))]
                for v, a in frames.items()}, 1
    out = {"full": np.concatenate([frames[v] for v in views])}
    if history_view and history_resolution != reader.resolution:
        out["history"] = downsample_frames(frames[history_view], history_resolution)
    return out, stride


def _evaluate(model, frames: dict[str, np.ndarray], views, history_view, history_resolution) -> dict:
    """Test reconstruction per view (+ the history view at its resolution, as "view@r"): PSNR (dB, on uint8),
    LPIPS (None below AlexNet's 31-pixel minimum), and the share of the codebook used over all of them."""
    import metrics

    net, per_view, used = metrics.lpips_net(), {}, set()
    sets = {v: frames[v] for v in views}
    if history_view and history_resolution != frames[history_view].shape[1]:
        sets[f"{history_view}@{history_resolution}"] = downsample_frames(frames[history_view], history_resolution)
    for name, a in sets.items():
        idx = model.encode(a)
        rec = model.decode(idx)
        used |= set(np.unique(idx.numpy()).tolist())
        lp = float(metrics.lpips_distance(a, rec, net).mean()) if min(a.shape[1:3]) >= 31 else None
        per_view[name] = {"n": len(a), "psnr_db": float(metrics.psnr(a, rec).mean()), "lpips": lp}
    full = [per_view[v] for v in views]
    return {"test_psnr_db": float(np.mean([p["psnr_db"] for p in full])),
            "test_lpips": float(np.mean([p["lpips"] for p in full if p["lpips"] is not None] or [np.nan])),
            "lpips_metric": net.name, "codebook_usage": len(used) / model.codebook_size, "per_view": per_view}


def train_image_tokenizer(reader, cfg: ImageTokenizerConfig, out_dir, views, history_view=None,
                          history_resolution=None, resume: bool = True, show_progress: bool = True,
                          time_budget_s: float | None = None, log=print, device: str = "cpu") -> dict:
    """Train on random training-split frames of ``views`` at full resolution plus, every HISTORY_EVERY-th
    batch, ``history_view`` frames area-downsampled to ``history_resolution`` (Sec. 3.2.2); then evaluate on
    up to EVAL_FRAMES_PER_VIEW evenly spaced test-split frames per view.

    Args: ``reader``: ``harness.data.reader.DatasetReader``; ``out_dir``: checkpoint directory, resumed from
    when ``resume`` and a checkpoint is there (only ``cfg.steps`` may differ from the saved config);
    ``time_budget_s``: wall-clock limit on this call's optimiser steps (data loading and evaluation are not
    counted); ``device``: where it trains (the frames stay on the host, a batch moves at a time). Returns the summary (steps, stopped, seconds, params, test metrics), also in SUMMARY_FILE.
    """
    from tqdm import tqdm

    out_dir, t_start, views = Path(out_dir), time.time(), tuple(views)
    if time_budget_s is not None and not time_budget_s > 0:
        raise ValueError(f"time_budget_s: expected None or > 0 seconds, got {time_budget_s}")
    if not views:
        raise ValueError("views: expected at least one camera view")
    if history_view is not None:
        history_resolution = reader.resolution if history_resolution is None else int(history_resolution)
    with torch.random.fork_rng(devices=[]):  # seeded init without disturbing the caller's global RNG
        torch.manual_seed(cfg.seed)
        model = ImageTokenizer(cfg)
    for res in (reader.resolution,) + ((history_resolution,) if history_view else ()):
        model.tokens_shape(res)
    model.to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, betas=(0.9, 0.99), weight_decay=1e-4)
    step, seconds, rng = 0, 0.0, np.random.default_rng(cfg.seed)
    if resume and (out_dir / CONFIG_FILE).is_file():
        step, seconds, rng = _resume(model, opt, cfg, out_dir, log)
    train, stride = _load_frames(reader, "train", views, history_view, history_resolution, log)
    load_s, warmup = time.time() - t_start, max(1, min(100, cfg.steps // 10))
    stopped, losses, t0 = "steps", {}, time.time()
    bar = tqdm(total=cfg.steps, initial=step, disable=not show_progress, desc="image tokenizer", leave=False)
    model.train()
    while step < cfg.steps:
        elapsed = time.time() - t0
        if time_budget_s is not None and elapsed >= time_budget_s:
            stopped = "time_budget"
            break
        pool = train["history"] if "history" in train and step % HISTORY_EVERY == HISTORY_EVERY - 1 else train["full"]
        x = _to_float(torch.from_numpy(pool[rng.integers(0, len(pool), cfg.batch_size)]).to(device))
        frac = budget_fraction(step, cfg.steps, elapsed, time_budget_s)
        for g in opt.param_groups:
            g["lr"] = warmup_cosine(cfg.lr, step, warmup, frac)
        _, losses = model(x)
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        opt.step()
        step += 1
        bar.update(1)
        bar.set_postfix(loss=f"{losses['total'].item():.4f}", recon=f"{losses['recon'].item():.4f}")
        if step % CHECKPOINT_EVERY == 0 and step < cfg.steps:
            _checkpoint(model, opt, out_dir, step, seconds + time.time() - t0, rng, None)
    bar.close()
    seconds += time.time() - t0
    _checkpoint(model, opt, out_dir, step, seconds, rng, stopped)
    model.eval()
    test, _ = _load_frames(reader, "test", views, history_view, history_resolution, log, EVAL_FRAMES_PER_VIEW)
    summary = {"steps": step, "target_steps": cfg.steps, "stopped": stopped, "seconds": round(seconds, 2),
               "seconds_this_call": round(time.time() - t_start, 2), "load_seconds": round(load_s, 2),
               "params": sum(p.numel() for p in model.parameters()),
               "train_frames": int(sum(len(a) for a in train.values())), "cache_stride": stride,
               "final_loss": {k: v.item() for k, v in losses.items()},
               **_evaluate(model, test, views, history_view, history_resolution),
               "tokens_shape": list(model.tokens_shape(reader.resolution)), "config": cfg.to_json()}
    write_json(out_dir / SUMMARY_FILE, summary)
    log(f"image tokenizer: {step} steps ({stopped}), {seconds:.0f} s, test PSNR {summary['test_psnr_db']:.2f} dB, "
        f"{summary['lpips_metric']} {summary['test_lpips']:.4f}, codebook usage {summary['codebook_usage']:.1%}")
    return summary


def _checkpoint(model, opt, out_dir, step, seconds, rng, stopped) -> None:
    """``stopped``: None while training, else why it ended ("steps" or "time_budget")."""
    model.training_state = {"step": step, "seconds": round(seconds, 3), "stopped": stopped,
                            "rng": rng.bit_generator.state}
    model.save(out_dir, optimizer=opt)


def _resume(model, opt, cfg, out_dir: Path, log):
    """Restore weights, AdamW state and the sampling RNG from ``out_dir``: returns (step, seconds, rng)."""
    saved = _saved_config(out_dir)
    diff = [f.name for f in dataclasses.fields(cfg) if getattr(saved, f.name) != getattr(cfg, f.name)]
    if set(diff) - {"steps"}:  # only the step target may change between calls (to train longer)
        raise CheckpointError(f"{out_dir}: the tokenizer config differs from the checkpoint's in {diff}; use "
                              "another out_dir or resume=False")
    tr = load_checkpoint(out_dir, CHECKPOINT, model, opt)["training"]
    rng = np.random.default_rng()
    rng.bit_generator.state = tr["rng"]
    log(f"image tokenizer: resuming from step {tr['step']} in {out_dir}")
    return int(tr["step"]), float(tr["seconds"]), rng
