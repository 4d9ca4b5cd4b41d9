"""The two architectures of the learned policies (imported only where a policy is trained or loaded: torch).

- ``ChunkCNN`` (``bc-cnn``): the views a policy sees are stacked on the channel axis and run through stride-2
  FiLM stages (``harness.judges.network.FiLMStage``: the instruction embedding modulates every stage, because the
  same scene asks for different motions under different instructions), pooled to 4x4, then an MLP head gives the
  action chunk ``(Δ, A)`` through tanh (Meta-World's actions live in [-1, 1]).
- ``FrozenFeatureMLP`` (``alexnet-mlp``): the ImageNet AlexNet trunk of the LPIPS metric, frozen, on each view
  (upsampled to 128 px so that its last stage keeps a 7x7 map, pooled to 3x3), its features concatenated with
  the instruction embedding and an MLP head. Nothing in the encoder is trained, so it sees the scene only
  through generic features: a policy of a different kind from the end-to-end CNN, as the paper ranks several
  architectures, not one network at several ages.

Both take uint8 frames ``{view: (B, H, W, 3)}`` in the order of ``views`` and instruction ids ``(B,)``.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from harness.judges.network import POOLED, FiLMStage

ALEXNET_INPUT = 128  # px the frozen trunk sees (its stride-32 stack keeps a 7x7 map at 128)
ALEXNET_POOLED = 3


def _to_unit(frames: torch.Tensor) -> torch.Tensor:
    """uint8 ``(B, H, W, 3)`` -> float ``(B, 3, H, W)`` in [-1, 1]."""
    return frames.permute(0, 3, 1, 2).float() / 127.5 - 1.0


class ChunkCNN(nn.Module):
    def __init__(self, n_views: int, n_instructions: int, channels: tuple[int, ...], embedding_dim: int,
                 hidden: int, chunk: int, action_dim: int) -> None:
        super().__init__()
        self.chunk, self.action_dim = chunk, action_dim
        self.embed = nn.Embedding(n_instructions, embedding_dim)
        widths = (3 * n_views, *channels)
        self.stages = nn.ModuleList(FiLMStage(a, b, embedding_dim) for a, b in zip(widths[:-1], widths[1:]))
        self.head = nn.Sequential(nn.Linear(channels[-1] * POOLED * POOLED + embedding_dim, hidden), nn.SiLU(),
                                  nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, chunk * action_dim))

    def forward(self, frames: list[torch.Tensor], instruction_ids: torch.Tensor) -> torch.Tensor:
        h = torch.cat([_to_unit(f) for f in frames], dim=1)
        e = self.embed(instruction_ids)
        for stage in self.stages:
            h = stage(h, e)
        h = F.adaptive_avg_pool2d(h, POOLED).flatten(1)
        out = self.head(torch.cat([h, e], dim=1))
        return torch.tanh(out).view(-1, self.chunk, self.action_dim)


class AlexNetFeatures(nn.Module):
    """The LPIPS AlexNet trunk, frozen: uint8 frames -> float features ``(B, 256 * 3 * 3)``."""

    def __init__(self) -> None:
        super().__init__()
        import metrics

        net = metrics.lpips_net()
        # the trunk's five stages (conv1..conv5 with their ReLUs and pools) as the metric uses them; its own
        # ImageNet scaling layer maps [-1, 1] input to what the trunk was trained on
        self.scaling = net.model.scaling_layer
        self.trunk = net.model.net
        self.backbone = net.name  # "lpips[alex]" or, without the pretrained weights, "lpips[alex-random]"
        for p in self.parameters():
            p.requires_grad_(False)
        self.eval()

    def train(self, mode: bool = True):  # frozen: always in eval mode
        return super().train(False)

    @torch.no_grad()
    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(_to_unit(frames), size=(ALEXNET_INPUT, ALEXNET_INPUT), mode="bilinear",
                          align_corners=False)
        h = self.trunk(self.scaling(x))[-1]  # relu5: (B, 256, 7, 7)
        return F.adaptive_avg_pool2d(h, ALEXNET_POOLED).flatten(1)


class FrozenFeatureMLP(nn.Module):
    """An MLP head on precomputed (or on-line) frozen features of each view."""

    FEATURES = 256 * ALEXNET_POOLED * ALEXNET_POOLED

    def __init__(self, n_views: int, n_instructions: int, embedding_dim: int, hidden: int, chunk: int,
                 action_dim: int) -> None:
        super().__init__()
        self.chunk, self.action_dim = chunk, action_dim
        self.embed = nn.Embedding(n_instructions, embedding_dim)
        self.norm = nn.LayerNorm(self.FEATURES * n_views)
        self.head = nn.Sequential(nn.Linear(self.FEATURES * n_views + embedding_dim, hidden), nn.SiLU(),
                                  nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, chunk * action_dim))

    def forward_features(self, features: torch.Tensor, instruction_ids: torch.Tensor) -> torch.Tensor:
        out = self.head(torch.cat([self.norm(features), self.embed(instruction_ids)], dim=1))
        return torch.tanh(out).view(-1, self.chunk, self.action_dim)
