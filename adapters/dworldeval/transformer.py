"""The dWorldEval backbone: one bidirectional transformer over the unified token sequence (Sec. 3.2.1, 3.3).

Token, modality and (learned, per slot) position embeddings are summed; pre-LN encoder blocks attend over the
whole sequence (bidirectional, as MMaDA/LLaDA; ``[PAD]`` keys are masked out). Two output heads read only the
target segment: image codes for the future views and the 11 progress values (Sec. 3.3). Actions enter as
tokens only — no cross-attention, no AdaLN.

Notation: b - batch, n - sequence, t - target positions, d - model width, c - codebook size.
"""

from __future__ import annotations

import torch
from torch import nn

from adapters.dworldeval.sequence import N_MODALITIES, PAD, SequenceLayout, Vocab


class MaskedDiffusionTransformer(nn.Module):
    def __init__(self, vocab: Vocab, layout: SequenceLayout, d_model: int, layers: int, heads: int,
                 mlp_ratio: float = 4.0, dropout: float = 0.0) -> None:
        super().__init__()
        self.vocab, self.layout = vocab, layout
        self.token = nn.Embedding(vocab.size, d_model)
        self.modality = nn.Embedding(N_MODALITIES, d_model)
        self.position = nn.Parameter(torch.zeros(layout.length, d_model))
        nn.init.normal_(self.position, std=0.02)
        block = nn.TransformerEncoderLayer(d_model, heads, int(d_model * mlp_ratio), dropout=dropout,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(block, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d_model)
        self.visual_head = nn.Linear(d_model, vocab.codebook_size)
        self.progress_head = nn.Linear(d_model, vocab.progress_size)
        self.register_buffer("modality_ids", torch.from_numpy(layout.modality_ids()), persistent=False)

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``tokens``: int64 (b, n) -> (visual logits (b, t-1, c), progress logits (b, 11)) over the target."""
        if tokens.shape[1] != self.layout.length:
            raise ValueError(f"tokens: expected (b, {self.layout.length}), got {tuple(tokens.shape)}")
        x = self.token(tokens) + self.modality(self.modality_ids)[None] + self.position[None]
        x = self.blocks(x, src_key_padding_mask=tokens == PAD)
        target = self.norm(x[:, self.layout.target_start:])
        return self.visual_head(target[:, :-1]), self.progress_head(target[:, -1])

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())
