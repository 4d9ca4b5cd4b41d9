"""``vae-oracle`` and ``vae-oracle[residual]``: the simulator's frames through the baselines' shared VAE
(``adapters/coded_oracle.py``).

They come with every baseline row (``WorldModel.reference_models``; the three baselines of one dataset share one
VAE, so the runner keeps one copy of each row). ``vae-oracle`` decodes each frame's posterior mean: what any
denoiser in this latent space can reach at best. ``vae-oracle[residual]`` writes the decoded change
D(E(o_{t+Δ})) − D(E(o_t)) onto the previous frame where it reaches ``CHANGE_THRESHOLD`` grey levels (dilated by
``GATE_MARGIN_PX``) and copies the previous frame elsewhere: a continuous latent has no "unchanged code", so the
gate is the size of the decoded change.
"""

from __future__ import annotations

import numpy as np
import torch

from adapters import change_coding
from adapters.coded_oracle import FrameCodedOracle

GATE_MARGIN_PX = 2  # dilation of the gate in pixels: the decoder blurs an edge over about two pixels


class VaeOracleAdapter(FrameCodedOracle):
    name = "vae-oracle"
    code_name = "the baselines' shared VAE"

    def __init__(self, vae, resolution: int, residual: bool = False) -> None:
        super().__init__(resolution, residual)
        self.vae = vae

    def code(self, frames: np.ndarray) -> torch.Tensor:
        return self.vae.encode(frames)

    def decode(self, code: torch.Tensor) -> np.ndarray:
        return self.vae.decode(code)

    def gate(self, code_before, decoded_before, code_after, decoded_after) -> np.ndarray:
        change = change_coding.decoded_change(decoded_after, decoded_before)
        return change_coding.pixel_gate(change, change_coding.CHANGE_THRESHOLD, GATE_MARGIN_PX)
