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


TARGET_CODES = ("frame", "change")
ACTION_SLOTS = ("fitted", "bound")  # DWorldEvalConfig.action_slots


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
    # -- what the future views are coded as (docs/change_coding.md) --
    # "frame": image codes of the future frame (the paper). "change": change tokens of a second tokenizer that
    # codes the future frame given the current one (NULL where nothing changes, copied bit-exactly); the current
    # views and the history stay image codes
    target_code: str = "frame"
    change_tokenizer_steps: int = 100000  # in practice bounded by change_tokenizer_seconds
    change_tokenizer_seconds: float = 300.0
    change_lfq_bits: int = 10  # 1024 change codes + NULL
    change_pixel_weight: float = 4.0  # loss weight of the pixels that really changed, inside the coded cells
    change_unroll: int = 2  # coding steps per training sample; after the first, against its own reconstruction
    # -- action tokenizer (FAST) --
    # 0: the alphabet size, i.e. no BPE merges: each token is one quantised DCT coefficient at a fixed place
    # of the frequency-major order, so a token's meaning does not depend on its neighbours (a lever against
    # merged tokens too rare for a small model to learn what they do)
    fast_vocab_size: int = 512
    fast_scale: float = 10.0
    # the action segment's length: "fitted", the longest encoding among the training chunks (the shortest
    # sequence; an unseen chunk that needs more tokens loses its tail, counted in the training summary), or
    # "bound", chunk_max x action_dim, the longest any chunk of up to chunk_max steps can need (nothing truncated)
    action_slots: str = "fitted"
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
    # -- levers for ablations (docs/dworldeval.md#levers); every default is the paper's recipe --
    # a learned per-view scalar (init 1) times the one-hot of the current code at the same cell, added to the
    # visual logits: "nothing changes here" for free, so the weights can go to what the actions move
    copy_bias: bool = False
    # share of training windows whose whole target is masked (m = 1) instead of the level λ ~ U(0, 1):
    # decoding starts from a fully masked target, where the uniform schedule puts almost no training signal
    full_mask_share: float = 0.0
    # loss weight of the visual target cells whose code differs from the current code at that cell (1: the
    # paper's uniform weight); most cells copy the current frame and drown the few that the actions move
    changed_cell_weight: float = 1.0
    # share of training windows whose action segment is [PAD]: the unconditional model of classifier-free
    # guidance (Δ stays, so only the actions are dropped)
    action_dropout: float = 0.0
    # decoding: logits = l_uncond + s·(l_cond − l_uncond) for the visual and progress logits; 1 is plain
    # conditional decoding, > 1 pushes the decoder towards what the actions explain (needs action_dropout > 0)
    guidance_scale: float = 1.0
    # action-token embeddings of the FAST base symbols (integers k in [-M, M]) start in value order along a
    # random direction, so nearby coefficients start out alike instead of as unrelated random vectors
    ordinal_action_init: bool = False
    # beyond the paper ("actions enter as tokens only"): a learned summary of the action segment added to every
    # target slot's input (zero at initialisation), so each future cell reads the chunk without first having
    # to learn where in the sequence it is
    action_broadcast: bool = False
    # -- training diagnostic (teacher-forced, own / shuffled / zeroed actions; train.py) --
    diagnostic_every: int = 300  # updates between two diagnostics (and one at the end); 0 disables it
    diagnostic_windows: int = 128  # fixed validation windows it scores, chosen once with a fixed seed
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
            (self.fast_vocab_size >= 0, "fast_vocab_size", ">= 0 (0: the alphabet size, no BPE merges)"),
            (self.action_slots in ACTION_SLOTS, "action_slots", f"one of {', '.join(map(repr, ACTION_SLOTS))}"),
            (0.0 <= self.full_mask_share <= 1.0, "full_mask_share", "in [0, 1]"),
            (self.changed_cell_weight > 0.0, "changed_cell_weight", "> 0 (1: the paper's uniform weight)"),
            (0.0 <= self.action_dropout <= 1.0, "action_dropout", "in [0, 1]"),
            (self.guidance_scale >= 0.0, "guidance_scale", ">= 0 (1: plain conditional decoding)"),
            (self.guidance_scale == 1.0 or self.action_dropout > 0.0, "guidance_scale",
             "1 when action_dropout is 0 (guidance needs an unconditional model, trained on action-dropped "
             "windows)"),
            (self.target_code in TARGET_CODES, "target_code", f"one of {', '.join(map(repr, TARGET_CODES))}"),
            (1 <= self.change_lfq_bits <= 14, "change_lfq_bits", "in 1..14"),
            (self.change_pixel_weight > 0, "change_pixel_weight", "> 0"),
            (self.change_unroll >= 1, "change_unroll", ">= 1"),
            (self.change_tokenizer_steps >= 0, "change_tokenizer_steps", ">= 0"),
            (self.diagnostic_every >= 0, "diagnostic_every", ">= 0 (0 disables the diagnostic)"),
            (self.diagnostic_windows >= 1, "diagnostic_windows", ">= 1"),
        ]
        for ok, key, expected in checks:
            if not ok:
                got = f", got {getattr(self, key)!r}" if hasattr(self, key) else ""
                raise ConfigError(f"dworldeval config: {key} must be {expected}{got}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def lever_labels(cfg: DWorldEvalConfig) -> dict[str, str]:
    """{key: short label} of every setting of ``cfg`` that departs from the paper's recipe (the defaults above)
    in a way that changes what the model does, sizes and budgets aside; in the order they act."""
    paper, out = DWorldEvalConfig(), {}
    if (cfg.chunk_min, cfg.chunk_max) != (paper.chunk_min, paper.chunk_max):
        d = f"Δ = {cfg.chunk_min}" if cfg.chunk_min == cfg.chunk_max else f"Δ {cfg.chunk_min}–{cfg.chunk_max}"
        out["chunk_min"] = out["chunk_max"] = d
    if cfg.fast_vocab_size != paper.fast_vocab_size:
        out["fast_vocab_size"] = "FAST without merges" if cfg.fast_vocab_size == 0 else f"FAST {cfg.fast_vocab_size}"
    if cfg.target_code != paper.target_code:
        out["target_code"] = "change tokens"
    if cfg.full_mask_share != paper.full_mask_share:
        out["full_mask_share"] = f"{cfg.full_mask_share:.0%} fully masked windows"
    if cfg.changed_cell_weight != paper.changed_cell_weight:
        out["changed_cell_weight"] = f"changed cells ×{cfg.changed_cell_weight:g}"
    if cfg.copy_bias != paper.copy_bias:
        out["copy_bias"] = "NULL bias" if cfg.target_code == "change" else "copy bias"
    if cfg.ordinal_action_init != paper.ordinal_action_init:
        out["ordinal_action_init"] = "ordinal action init"
    if cfg.action_broadcast != paper.action_broadcast:
        out["action_broadcast"] = "action broadcast"
    if cfg.action_dropout != paper.action_dropout:
        out["action_dropout"] = f"{cfg.action_dropout:.0%} action dropout"
    if cfg.guidance_scale != paper.guidance_scale:
        out["guidance_scale"] = f"guidance {cfg.guidance_scale:g}"
    if cfg.decode_steps != paper.decode_steps:
        out["decode_steps"] = f"{cfg.decode_steps} decode steps"
    return out
