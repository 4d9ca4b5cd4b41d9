"""A change-coded target tokenizer: each cell of the next frame is NULL ("unchanged") or a code of its change.

Why (``docs/change_coding.md``): dworldeval's frame tokenizer re-renders every pixel of an imagined frame, and its
reconstruction error is ten times what one action chunk changes in the scene, so no transformer over its tokens
can show which chunk it was given. This tokenizer codes the next frame *given a reference frame* (the current
frame in training; in a rollout the model's own last frame):

- a cell (``downsample``² pixels) whose pixels all stay within ``CHANGE_THRESHOLD`` grey levels of the reference
  is the reserved ``null_id`` and decodes to the reference's pixels bit-exactly;
- any other cell gets an LFQ code (as ``image_tokenizer.py``) of an encoder that sees the next frame, the
  reference and their difference; the decoder reads the codes (zero at NULL cells, plus a NULL-mask channel)
  and a feature pyramid of the reference, and predicts a residual that is added to the reference inside the
  non-NULL cells only.

Training weights the pixels that really changed up (``changed_pixel_weight``) and unrolls ``unroll`` steps: after
the first, the reference is the tokenizer's own previous reconstruction (rounded to uint8, no gradient), as in a
rollout, so errors left behind in cells that stop moving are seen and coded again instead of accumulating.

Einstein notation: b batch, d LFQ bits, H W pixels, h w cells (H / downsample).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from adapters.change_coding import CHANGE_THRESHOLD
from adapters.dworldeval.image_tokenizer import (FiniteScalarQuantizer, LookupFreeQuantizer, ResBlock, _norm,
                                                 _to_float)
from harness.checkpoints import load_checkpoint, read_meta, save_checkpoint, write_json
from harness.errors import CheckpointError
from harness.schedule import budget_fraction, warmup_cosine

CHECKPOINT = "change_tokenizer"
SUMMARY_FILE = "change_tokenizer_summary.json"
FORMAT_VERSION = 1
CHECKPOINT_EVERY = 200
EVAL_PAIRS_PER_VIEW = 200
INFER_CHUNK = 256


@dataclasses.dataclass(frozen=True)
class ChangeTokenizerConfig:
    channels: tuple[int, ...] = (32, 64, 128)  # as the frame tokenizer: 8x downsampling, 8x8 cells a 64² view
    res_blocks: int = 1
    lfq_bits: int = 10  # 1024 change codes + NULL
    # "lfq": a code is the signs of lfq_bits channels (as the frame tokenizer); "fsq": each of len(fsq_levels)
    # channels rounded to one of its levels (∏ fsq_levels codes; 7·5·5·5 = 875, about LFQ's 10 bits)
    quantizer: str = "lfq"
    fsq_levels: tuple[int, ...] = (7, 5, 5, 5)
    entropy_weight: float = 0.02
    commitment_weight: float = 0.25
    changed_pixel_weight: float = 4.0  # loss weight of the pixels that really changed, within the coded cells
    unroll: int = 2  # reconstruction steps per training sample; after the first the reference is its own output
    # inside a coded cell the decoder also predicts which pixels change (a logit, trained with BCE against the
    # pixels that moved by >= CHANGE_THRESHOLD levels) and leaves the others exactly as the reference; without
    # it a coded cell is re-rendered whole, and its faint errors on static pixels fill ΔLPIPS's normalised
    # difference image
    pixel_gate: bool = True
    gate_weight: float = 1.0  # weight of the pixel gate's BCE
    # with the pixel gate: the residual is also trained on the static pixels of a coded cell (towards 0), so a
    # pixel the gate opens by mistake gets a residual near 0. Measured at quick (benchmarks/results/
    # change_coding.md): LPIPS .018 -> .017 but ΔLPIPS .185 -> .229 and the response 55% -> 27% of the oracle's
    # (the changes turn timid), so off
    static_residual: bool = False
    # perceptual terms (the LPIPS trunk the metrics use, frozen): lpips_weight × LPIPS(reconstruction, next frame);
    # delta_lpips_weight × LPIPS between the RMS-normalised changes reconstruction − reference and next − reference
    # (what ΔLPIPS compares). 0: off
    lpips_weight: float = 0.0
    delta_lpips_weight: float = 0.0
    # whether the decoder's reference features cover the coded cells too (True: the reference at every pixel);
    # False: they are zeroed inside coded cells, so a coded cell's residual comes from its code and the static
    # surroundings, not from the reference's own pixels there (a test of why changes of different chunks decode
    # alike: docs/change_coding.md)
    reference_in_coded_cells: bool = True
    lr: float = 1e-3
    batch_size: int = 16
    steps: int = 2000
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        object.__setattr__(self, "fsq_levels", tuple(int(n) for n in self.fsq_levels))
        if self.quantizer not in ("lfq", "fsq"):
            raise ValueError(f"change tokenizer quantizer: expected 'lfq' or 'fsq', got {self.quantizer!r}")
        if not self.channels or min(self.channels) < 1:
            raise ValueError(f"change tokenizer channels: expected positive ints, got {self.channels!r}")
        if not 1 <= self.lfq_bits <= 14:
            raise ValueError(f"change tokenizer lfq_bits: expected 1..14, got {self.lfq_bits}")
        if self.unroll < 1:
            raise ValueError(f"change tokenizer unroll: expected >= 1, got {self.unroll}")
        if self.changed_pixel_weight <= 0:
            raise ValueError(f"change tokenizer changed_pixel_weight: expected > 0, got {self.changed_pixel_weight}")

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "channels": list(self.channels), "fsq_levels": list(self.fsq_levels)}


def moved_pixels(target: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """bool (b, 1, H, W): pixels of float frames in [-1, 1] (b, 3, H, W) that moved by at least
    ``CHANGE_THRESHOLD`` grey levels in some channel (frames on the uint8 grid: exact)."""
    return ((target - reference).abs() * 127.5 >= CHANGE_THRESHOLD - 0.5).any(1, keepdim=True)


def changed_cells(target: torch.Tensor, reference: torch.Tensor, cell: int) -> torch.Tensor:
    """bool (b, h, w): cells of float frames in [-1, 1] (b, 3, H, W) with a ``moved_pixels`` pixel."""
    moved = moved_pixels(target, reference)[:, 0]  # (b, H, W)
    b, H, W = moved.shape
    return moved.reshape(b, H // cell, cell, W // cell, cell).any(4).any(2)


def to_uint8_grid(x: torch.Tensor) -> torch.Tensor:
    """float (b, 3, H, W) in [-1, 1] rounded to the uint8 grid (what an adapter outputs), still in [-1, 1]."""
    return ((x.clamp(-1, 1) + 1) * 127.5).round() / 127.5 - 1


class ChangeTokenizer(nn.Module):
    def __init__(self, cfg: ChangeTokenizerConfig = ChangeTokenizerConfig()) -> None:
        super().__init__()
        self.cfg, ch = cfg, cfg.channels
        enc = [nn.Conv2d(9, ch[0], 3, padding=1)]  # next frame, reference, their difference
        for i, c in enumerate(ch):
            enc.append(nn.Conv2d(ch[max(i - 1, 0)], c, 3, stride=2, padding=1))
            enc += [ResBlock(c) for _ in range(cfg.res_blocks)]
        self.quantizer = LookupFreeQuantizer(cfg.lfq_bits) if cfg.quantizer == "lfq" else \
            FiniteScalarQuantizer(cfg.fsq_levels)
        code_dim = self.quantizer.bits
        self.encoder = nn.Sequential(*enc, _norm(ch[-1]), nn.SiLU(), nn.Conv2d(ch[-1], code_dim, 1))
        # the reference's features at every scale: full resolution, then after each stride-2 stage
        self.ref_stem = nn.Conv2d(3, ch[0], 3, padding=1)
        self.ref_stages = nn.ModuleList(
            nn.Sequential(nn.Conv2d(ch[max(i - 1, 0)], c, 3, stride=2, padding=1), ResBlock(c)) for i, c in enumerate(ch))
        self.dec_in = nn.Conv2d(code_dim + 1, ch[-1], 3, padding=1)  # codes (0 at NULL) + the NULL mask
        self.dec_blocks = nn.ModuleList(nn.Sequential(*[ResBlock(c) for _ in range(cfg.res_blocks)]) for c in ch)
        self.dec_up = nn.ModuleList(nn.Conv2d(ch[i], ch[max(i - 1, 0)], 3, padding=1) for i in range(len(ch)))
        self.dec_out = nn.Sequential(_norm(ch[0]), nn.SiLU(), nn.Conv2d(ch[0], 4 if cfg.pixel_gate else 3, 3, padding=1))
        self.training_state: dict = {}

    @property
    def codebook_size(self) -> int:
        return self.quantizer.codebook_size

    @property
    def null_id(self) -> int:
        """The reserved id of an unchanged cell (one past the LFQ codes)."""
        return self.codebook_size

    @property
    def vocab_size(self) -> int:
        return self.codebook_size + 1

    @property
    def downsample(self) -> int:
        return 2 ** len(self.cfg.channels)

    def tokens_shape(self, resolution: int) -> tuple[int, int]:
        f = self.downsample
        if resolution % f or resolution < f:
            raise ValueError(f"resolution: expected a multiple of the downsampling factor {f}, got {resolution}")
        return resolution // f, resolution // f

    # ---- the network -------------------------------------------------------------------------------------
    def code(self, target: torch.Tensor, reference: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(pre-quantization latents z float (b, d, h, w), null bool (b, h, w)) of float frames in [-1, 1]."""
        null = ~changed_cells(target, reference, self.downsample)
        return self.encoder(torch.cat([target, reference, target - reference], 1)), null

    def cells_to_pixels(self, cells: torch.Tensor) -> torch.Tensor:
        """(b, 1, h, w) per cell -> (b, 1, H, W): each cell's value on its pixels."""
        return cells.repeat_interleave(self.downsample, 2).repeat_interleave(self.downsample, 3)

    def _reference_pyramid(self, reference: torch.Tensor) -> list[torch.Tensor]:
        feats = [self.ref_stem(reference)]
        for stage in self.ref_stages:
            feats.append(stage(feats[-1]))
        return feats  # full, /2, /4, ... /downsample

    def _decode(self, q: torch.Tensor, null: torch.Tensor, reference: torch.Tensor,
                moved: torch.Tensor | None = None) -> torch.Tensor:
        """q float (b, d, h, w) codes, null bool (b, h, w), reference float (b, 3, H, W) -> float frames: the
        reference plus the predicted residual inside the non-NULL cells, the reference itself elsewhere.

        With the pixel gate the residual is written only where the gate's logit is >= 0; in training
        (``moved``: float (b, 1, H, W), the pixels that really moved) it is written where they moved, so the
        residual learns the values of moving pixels and the gate, by its own BCE (on ``self.gate_logit``), where
        they are: the output a rollout sees is then what training optimised, not a soft blend of the two."""
        feats = self._reference_pyramid(reference)
        coded = (~null).to(q.dtype)[:, None]
        if not self.cfg.reference_in_coded_cells:  # the reference's features only where the code says "copy"
            feats = [f * (1 - F.interpolate(coded, size=f.shape[-2:], mode="nearest")) for f in feats]
        x = self.dec_in(torch.cat([q * coded, coded], 1)) + feats[-1]
        for i in reversed(range(len(self.cfg.channels))):
            x = self.dec_blocks[i](x)
            x = self.dec_up[i](F.interpolate(x, scale_factor=2, mode="nearest")) + feats[i]
        out = self.dec_out(x)
        gate = self.cells_to_pixels(coded)
        if not self.cfg.pixel_gate:
            return reference + gate * out
        self.residual, self.gate_logit = out[:, :3], out[:, 3:]  # kept for the training loss
        pixels = (self.gate_logit >= 0).to(q.dtype) if moved is None else moved
        return reference + gate * pixels * self.residual

    def reconstruct(self, target: torch.Tensor, reference: torch.Tensor,
                    moved: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """One coding step on float frames in [-1, 1]: (reconstruction, null bool (b, h, w), unweighted losses
        {"commitment", "entropy"} over the coded cells). ``moved``: as in ``_decode`` (training)."""
        z, null = self.code(target, reference)
        zero = z.new_zeros(())
        if self.cfg.quantizer == "fsq":  # no codebook terms: every code of the grid is reachable
            q = rearrange(self.quantizer.quantize(rearrange(z, "b d h w -> b h w d")), "b h w d -> b d h w")
            return self._decode(q, null, reference, moved), null, {"commitment": zero, "entropy": zero}
        q = torch.where(z > 0, 1.0, -1.0).to(z.dtype)
        coded_rows = rearrange(z, "b d h w -> (b h w) d")[~rearrange(null, "b h w -> (b h w)")]
        losses = {"commitment": F.mse_loss(coded_rows, torch.sign(coded_rows).detach()) if len(coded_rows) else zero,
                  "entropy": self.quantizer.entropy_loss(coded_rows) if self.training and len(coded_rows) > 1
                  else zero}
        q = z + (q - z).detach()  # straight-through
        return self._decode(q, null, reference, moved), null, losses

    def training_loss(self, frames: list[torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """frames: ``unroll + 1`` float (b, 3, H, W) in [-1, 1], o_t, o_{t+Δ}, ...; the first is the first
        reference, each later reference the previous reconstruction on the uint8 grid (no gradient)."""
        c = self.cfg
        reference, total, stats = frames[0], 0.0, {"recon": 0.0, "coded_share": 0.0}
        for target in frames[1:]:
            moved = moved_pixels(target, reference).float()
            teacher = (torch.ones_like(moved) if c.static_residual else moved) if c.pixel_gate else None
            rec, null, losses = self.reconstruct(target, reference, teacher)
            gate = self.cells_to_pixels((~null).float()[:, None])
            w = gate * (1 + (c.changed_pixel_weight - 1) * moved)
            err = rec - target
            recon = (w * (err.abs() + err.pow(2))).sum() / (3 * w.sum()).clamp_min(1.0)
            total = total + recon + c.commitment_weight * losses["commitment"] + c.entropy_weight * losses["entropy"]
            if c.lpips_weight or c.delta_lpips_weight:
                total = total + self._perceptual(rec, target, reference)
            if c.pixel_gate:  # which pixels of the coded cells move, against the truth
                bce = F.binary_cross_entropy_with_logits(self.gate_logit, moved, reduction="none")
                total = total + c.gate_weight * (gate * bce).sum() / gate.sum().clamp_min(1.0)
                rec = reference + gate * (self.gate_logit >= 0).float() * self.residual  # as a rollout sees it
            stats["recon"] += float(recon.detach()) / (len(frames) - 1)
            stats["coded_share"] += float((~null).float().mean()) / (len(frames) - 1)
            reference = to_uint8_grid(rec.detach())  # the next step's reference: this output as a rollout has it
        return total / (len(frames) - 1), stats

    def _perceptual(self, rec: torch.Tensor, target: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        import metrics

        c = self.cfg
        net = metrics.lpips_net(device=rec.device)
        out = rec.new_zeros(())
        if c.lpips_weight:
            out = out + c.lpips_weight * net.distance_with_grad(rec, target).mean()
        if c.delta_lpips_weight:
            def norm(d):
                return d / torch.sqrt(d.square().mean(dim=(1, 2, 3), keepdim=True) + 1e-8)

            out = out + c.delta_lpips_weight * net.distance_with_grad(norm(rec - reference),
                                                                      norm(target - reference)).mean()
        return out

    # ---- inference: uint8 in / out ----------------------------------------------------------------------
    def _device(self):
        return next(self.parameters()).device

    def encode(self, target: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """uint8 (b, H, W, 3) next frames and references -> ids int64 (b, h, w) in [0, vocab_size): the LFQ code
        of each changed cell, ``null_id`` elsewhere."""
        _check("target", target)
        _check("reference", reference)
        if target.shape != reference.shape:
            raise ValueError(f"target, reference: expected one shape, got {target.shape} and {reference.shape}")
        h, w = self.tokens_shape(target.shape[1])
        out = np.empty((len(target), h, w), np.int64)
        dev = self._device()
        with torch.inference_mode():
            for i in range(0, len(target), INFER_CHUNK):
                t = _to_float(np.ascontiguousarray(target[i:i + INFER_CHUNK])).to(dev)
                r = _to_float(np.ascontiguousarray(reference[i:i + INFER_CHUNK])).to(dev)
                z, null = self.code(t, r)
                ids = self.quantizer.codes_to_indices(rearrange(z, "b d h w -> b h w d"))
                out[i:i + INFER_CHUNK] = torch.where(null, self.null_id, ids).cpu().numpy()
        return out

    def decode(self, ids: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """ids int (b, h, w) and uint8 references (b, H, W, 3) -> uint8 frames: the reference's pixels exactly in
        NULL cells, the reference plus the decoded residual (rounded, clamped) elsewhere."""
        _check("reference", reference)
        ids = np.asarray(ids)
        h, w = self.tokens_shape(reference.shape[1])
        if ids.shape != (len(reference), h, w):
            raise ValueError(f"ids: expected ({len(reference)}, {h}, {w}) for these references, got {ids.shape}")
        if ids.size and (ids.min() < 0 or ids.max() > self.null_id):
            raise ValueError(f"ids: expected values in [0, {self.null_id}] ({self.null_id} = NULL), got "
                             f"[{ids.min()}, {ids.max()}]")
        out = np.empty_like(reference)
        dev, f = self._device(), self.downsample
        with torch.inference_mode():
            for i in range(0, len(ids), INFER_CHUNK):
                idx = torch.as_tensor(ids[i:i + INFER_CHUNK], dtype=torch.long, device=dev)
                null = idx == self.null_id
                q = rearrange(self.quantizer.indices_to_codes(torch.where(null, 0, idx)), "b h w d -> b d h w")
                ref_u8 = reference[i:i + INFER_CHUNK]
                rec = self._decode(q, null, _to_float(np.ascontiguousarray(ref_u8)).to(dev))
                rec = ((rec.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()
                gate = (~null).cpu().numpy().repeat(f, 1).repeat(f, 2)
                out[i:i + INFER_CHUNK] = np.where(gate[..., None], rec, ref_u8)  # NULL cells: bit-exact copies
        return out

    # ---- checkpoints ------------------------------------------------------------------------------------
    def save(self, directory, optimizer=None) -> None:
        save_checkpoint(Path(directory), CHECKPOINT, self, optimizer,
                        {"format_version": FORMAT_VERSION, "config": self.cfg.to_json(),
                         "training": self.training_state}, step=self.training_state.get("step", 0))

    @classmethod
    def load(cls, directory) -> "ChangeTokenizer":
        doc = read_meta(Path(directory), CHECKPOINT)
        if doc.get("format_version") != FORMAT_VERSION:
            raise CheckpointError(f"{directory}: change tokenizer format_version {doc.get('format_version')}, "
                                  f"expected {FORMAT_VERSION}; delete it to train again")
        try:
            cfg = ChangeTokenizerConfig(**doc["config"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{directory}: no valid change tokenizer config ({e})") from None
        model = cls(cfg)
        meta = load_checkpoint(Path(directory), CHECKPOINT, model)
        model.training_state = meta.get("training", {})
        return model.eval()


def _check(name: str, a) -> None:
    if not isinstance(a, np.ndarray) or a.dtype != np.uint8 or a.ndim != 4 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected numpy uint8 (b, H, W, 3), got {getattr(a, 'dtype', type(a))} "
                         f"{getattr(a, 'shape', '')}")


def is_trained(directory) -> bool:
    return (Path(directory) / SUMMARY_FILE).is_file()


# ---- training -----------------------------------------------------------------------------------------------
def _episode_frames(reader, split: str, views) -> list[np.ndarray]:
    """Per (episode, view) the uint8 frames (T+1, H, W, 3), episodes in id order."""
    out = []
    for ref in sorted(reader.episodes(split=split), key=lambda r: r.episode_id):
        ep = reader.load_episode(ref, views=views)
        out += [ep.frames[v] for v in views]
    return out


def _windows(seqs: list[np.ndarray], rng, n: int, chunks: tuple[int, int], unroll: int) -> list[np.ndarray]:
    """``unroll + 1`` uint8 batches (n, H, W, 3): frames t, t+Δ, ... of random (episode, view) sequences."""
    picks = []
    while len(picks) < n:
        s = seqs[rng.integers(len(seqs))]
        d = int(rng.integers(chunks[0], chunks[1] + 1))
        if len(s) <= unroll * d:
            continue
        t = int(rng.integers(0, len(s) - unroll * d))
        picks.append(s[t: t + unroll * d + 1: d])
    return [np.stack([p[k] for p in picks]) for k in range(unroll + 1)]


def evaluate(model: ChangeTokenizer, reader, views, chunk: int, split: str = "test", seed: int = 0) -> dict:
    """Held-out reconstruction per view at Δ = ``chunk``: one step from the real o_t (PSNR, LPIPS, share of
    coded cells) and the second step of a two-step unroll from the tokenizer's own reconstruction."""
    import metrics

    net, rng, out = metrics.lpips_net(), np.random.default_rng([seed, 7]), {}
    for v in views:
        seqs = _episode_frames(reader, split, (v,))
        o0, o1, o2 = _windows(seqs, rng, EVAL_PAIRS_PER_VIEW, (chunk, chunk), 2)
        ids1 = model.encode(o1, o0)
        r1 = model.decode(ids1, o0)
        r2 = model.decode(model.encode(o2, r1), r1)
        out[v] = {"n": len(o0), "psnr_db": float(metrics.psnr(o1, r1).mean()),
                  "lpips": float(metrics.lpips_distance(o1, r1, net).mean()),
                  "coded_share": float((ids1 != model.null_id).mean()),
                  "unroll2_psnr_db": float(metrics.psnr(o2, r2).mean()),
                  "unroll2_lpips": float(metrics.lpips_distance(o2, r2, net).mean())}
    return {"chunk": chunk, "lpips_metric": net.name, "per_view": out}


def train_change_tokenizer(reader, cfg: ChangeTokenizerConfig, out_dir, views, chunks: tuple[int, int],
                           eval_chunk: int, resume: bool = True, show_progress: bool = True,
                           time_budget_s: float | None = None, log=print, device: str = "cpu") -> dict:
    """Train on windows of the training split (Δ drawn from ``chunks``, every view) on ``device``, resuming from
    ``out_dir``; evaluate on the test split at ``eval_chunk``. Returns the summary, also in SUMMARY_FILE."""
    from tqdm import tqdm

    out_dir, t_start = Path(out_dir), time.time()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        model = ChangeTokenizer(cfg)
    model.tokens_shape(reader.resolution)
    model.to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, betas=(0.9, 0.99), weight_decay=1e-4)
    step, seconds, rng = 0, 0.0, np.random.default_rng(cfg.seed)
    if resume and (out_dir / f"{CHECKPOINT}.json").is_file():
        saved = ChangeTokenizer.load(out_dir).cfg
        if dataclasses.replace(saved, steps=cfg.steps) != cfg:
            raise CheckpointError(f"{out_dir}: the change tokenizer there has another config; delete it or use "
                                  "another directory")
        tr = load_checkpoint(out_dir, CHECKPOINT, model, opt)["training"]
        step, seconds = int(tr["step"]), float(tr["seconds"])
        rng.bit_generator.state = tr["rng"]
        log(f"change tokenizer: resuming from step {step}")
    seqs = _episode_frames(reader, "train", tuple(views))
    load_s = time.time() - t_start
    warmup, stopped, t0, stats = max(1, min(100, cfg.steps // 10)), "steps", time.time(), {}
    bar = tqdm(total=cfg.steps, initial=step, disable=not show_progress, desc="change tokenizer", leave=False)
    model.train()

    def checkpoint(stop):
        model.training_state = {"step": step, "seconds": round(seconds + time.time() - t0, 3), "stopped": stop,
                                "rng": rng.bit_generator.state}
        model.save(out_dir, optimizer=opt)

    while step < cfg.steps:
        elapsed = time.time() - t0
        if time_budget_s is not None and seconds + elapsed >= time_budget_s:
            stopped = "time_budget"
            break
        frames = [_to_float(torch.from_numpy(x).to(device)) for x in _windows(seqs, rng, cfg.batch_size, chunks,
                                                                                cfg.unroll)]
        frac = budget_fraction(step, cfg.steps, seconds + elapsed,
                               None if time_budget_s is None else time_budget_s)
        for g in opt.param_groups:
            g["lr"] = warmup_cosine(cfg.lr, step, warmup, frac)
        loss, stats = model.training_loss(frames)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        bar.update(1)
        bar.set_postfix(recon=f"{stats['recon']:.4f}", coded=f"{stats['coded_share']:.2f}")
        if step % CHECKPOINT_EVERY == 0 and step < cfg.steps:
            checkpoint(None)
    bar.close()
    checkpoint(stopped)
    seconds = model.training_state["seconds"]
    model.eval()
    summary = {"steps": step, "target_steps": cfg.steps, "stopped": stopped, "seconds": seconds,
               "load_seconds": round(load_s, 1), "params": sum(p.numel() for p in model.parameters()),
               "final_stats": stats, "config": cfg.to_json(),
               **evaluate(model, reader, views, eval_chunk)}
    write_json(out_dir / SUMMARY_FILE, summary)
    pv = summary["per_view"]
    log("change tokenizer: " + f"{step} steps ({stopped}), {seconds:.0f} s; " + "; ".join(
        f"{v}: PSNR {p['psnr_db']:.1f} dB, LPIPS {p['lpips']:.4f}, coded {p['coded_share']:.0%}" for v, p in pv.items()))
    return summary
