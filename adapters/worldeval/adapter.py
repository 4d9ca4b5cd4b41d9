"""``worldeval``: WorldEval reimplemented at the harness's scale on the shared latent backbone.

Follows the original:
- a latent action embedding of the whole chunk: each control step embedded, mean-pooled over time, projected
  and added to the instruction context that every frame's tokens cross-attend to (the original takes the
  policy's latent action; here the embedding is learned from the actions themselves);
- no memory: the next frame is generated from o_t alone;
- flow matching with Euler sampling (10 steps).

Scaled down: the shared 16×16×4 latent of a small VAE trained on the dataset instead of a pretrained video
model's VAE and backbone; d = 128, 4 blocks; one frame per chunk. Trained from scratch: no pretrained video prior
(``Capabilities.pretrained`` False; every table says so).
"""

from __future__ import annotations

from dataclasses import dataclass

from adapters.latent_diffusion.adapter import LatentVideoAdapter
from adapters.latent_diffusion.config import Design, LatentVideoConfig


@dataclass(frozen=True)
class WorldEvalConfig(LatentVideoConfig):
    history_offsets: tuple[int, ...] = ()  # no memory
    sampling_steps: int = 10


class WorldEvalAdapter(LatentVideoAdapter):
    name = "worldeval"
    config_class = WorldEvalConfig
    design = Design(objective="flow-matching", action_route="cross-pooled")
