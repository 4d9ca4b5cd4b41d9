"""``ctrlworld``: Ctrl-World reimplemented at the harness's scale on the shared latent backbone.

Follows the original:
- one canvas: the views side by side as one wide image, its tokens placed by fixed 2-D positions of that image
  (row, column across every view), so one frame's attention spans every camera and a token's neighbours across a
  view's seam are its neighbours on the canvas (the original's U-Net sees the views as one image);
- pose-conditioned frames: every frame, history included, is conditioned on the robot's pose in it, one pose
  token in that frame's cross-attention context (``model.PoseModel``); the target frame also cross-attends to its
  own action chunk (one token per control step) and every frame to the instruction; the noise level alone
  drives AdaLN;
- memory: sparse history frames at fixed past offsets (t − 4Δ, t − 2Δ) concatenated in time with o_t as context
  of the frame being generated;
- noise augmentation of the context in training, as the original: o_t at σ ~ U(0, 0.2), each history frame at
  σ = |N(0, 0.3²)| (clean at sampling);
- an EDM-preconditioned denoiser sampled with Euler steps on the Karras σ grid, with classifier-free guidance
  on the action condition (actions dropped in 10% of training windows give the unconditional model).

Scaled down: the shared 16×16×4 latent of a small VAE trained on the dataset instead of the Stable Video
Diffusion VAE and U-Net it fine-tunes; d = 128, 4 blocks; two memory frames; 10 sampling steps; guidance 1.5.

Deviates (named):
- trained from scratch: no pretrained video prior (``Capabilities.pretrained`` False; every table says so);
- the original's actions are end-effector poses, so an imagined frame's pose is its action; a harness dataset's
  actions are the platform's (Meta-World: hand displacements), so an imagined frame's pose is the last pose
  advanced by a least-squares pose step fitted on the training episodes (its fit R² is in the training summary);
- the context frames are told their augmentation level (a per-frame noise-level embedding), where the original's
  U-Net gets one noise level for the whole clip and scales the noised history;
- 10% action dropout for guidance where the original drops 5%.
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
    current_noise_max: float = 0.2  # o_t at σ ~ U(0, 0.2) in training
    history_noise_std: float = 0.3  # history frames at σ = |N(0, 0.3²)| in training


class CtrlWorldAdapter(LatentVideoAdapter):
    name = "ctrlworld"
    config_class = CtrlWorldConfig
    design = Design(objective="edm", action_route="cross-per-frame", canvas=True, pose=True)
