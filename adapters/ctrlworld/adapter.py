"""``ctrlworld``: Ctrl-World reimplemented at the harness's scale on the shared latent backbone.

Follows the original:
- the views side by side in one frame's tokens, so one frame's attention spans every camera (see Deviates);
- per-frame cross-attention from the frame's tokens to the embeddings of its own action chunk (one token per
  control step) and of the instruction; the noise level alone drives AdaLN;
- memory: sparse history frames at fixed past offsets (t − 4Δ, t − 2Δ) concatenated in time with o_t, clean,
  as context of the frame being generated;
- an EDM-preconditioned denoiser sampled with Euler steps on the Karras σ grid, with classifier-free guidance
  on the action condition (actions dropped in 10% of training windows give the unconditional model).

Scaled down: the shared 16×16×4 latent of a small VAE trained on the dataset instead of the Stable Video
Diffusion VAE and U-Net it fine-tunes; d = 128, 4 blocks; two memory frames; 10 sampling steps; guidance 1.5.

Deviates (named, not yet built):
- trained from scratch: no pretrained video prior (``Capabilities.pretrained`` False; every table says so);
- the original conditions every frame, history included, on its end-effector pose; here the history frames get
  the null action and no pose (the dataset has the proprio state; a pose embedding is not built);
- the original augments the history and current frames with noise in training; here they are clean;
- the "canvas" is a reorder of the tokens under one learned position per token, which a learned embedding does
  not distinguish from separate views: it changes nothing but the order (no 2-D positions).
"""

from __future__ import annotations

from dataclasses import dataclass

from adapters.latent_diffusion.adapter import LatentVideoAdapter
from adapters.latent_diffusion.config import Design, LatentVideoConfig


@dataclass(frozen=True)
class CtrlWorldConfig(LatentVideoConfig):
    history_offsets: tuple[int, ...] = (4, 2)  # sparse memory: t − 4Δ and t − 2Δ
    sampling_steps: int = 10  # Euler on the Karras grid
    action_dropout: float = 0.1
    guidance_scale: float = 1.5


class CtrlWorldAdapter(LatentVideoAdapter):
    name = "ctrlworld"
    config_class = CtrlWorldConfig
    design = Design(objective="edm", action_route="cross-per-frame", canvas=True)
