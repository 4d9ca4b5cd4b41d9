"""The small convolutional VAE the three video-diffusion baselines share (their latent space).

The originals all diffuse in the latent space of a pretrained Stable-Diffusion-family VAE (8x downsampling, 4
channels). Here one small VAE is trained by the harness on the dataset's own frames, once per dataset and VAE
configuration, and every baseline trained on that dataset reuses it, so that the comparison between them
isolates how actions enter and how history is kept. At 64² a 4x downsampling (16×16×4 latents) is used: at 8x
the latent keeps too little of a 64² frame for a gripper a few pixels wide.

Loss: L1 + MSE reconstruction and a small KL term towards N(0, I) (as SD's autoencoder, without its
adversarial and perceptual terms, which do not fit the CPU budget). Latents are the posterior mean, scaled by
``latent_scale`` (1 / std of training latents, measured after training) so the diffusion models see
unit-variance inputs, as SD's 0.18215.

Training, encoding and decoding run where the VAE's weights are (``ConvVAE.load(..., device=...)``,
``train_vae(..., device=...)``): frames go over as uint8, latents stay there, decoded frames come back as uint8.

Einstein notation: b batch, c channels, H W pixel grid, h w latent grid (H / 2**len(channels)).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from harness.checkpoints import exists, load_checkpoint, read_meta, save_checkpoint, write_json
from harness.compute import device_generator
from harness.errors import CheckpointError
from harness.schedule import budget_fraction, warmup_cosine

CHECKPOINT = "vae"
SUMMARY_FILE = "vae_summary.json"
INFER_CHUNK = 256  # frames per forward pass in encode/decode: bounded memory at any batch size


@dataclasses.dataclass(frozen=True)
class VAEConfig:
    channels: tuple[int, ...] = (32, 64)  # each stage halves H and W: 4x at two stages
    latent_channels: int = 4
    kl_weight: float = 1e-4
    lr: float = 1e-3
    batch_size: int = 16  # measured: ~0.2 s a step on 2 cores; more small steps beat fewer large ones here
    steps: int = 4000
    seconds: float = 300.0  # wall-clock cap of the optimiser steps (a third of it is each baseline's share)
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        if not self.channels or min(self.channels) < 1:
            raise ValueError(f"vae channels: expected a non-empty tuple of positive ints, got {self.channels!r}")
        if self.latent_channels < 1:
            raise ValueError(f"vae latent_channels: expected >= 1, got {self.latent_channels}")

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "channels": list(self.channels)}

    def architecture_hash(self) -> str:
        """What decides the latent space (not the budget): two configs with one hash train the same VAE."""
        keys = {k: v for k, v in self.to_json().items() if k not in ("steps", "seconds")}
        return hashlib.sha256(json.dumps(keys, sort_keys=True).encode()).hexdigest()[:10]


class _ResBlock(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.n1, self.c1 = nn.GroupNorm(8, c), nn.Conv2d(c, c, 3, padding=1)
        self.n2, self.c2 = nn.GroupNorm(8, c), nn.Conv2d(c, c, 3, padding=1)

    def forward(self, x):
        return x + self.c2(F.silu(self.n2(self.c1(F.silu(self.n1(x))))))


class ConvVAE(nn.Module):
    def __init__(self, cfg: VAEConfig) -> None:
        super().__init__()
        self.cfg = cfg
        ch = cfg.channels
        enc = [nn.Conv2d(3, ch[0], 3, padding=1)]
        c = ch[0]
        for width in ch:
            enc += [nn.Conv2d(c, width, 4, stride=2, padding=1), _ResBlock(width)]
            c = width
        enc += [nn.GroupNorm(8, c), nn.SiLU(), nn.Conv2d(c, 2 * cfg.latent_channels, 3, padding=1)]
        self.encoder = nn.Sequential(*enc)
        dec = [nn.Conv2d(cfg.latent_channels, c, 3, padding=1), _ResBlock(c)]
        for width in reversed((ch[0],) + ch[:-1]):
            dec += [nn.ConvTranspose2d(c, width, 4, stride=2, padding=1), _ResBlock(width)]
            c = width
        dec += [nn.GroupNorm(8, c), nn.SiLU(), nn.Conv2d(c, 3, 3, padding=1)]
        self.decoder = nn.Sequential(*dec)
        # 1 / std of the training latents, set after training (a buffer: saved with the weights)
        self.register_buffer("latent_scale", torch.ones(()))

    @property
    def factor(self) -> int:
        return 2 ** len(self.cfg.channels)

    def latent_shape(self, resolution: int) -> tuple[int, int, int]:
        if resolution % self.factor:
            raise ValueError(f"resolution {resolution}: expected a multiple of the VAE's {self.factor}x downsampling")
        return (self.cfg.latent_channels, resolution // self.factor, resolution // self.factor)

    def posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x float (b, 3, H, W) in [-1, 1] -> (mean, logvar) (b, c, h, w), unscaled."""
        mean, logvar = self.encoder(x).chunk(2, dim=1)
        return mean, logvar.clamp(-20.0, 10.0)

    def forward(self, x: torch.Tensor, gen: torch.Generator | None = None) -> tuple[torch.Tensor, dict]:
        """Reconstruction and losses of x (b, 3, H, W); ``gen``: the reparametrisation noise's generator (for the
        device of x; None: torch's global one)."""
        mean, logvar = self.posterior(x)
        noise = torch.empty_like(mean).normal_(generator=gen)  # randn_like's layout, from ``gen``
        z = mean + noise * (0.5 * logvar).exp()
        rec = self.decoder(z)
        recon = (rec - x).abs().mean() + F.mse_loss(rec, x)
        kl = 0.5 * (mean.pow(2) + logvar.exp() - 1.0 - logvar).mean()
        total = recon + self.cfg.kl_weight * kl
        return rec, {"total": total, "recon": recon, "kl": kl}

    # ---- uint8 frames <-> scaled latents (inference) ----------------------------------------------------
    @torch.no_grad()
    def encode(self, frames: np.ndarray) -> torch.Tensor:
        """uint8 (b, H, W, 3) -> float32 (b, c, h, w): the posterior mean times ``latent_scale``."""
        frames = np.asarray(frames)
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f"VAE.encode: expected uint8 frames (b, H, W, 3), got {frames.dtype} {frames.shape}")
        dev = self.latent_scale.device
        if not len(frames):
            return torch.zeros((0, *self.latent_shape(frames.shape[1])), device=dev)
        out = [self.posterior(to_float(frames[i: i + INFER_CHUNK], dev))[0] for i in range(0, len(frames), INFER_CHUNK)]
        return torch.cat(out).float() * self.latent_scale

    @torch.no_grad()
    def decode_tensor(self, latents: torch.Tensor) -> torch.Tensor:
        """float (b, c, h, w) scaled latents -> uint8 (b, H, W, 3) on the VAE's device (``decode`` brings them
        to the host)."""
        z = latents.to(self.latent_scale.device).float() / self.latent_scale
        out = [self.decoder(z[i: i + INFER_CHUNK]) for i in range(0, len(z), INFER_CHUNK)]
        x = torch.cat(out) if out else torch.zeros((0, 3, z.shape[-2] * self.factor, z.shape[-1] * self.factor),
                                                   device=z.device)
        return ((x.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8).permute(0, 2, 3, 1)

    def decode(self, latents: torch.Tensor) -> np.ndarray:
        """float (b, c, h, w) scaled latents -> uint8 (b, H, W, 3)."""
        return self.decode_tensor(latents).cpu().numpy()

    def save(self, directory: Path, optimizer=None, meta: dict | None = None, step: int = 0) -> None:
        save_checkpoint(directory, CHECKPOINT, self, optimizer, {"config": self.cfg.to_json(), **(meta or {})}, step)

    @classmethod
    def load(cls, directory: Path, device: str | torch.device = "cpu") -> "ConvVAE":
        """The saved VAE, in eval mode, on ``device``."""
        meta = read_meta(directory, CHECKPOINT)
        try:
            cfg = VAEConfig(**meta["config"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{Path(directory) / (CHECKPOINT + '.json')}: no valid VAE config ({e})") from None
        vae = cls(cfg)
        load_checkpoint(directory, CHECKPOINT, vae)
        return vae.to(device).eval()


def to_float(frames: np.ndarray, device: str | torch.device = "cpu") -> torch.Tensor:
    """uint8 (b, H, W, 3) -> float32 (b, 3, H, W) in [-1, 1] on ``device`` (sent as uint8: a quarter of the
    bytes)."""
    x = torch.from_numpy(np.ascontiguousarray(frames)).to(device)
    return x.permute(0, 3, 1, 2).float() / 127.5 - 1.0


def vae_training_step(vae: ConvVAE, opt: torch.optim.Optimizer, x: torch.Tensor,
                      gen: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """One AdamW update on a batch of frames x float (b, 3, H, W) in [-1, 1] (on the VAE's device); returns the
    losses as detached device tensors (nothing here waits on the device; the caller reads them when it logs)."""
    _, losses = vae(x, gen)
    opt.zero_grad(set_to_none=True)
    losses["total"].backward()
    opt.step()
    return {k: v.detach() for k, v in losses.items()}


def is_trained(directory: Path) -> bool:
    return (Path(directory) / SUMMARY_FILE).is_file()


def _frames(reader, split: str, views, log=print, max_bytes: int | None = None) -> np.ndarray:
    """Every frame of ``views`` of ``split``, episode by episode; above ``max_bytes``
    (``harness.data.reader.FRAME_CACHE_MAX_BYTES``) every k-th frame of each episode, strided as it is read, so
    the whole split is never in memory at once."""
    from harness.data.reader import frame_stride

    refs = sorted(reader.episodes(split=split), key=lambda r: r.episode_id)
    if not refs:
        raise ValueError(f"VAE: the dataset's split {split!r} has no episodes")
    stride = frame_stride(reader, refs, len(views), max_bytes)
    if stride > 1:
        log(f"VAE: the {split} split's frames exceed the frame cache; keeping one frame in {stride}")
    parts = []
    for r in refs:
        frames = reader.load_episode(r, views=views).frames
        parts += [frames[v][::stride].copy() if stride > 1 else frames[v] for v in views]
    return np.concatenate(parts)


def train_vae(reader, cfg: VAEConfig, out: Path, views, resume: bool = True, show_progress: bool = True,
              log=print, device: str | torch.device = "cpu") -> dict:
    """Train on random training-split frames of every view, on ``device``; write ``vae.*`` and the summary (test
    PSNR, LPIPS, latent scale) into ``out``. Resumes from the last checkpoint; only the budget may change between
    calls. The init is drawn on the CPU (the same VAE whatever the device), the reparametrisation noise on
    ``device`` from a generator seeded at ``cfg.seed + step``."""
    from tqdm import tqdm

    import metrics

    out, t_start, views = Path(out), time.time(), tuple(views)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        vae = ConvVAE(cfg)
    vae.to(device)
    opt = torch.optim.AdamW(vae.parameters(), lr=cfg.lr, betas=(0.9, 0.99), weight_decay=1e-4)
    step, seconds = 0, 0.0
    if resume and exists(out, CHECKPOINT):
        saved = read_meta(out, CHECKPOINT).get("config", {})
        if VAEConfig(**saved).architecture_hash() != cfg.architecture_hash():
            raise CheckpointError(f"{out}: a VAE of another configuration is there; delete it to train this one")
        meta = load_checkpoint(out, CHECKPOINT, vae, opt)
        step, seconds = int(meta["step"]), float(meta.get("seconds", 0.0))
        log(f"VAE: resuming at step {step}")
    train = _frames(reader, "train", views, log)
    rng = np.random.default_rng([cfg.seed, step])
    t0, stopped = time.time(), "steps"
    bar = tqdm(total=cfg.steps, initial=step, desc="latent VAE", disable=not show_progress, leave=False)
    vae.train()
    gen = device_generator(device, cfg.seed + step)  # the reparametrisation noise, apart from the caller's RNG
    while step < cfg.steps:
        elapsed = seconds + time.time() - t0
        if elapsed >= cfg.seconds:
            stopped = "seconds"
            break
        x = to_float(train[rng.integers(0, len(train), cfg.batch_size)], device)
        for g in opt.param_groups:
            g["lr"] = warmup_cosine(cfg.lr, step, 100, budget_fraction(step, cfg.steps, elapsed, cfg.seconds))
        losses = vae_training_step(vae, opt, x, gen)
        step += 1
        bar.update(1)
        bar.set_postfix(recon=f"{losses['recon'].item():.4f}", kl=f"{losses['kl'].item():.2f}")
        if step % 250 == 0:
            vae.save(out, opt, {"seconds": seconds + time.time() - t0}, step)
    bar.close()
    seconds += time.time() - t0
    vae.eval()
    # the latent scale: 1 / std of the posterior means of (up to) 2000 training frames
    sample = train[np.random.default_rng(cfg.seed).choice(len(train), min(2000, len(train)), replace=False)]
    vae.latent_scale.fill_(1.0)
    vae.latent_scale.fill_(float(1.0 / vae.encode(sample).std().clamp_min(1e-6)))
    vae.save(out, opt, {"seconds": seconds}, step)
    test = _frames(reader, "test", views, log)
    test = test[np.unique(np.linspace(0, len(test) - 1, min(400, len(test))).round().astype(np.int64))]
    rec = vae.decode(vae.encode(test))
    mse = ((rec.astype(np.float64) - test.astype(np.float64)) ** 2).mean(axis=(1, 2, 3))
    net = metrics.lpips_net(device=device)
    summary = {"steps": step, "stopped": stopped, "seconds": round(seconds, 1),
               "seconds_this_call": round(time.time() - t_start, 1),
               "params": sum(p.numel() for p in vae.parameters()), "latent_shape": list(vae.latent_shape(test.shape[1])),
               "latent_scale": float(vae.latent_scale), "test_frames": len(test),
               "test_psnr_db": float(np.mean(10 * np.log10(255.0 ** 2 / np.maximum(mse, 1e-10)))),
               "test_lpips": float(metrics.lpips_distance(test, rec, net).mean()), "lpips_metric": net.name,
               "config": cfg.to_json()}
    write_json(out / SUMMARY_FILE, summary)
    log(f"VAE: {step} steps ({stopped}), {seconds:.0f} s, test PSNR {summary['test_psnr_db']:.2f} dB, "
        f"{net.name} {summary['test_lpips']:.4f}")
    return summary
