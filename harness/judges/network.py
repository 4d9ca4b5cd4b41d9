"""The success classifier's network: a small CNN over one view, modulated by a learned instruction embedding.

Every stage is a stride-2 3x3 convolution, group norm, FiLM from the instruction embedding (``h·(1+γ) + β``),
SiLU; the last stage is pooled to 4x4 (any frame size) and a two-layer head, which also sees the embedding,
gives one logit. The instruction conditions every stage because what success looks like differs by task (a
closed drawer, a pressed button, a block on its goal) while the scene is the same. Imported only when a judge
is trained or loaded (it imports torch).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

POOLED = 4  # the last feature map is pooled to POOLED x POOLED whatever the frame size


class FiLMStage(nn.Module):
    def __init__(self, c_in: int, c_out: int, embedding_dim: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 3, stride=2, padding=1)
        self.norm = nn.GroupNorm(min(8, c_out), c_out)
        self.film = nn.Linear(embedding_dim, 2 * c_out)
        nn.init.zeros_(self.film.weight)  # starts as the identity modulation
        nn.init.zeros_(self.film.bias)

    def forward(self, h: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        gamma, beta = self.film(e)[:, :, None, None].chunk(2, dim=1)
        return F.silu(self.norm(self.conv(h)) * (1 + gamma) + beta)


class FrameSuccessNet(nn.Module):
    """uint8 frames ``(B, H, W, 3)`` and instruction ids ``(B,)`` -> success logits ``(B,)``."""

    def __init__(self, n_instructions: int, channels: tuple[int, ...], embedding_dim: int, hidden: int) -> None:
        super().__init__()
        self.embed = nn.Embedding(n_instructions, embedding_dim)
        widths = (3, *channels)
        self.stages = nn.ModuleList(FiLMStage(a, b, embedding_dim) for a, b in zip(widths[:-1], widths[1:]))
        self.head = nn.Sequential(nn.Linear(channels[-1] * POOLED * POOLED + embedding_dim, hidden), nn.SiLU(),
                                  nn.Linear(hidden, 1))

    def forward(self, frames: torch.Tensor, instruction_ids: torch.Tensor) -> torch.Tensor:
        h = frames.permute(0, 3, 1, 2).float() / 127.5 - 1.0
        e = self.embed(instruction_ids)
        for stage in self.stages:
            h = stage(h, e)
        h = F.adaptive_avg_pool2d(h, POOLED).flatten(1)
        return self.head(torch.cat([h, e], dim=1)).squeeze(1)
