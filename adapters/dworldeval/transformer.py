"""The dWorldEval backbone: one bidirectional transformer over the unified token sequence (Sec. 3.2.1, 3.3).

Token, modality and learned position embeddings are summed (a future-view slot shares its position embedding
with the current-view slot of the same cell: ``SequenceLayout.position_ids``); pre-LN encoder blocks attend
over the whole sequence (bidirectional, as MMaDA/LLaDA; ``[PAD]`` keys are masked out). Two output heads read
only the target segment: image codes for the future views and the 11 progress values (Sec. 3.3). The image
head is tied to the image-code rows of the token embedding (as BERT/MaskGIT heads are), so a target slot that
attends to the unchanged code at its cell already scores that code highest. Actions enter as tokens only — no
cross-attention, no AdaLN.

Notation: b - batch, n - sequence, t - target positions, d - model width, c - codebook size.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from adapters.dworldeval.sequence import N_MODALITIES, PAD, SequenceLayout, Vocab
from harness.compute import bf16_matmuls_are_fast


def autocast_dtype(precision: str, device: str) -> torch.dtype | None:
    """``precision`` "auto" (bf16 where it is fast), "bf16" or "fp32" -> the autocast dtype, None for fp32."""
    if precision == "fp32" or (precision == "auto" and not bf16_matmuls_are_fast(device)):
        return None
    return torch.bfloat16


def encoder_block(layer: nn.TransformerEncoderLayer, x: torch.Tensor, attend: torch.Tensor) -> torch.Tensor:
    """One pre-LN encoder block (``norm_first=True``, GELU, its dropouts) computed from ``layer``'s parameters
    with ``scaled_dot_product_attention`` and a boolean key mask ``attend`` (b, 1, 1, n).

    Why not ``layer(x, src_key_padding_mask=...)``: on the CPU PyTorch's padding-mask path is several times
    slower (measured on 2 cores at batch 16: a bf16 forward 910 -> 142 ms, forward + backward 2.6 -> 1.1 s),
    and its inference fast path slower still. Same parameters, so checkpoints are unchanged; fp32 outputs
    agree to ~1e-5 (a test compares the two)."""
    attn = layer.self_attn
    b, n, d = x.shape
    heads = attn.num_heads
    q, k, v = F.linear(layer.norm1(x), attn.in_proj_weight, attn.in_proj_bias) \
        .view(b, n, 3, heads, d // heads).permute(2, 0, 3, 1, 4)
    y = F.scaled_dot_product_attention(q, k, v, attn_mask=attend, dropout_p=attn.dropout if layer.training else 0.0)
    x = x + layer.dropout1(attn.out_proj(y.transpose(1, 2).reshape(b, n, d)))
    return x + layer.dropout2(layer.linear2(layer.dropout(F.gelu(layer.linear1(layer.norm2(x))))))


class MaskedDiffusionTransformer(nn.Module):
    def __init__(self, vocab: Vocab, layout: SequenceLayout, d_model: int, layers: int, heads: int,
                 mlp_ratio: float = 4.0, dropout: float = 0.0, precision: str = "fp32") -> None:
        super().__init__()
        self.vocab, self.layout, self.precision = vocab, layout, precision
        self.token = nn.Embedding(vocab.size, d_model)
        self.modality = nn.Embedding(N_MODALITIES, d_model)
        self.position = nn.Parameter(torch.zeros(int(layout.position_ids().max()) + 1, d_model))
        nn.init.normal_(self.position, std=0.02)
        nn.init.normal_(self.token.weight, std=0.02)
        nn.init.normal_(self.modality.weight, std=0.02)  # one scale for all three, so none drowns the others
        block = nn.TransformerEncoderLayer(d_model, heads, int(d_model * mlp_ratio), dropout=dropout,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(block, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d_model)
        self.visual_bias = nn.Parameter(torch.zeros(vocab.codebook_size))
        self.progress_head = nn.Linear(d_model, vocab.progress_size)
        self.register_buffer("modality_ids", torch.from_numpy(layout.modality_ids()), persistent=False)
        self.register_buffer("position_ids", torch.from_numpy(layout.position_ids()), persistent=False)

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``tokens``: int64 (b, n) -> (visual logits (b, t-1, c), progress logits (b, 11)) over the target."""
        if tokens.shape[1] != self.layout.length:
            raise ValueError(f"tokens: expected (b, {self.layout.length}), got {tuple(tokens.shape)}")
        # weights stay fp32; matmuls run in bf16 where that is fast; the logits come back fp32
        dtype = autocast_dtype(self.precision, tokens.device.type)
        with torch.autocast(tokens.device.type, dtype=dtype or torch.float32, enabled=dtype is not None):
            visual, progress = self._forward(tokens)
        return visual.float(), progress.float()

    def _forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.token(tokens) + self.modality(self.modality_ids)[None] + self.position[self.position_ids][None]
        attend = (tokens != PAD)[:, None, None, :]  # (b, 1, 1, n): every query sees every non-[PAD] key
        for layer in self.blocks.layers:
            x = encoder_block(layer, x, attend)
        target = self.norm(x[:, self.layout.target_start:])
        codes = self.token.weight[self.vocab.image0: self.vocab.image0 + self.vocab.codebook_size]
        visual = F.linear(target[:, :-1], codes, self.visual_bias)
        return visual, self.progress_head(target[:, -1])

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())
