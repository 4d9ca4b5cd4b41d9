"""``LatentVideoConfig``: the sizes and budgets of a latent video-diffusion baseline, read from a profile's
``[models.<name>]`` table; and ``Design``: what makes each baseline itself (how actions enter, how history is
kept, which objective), fixed in code by each adapter rather than configured.

The three baselines share every default here except the history offsets and the sampler settings their own
config classes set, so that at one profile they have about the same parameter count and budget.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from harness.errors import ConfigError

ACTION_ROUTES = ("adaln", "cross-per-frame", "cross-pooled")
PREDICT = ("frame", "change")


@dataclass(frozen=True)
class Design:
    """What distinguishes one baseline from another (documented at the top of each adapter module).

    ``action_route``: ``adaln`` — c_j = MLP(noise level_j) + embed(chunk into frame j) drives AdaLN (WorldGym);
    ``cross-per-frame`` — frame j's tokens cross-attend to the embeddings of its own chunk's steps and the
    instruction (Ctrl-World); ``cross-pooled`` — one latent action embedding of the whole chunk, mean-pooled over
    time, projected and added to the instruction tokens all frames cross-attend to (WorldEval).
    ``diffusion_forcing``: every frame of a training window gets its own noise level and loss (WorldGym);
    otherwise the context frames are clean and only the target is denoised. ``canvas``: views side by side as
    one image under 2-D positions of that image (Ctrl-World). ``language``: conditions on the instruction.
    ``pose``: every frame, history included, is conditioned on the robot's pose in it (Ctrl-World: a pose token
    in each frame's cross-attention context; the imagined frames' poses follow from the chunks by the model's
    fitted pose step, ``model.PoseModel``).
    """

    objective: str
    action_route: str
    diffusion_forcing: bool = False
    canvas: bool = False
    language: bool = True
    pose: bool = False

    def __post_init__(self):
        if self.action_route not in ACTION_ROUTES:
            raise ValueError(f"action_route {self.action_route!r}: expected one of {ACTION_ROUTES}")
        if self.pose and self.action_route != "cross-per-frame":
            raise ValueError("pose: a pose token per frame needs action_route 'cross-per-frame'")


@dataclass(frozen=True)
class LatentVideoConfig:
    # -- the shared VAE (one per dataset and these values: ``shared_vae.py``) --
    vae_channels: tuple[int, ...] = (32, 64)
    vae_latent_channels: int = 4
    vae_kl_weight: float = 1e-4
    vae_lr: float = 1e-3
    vae_batch_size: int = 16
    vae_steps: int = 4000
    vae_seconds: float = 300.0
    # -- history: frames at t − kΔ for k in history_offsets (before the episode's start: o_0), then o_t --
    history_offsets: tuple[int, ...] = ()
    history_dropout: float = 0.15  # share of training windows whose history is o_t (the "w/o memory" variant)
    # -- transformer --
    patch: int = 4  # on the 16×16 latent of a 64² view: 16 tokens a view
    d_model: int = 128
    layers: int = 4
    heads: int = 4
    mlp_ratio: float = 4.0
    max_text_tokens: int = 12
    # -- chunk length Δ (sampled in [chunk_min, chunk_max] in training) --
    chunk_min: int = 4
    chunk_max: int = 4
    # -- sampling --
    sampling_steps: int = 10
    context_noise: float = 0.0  # level the context frames are re-noised to at inference (WorldGym)
    # how context_noise stabilises the context: "add", fresh noise to that level (this harness's first recipe);
    # "label", clean context frames that the network is told are at that level (WorldGym's original)
    context_noise_mode: str = "add"
    action_dropout: float = 0.0  # share of training windows without actions (classifier-free guidance)
    # noise augmentation of the context in training (Ctrl-World; EDM σ, the frames told their level): o_t at
    # σ ~ U(0, current_noise_max), each history frame at σ = |N(0, history_noise_std²)|; clean at sampling
    current_noise_max: float = 0.0
    history_noise_std: float = 0.0
    guidance_scale: float = 1.0  # 1: plain conditional sampling
    # what the target frame's latent is (docs/change_coding.md): "frame", the latent of o_{t+Δ} (every original);
    # "change", the latent change z_{t+Δ} − z_t (scaled to unit variance), decoded as a residual on the current
    # frame where the decoded change reaches 3 grey levels and copied from it elsewhere
    predict: str = "frame"
    # -- optimisation --
    lr: float = 1e-3
    weight_decay: float = 0.01
    batch_size: int = 16
    steps: int = 20000
    seconds: float = 1200.0
    checkpoint_every: int = 200
    seed: int = 0
    # weight EMA for sampling (WorldGym samples from one): 0, off (sampling reads the trained weights); else the
    # decay of an exponential moving average of the weights, kept beside them and loaded for sampling
    ema_decay: float = 0.0
    # -- memory (compute settings, not the recipe: the same model, less GPU memory) --
    # "fp32", or "auto": bf16 autocast where the device has fast bf16 matmuls (a GPU), fp32 weights and losses
    precision: str = "fp32"
    # recompute each DiT block's activations in the backward pass instead of keeping them (training only)
    activation_checkpointing: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "vae_channels", tuple(int(c) for c in self.vae_channels))
        object.__setattr__(self, "history_offsets", tuple(int(k) for k in self.history_offsets))
        checks = [
            (all(k >= 1 for k in self.history_offsets) and len(set(self.history_offsets)) == len(self.history_offsets),
             "history_offsets", "distinct chunk counts >= 1 (frames t − kΔ)"),
            (0.0 <= self.history_dropout <= 1.0, "history_dropout", "in [0, 1]"),
            (self.d_model % self.heads == 0, "d_model", "divisible by heads"),
            (2 <= self.chunk_min <= self.chunk_max, "chunk_min/chunk_max", "2 <= chunk_min <= chunk_max"),
            (self.sampling_steps >= 2, "sampling_steps", ">= 2"),
            (0.0 <= self.context_noise < 1.0, "context_noise", "in [0, 1)"),
            (0.0 <= self.action_dropout <= 1.0, "action_dropout", "in [0, 1]"),
            (self.guidance_scale == 1.0 or self.action_dropout > 0.0, "guidance_scale",
             "1 when action_dropout is 0 (guidance needs the unconditional model action dropout trains)"),
            (self.steps >= 0 and self.seconds > 0, "steps/seconds", "steps >= 0 and seconds > 0"),
            (self.batch_size >= 1 and self.patch >= 1, "batch_size/patch", ">= 1"),
            (self.predict in PREDICT, "predict", f"one of {', '.join(map(repr, PREDICT))}"),
            (self.precision in ("fp32", "auto", "bf16"), "precision", 'one of "fp32", "auto", "bf16"'),
            (0.0 <= self.ema_decay < 1.0, "ema_decay", "in [0, 1) (0: no EMA)"),
            (self.context_noise_mode in ("add", "label"), "context_noise_mode", 'one of "add", "label"'),
            (self.current_noise_max >= 0.0 and self.history_noise_std >= 0.0, "current_noise_max/history_noise_std",
             ">= 0 (0: clean context in training)"),
        ]
        for ok, key, expected in checks:
            if not ok:
                got = f", got {getattr(self, key)!r}" if hasattr(self, key) else ""
                raise ConfigError(f"{type(self).__name__}: {key} must be {expected}{got}")

    @property
    def frames(self) -> int:
        """Frames in one window: the history, the current frame and the target."""
        return len(self.history_offsets) + 2

    def vae_config(self):
        from adapters.latent_diffusion.vae import VAEConfig

        return VAEConfig(channels=self.vae_channels, latent_channels=self.vae_latent_channels,
                         kl_weight=self.vae_kl_weight, lr=self.vae_lr, batch_size=self.vae_batch_size,
                         steps=self.vae_steps, seconds=self.vae_seconds, seed=self.seed)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


# Keys added after checkpoints were first recorded, with the value a recorded config without them was trained under.
LATER_KEYS = {"predict": "frame", "ema_decay": 0.0, "precision": "fp32", "activation_checkpointing": False,
              "context_noise_mode": "add", "current_noise_max": 0.0, "history_noise_std": 0.0}
# Keys a resumed training may change (budgets, inference settings); any other difference is refused.
RESUMABLE_KEYS = frozenset({"steps", "seconds", "vae_steps", "vae_seconds", "checkpoint_every", "sampling_steps",
                            "context_noise", "context_noise_mode", "guidance_scale", "precision",
                            "activation_checkpointing"})
# (ema_decay is not resumable: an average started at another decay is another average)
