"""``worldgym``: WorldGym (world-model-eval) reimplemented at the harness's scale on the shared latent backbone.

Follows the original:
- DiT blocks with spatial, then causal temporal attention over a sliding window of recent frames;
- per-frame conditioning c_j = MLP(noise level_j) + embed(action chunk into frame j), driving AdaLN-Zero in every
  block: actions enter through normalisation modulation only, no cross-attention, no language;
- diffusion forcing: every frame of a training window has its own noise level and its own loss, so the model
  learns to denoise a frame given context at any noise level;
- v-prediction, DDIM sampling with 10 steps; at inference the context frames are stabilised at a low noise
  level (``context_noise``), which diffusion forcing makes in-distribution and which damps compounding errors.
  The original keeps the context frames clean and only labels them with that level
  (``context_noise_mode = "label"``, the paper profile); the quick profile's checkpoint re-noises them with fresh
  noise ("add", this harness's first recipe);
- sampling from a weight EMA (``ema_decay``: 0.9999 in the paper profile; the quick checkpoint has none).

Scaled down: the shared 16×16×4 latent of a small VAE trained on the dataset instead of a pretrained
Stable-Diffusion VAE; d = 128, 4 blocks, 4×4 latent patches (16 tokens a view) instead of a DiT-XL-sized model;
a window of the two previous chunks' frames (t − 2Δ, t − Δ) plus o_t instead of a longer context; one frame per
chunk (frames at stride Δ) instead of every control step. Trained from scratch: no pretrained video prior
(``Capabilities.pretrained`` False; every table says so).
"""

from __future__ import annotations

from dataclasses import dataclass

from adapters.latent_diffusion.adapter import LatentVideoAdapter
from adapters.latent_diffusion.config import Design, LatentVideoConfig


@dataclass(frozen=True)
class WorldGymConfig(LatentVideoConfig):
    history_offsets: tuple[int, ...] = (2, 1)  # the sliding window: the two previous chunks' frames
    sampling_steps: int = 10  # DDIM
    context_noise: float = 0.1  # u of the cosine schedule: alpha = 0.988, a light re-noising of the context


class WorldGymAdapter(LatentVideoAdapter):
    name = "worldgym"
    config_class = WorldGymConfig
    design = Design(objective="v-prediction", action_route="adaln", diffusion_forcing=True, language=False)
