"""``DWorldEvalConfig``: every size and budget of the dWorldEval adapter, read from a profile's
``[models.dworldeval]`` table (the same code runs smoke, quick and paper; a profile is configuration).

Defaults follow the paper where it is specific (App. A: K = 4 keyframes, Δ sampled from [2, 8], w_score = 2,
w_vis = 1, AdamW; Sec. 3.2.2: history at reduced resolution, global view only) and docs/dworldeval.md where the
paper's 8B shapes cannot run (here d = 192, 4 layers; the quick profile's table: d = 128, 8×8 tokens per 64² view).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from harness.errors import ConfigError


@dataclass(frozen=True)
class DWorldEvalConfig:
    """``DWorldEvalAdapter.config_class``: the profile's ``[models.dworldeval]`` table is read into it (keys and
    types checked, ``harness.config.config_from_table``); a missing key keeps the default here."""

    # -- image tokenizer (MAGVIT-v2 style, LFQ) --
    tokenizer_channels: tuple[int, ...] = (32, 64, 128)  # 3 stages: 8x downsampling
    tokenizer_res_blocks: int = 1
    lfq_bits: int = 10  # 2**10 = 1024 codes
    tokenizer_steps: int = 2000
    tokenizer_batch_size: int = 32
    tokenizer_lr: float = 1e-3
    tokenizer_entropy_weight: float = 0.02  # LFQ entropy term; 0.1 kept every code in use but cost ~1 dB PSNR
    tokenizer_seconds: float = 300.0  # wall-clock cap (quick: "each trains in <= 10 min")
    # -- action tokenizer (FAST) --
    fast_vocab_size: int = 512
    fast_scale: float = 10.0
    # -- sequence --
    history_frames: int = 4  # K (Sec. 3.2.2, App. A); 0 disables memory
    history_resolution: int = 32  # reduced resolution of history keyframes (Sec. 3.2.2)
    chunk_min: int = 2  # Δ sampled from [chunk_min, chunk_max] in training (App. A)
    chunk_max: int = 8
    max_text_tokens: int = 12
    history_dropout: float = 0.15  # share of training windows without memory, so K = 0 is a usable ablation
    # -- transformer --
    d_model: int = 192
    layers: int = 4
    heads: int = 6
    mlp_ratio: float = 4.0
    dropout: float = 0.0
    precision: str = "auto"  # "auto": bf16 autocast where the device has fast bf16 matmuls, else "fp32"
    # -- masked discrete diffusion (Eq. 1) --
    w_progress: float = 2.0  # App. A: w_score = 2
    w_visual: float = 1.0  # App. A: w_vis = 1
    min_mask_rate: float = 0.02
    decode_steps: int = 16  # iterative parallel decoding steps
    decode_temperature: float = 0.0  # 0: greedy (argmax) token choice, confidence-ordered unmasking
    # -- optimisation --
    lr: float = 5e-4
    weight_decay: float = 0.01
    batch_size: int = 16
    steps: int = 4000
    seconds: float = 600.0  # wall-clock cap of transformer training
    checkpoint_every: int = 200
    seed: int = 0

    def __post_init__(self) -> None:
        checks = [
            (len(self.tokenizer_channels) >= 1, "tokenizer_channels", "at least one stage"),
            (1 <= self.lfq_bits <= 14, "lfq_bits", "in 1..14"),
            (self.history_frames >= 0, "history_frames", ">= 0"),
            (2 <= self.chunk_min <= self.chunk_max, "chunk_min/chunk_max", "2 <= chunk_min <= chunk_max"),
            (self.d_model % self.heads == 0, "d_model", "divisible by heads"),
            (0.0 <= self.history_dropout <= 1.0, "history_dropout", "in [0, 1]"),
            (0.0 < self.min_mask_rate < 1.0, "min_mask_rate", "in (0, 1)"),
            (self.decode_steps >= 1, "decode_steps", ">= 1"),
            (self.steps >= 0 and self.tokenizer_steps >= 0, "steps", ">= 0"),
            (self.precision in ("auto", "bf16", "fp32"), "precision", 'one of "auto", "bf16", "fp32"'),
        ]
        for ok, key, expected in checks:
            if not ok:
                raise ConfigError(f"dworldeval config: {key} must be {expected}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)
