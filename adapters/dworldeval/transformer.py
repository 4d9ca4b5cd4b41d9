"""The dWorldEval backbone: one bidirectional transformer over the unified token sequence (Sec. 3.2.1, 3.3).

Token, modality and learned position embeddings are summed (a future-view slot shares its position embedding
with the current-view slot of the same cell: ``SequenceLayout.position_ids``); pre-LN encoder blocks attend
over the whole sequence (bidirectional, as MMaDA/LLaDA; ``[PAD]`` keys are masked out). Two output heads read
only the target segment: image codes for the future views and the 11 progress values (Sec. 3.3). The image
head is tied to the image-code rows of the token embedding (as BERT/MaskGIT heads are), so a target slot that
attends to the unchanged code at its cell already scores that code highest. Actions enter as tokens only — no
cross-attention, no AdaLN.

Two opt-in levers (``DWorldEvalConfig``; off in the paper's recipe): ``copy_bias`` adds a learned per-view
scalar times the one-hot of the current code at the same cell to the visual logits (of NULL, for change tokens), and
``init_ordinal_actions`` starts the FAST base symbols' embeddings in value order. A third,
``action_broadcast``, departs from "actions as tokens only": a summary of the action segment (each slot
projected to a few features, concatenated in slot order, one linear map to d; zero at initialisation) is
added to the input of every target slot, so each future cell reads the chunk directly instead of having to
learn an attention pattern for it first.

Notation: b - batch, n - sequence, t - target positions, d - model width, c - codebook size.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from adapters.dworldeval.sequence import N_MODALITIES, PAD, SequenceLayout, Vocab, no_change_targets
from harness.compute import autocast

ACTION_SLOT_FEATURES = 16  # features per action slot in the action_broadcast summary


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
                 mlp_ratio: float = 4.0, dropout: float = 0.0, precision: str = "fp32",
                 copy_bias: bool = False, action_broadcast: bool = False) -> None:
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
        self.visual_bias = nn.Parameter(torch.zeros(vocab.target_size))
        self.progress_head = nn.Linear(d_model, vocab.progress_size)
        # only registered when on, so the checkpoints of the paper's recipe keep exactly their parameters
        self.copy_scale = nn.Parameter(torch.ones(layout.views)) if copy_bias else None
        if action_broadcast:  # slot order is kept (FAST without merges: slot = (frequency, dimension))
            self.action_slot = nn.Linear(d_model, ACTION_SLOT_FEATURES)
            self.action_summary = nn.Linear(layout.action_len * ACTION_SLOT_FEATURES, d_model)
            nn.init.zeros_(self.action_summary.weight)  # starts as the paper's model; grows as it helps
            nn.init.zeros_(self.action_summary.bias)
        else:
            self.action_slot = self.action_summary = None
        self.register_buffer("modality_ids", torch.from_numpy(layout.modality_ids()), persistent=False)
        self.register_buffer("position_ids", torch.from_numpy(layout.position_ids()), persistent=False)

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``tokens``: int64 (b, n) -> (visual logits (b, t-1, c), progress logits (b, 11)) over the target."""
        if tokens.shape[1] != self.layout.length:
            raise ValueError(f"tokens: expected (b, {self.layout.length}), got {tuple(tokens.shape)}")
        # weights stay fp32; matmuls run in bf16 where that is fast; the logits come back fp32
        with autocast(self.precision, tokens.device.type):
            visual, progress = self._forward(tokens)
        visual = visual.float()
        if self.copy_scale is not None:  # added in fp32: a bf16 logit would round the small learned scalar
            visual = self._add_copy_bias(visual, tokens)
        return visual, progress.float()

    def _add_copy_bias(self, visual: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        """``visual`` (b, t-1, c) plus ``copy_scale[view]`` at the "no change" token of every target cell: the
        current frame's code there, or NULL for change tokens (``no_change_targets``)."""
        layout = self.layout
        current = no_change_targets(tokens, layout, self.vocab)  # (b, t-1)
        # checked by name on the CPU only: elsewhere the check would wait on the device at every step (scatter_add's
        # own bounds check still fails there, with a less helpful message)
        if current.device.type == "cpu" and (current.min() < 0 or current.max() >= self.vocab.target_size):
            raise ValueError(f"tokens: the current-view segment must hold image codes (ids {self.vocab.image0}.."
                             f"{self.vocab.image0 + self.vocab.codebook_size - 1}) for the copy bias")
        scale = self.copy_scale.repeat_interleave(layout.frame_tokens)  # (t-1,): one scalar per view
        return visual.scatter_add(-1, current[..., None], scale.expand(current.shape)[..., None])

    @torch.no_grad()
    def init_ordinal_actions(self, symbol_ids: list[int], generator: torch.Generator | None = None) -> torch.Tensor:
        """Set the token embeddings of the action base symbols ``symbol_ids`` (unified ids, in value order:
        entry i is the integer ``i - M`` with ``M = (len - 1) / 2``) to ``base + (k / M)·u + noise``; returns u.

        ``base`` and the noise are drawn like the usual init (std 0.02 per entry), ``u`` is a random direction
        with the norm of such a row (0.02·sqrt(d)), and the noise has its component along ``u`` removed, so the
        rows are ordered exactly by value along ``u`` and otherwise as distinct as random rows are."""
        if len(symbol_ids) < 3 or len(symbol_ids) % 2 != 1:
            raise ValueError(f"symbol_ids: expected the 2M + 1 (odd, >= 3) base symbols, got {len(symbol_ids)}")
        weight = self.token.weight
        n, d = len(symbol_ids), weight.shape[1]
        m = (n - 1) // 2
        base = torch.randn(d, generator=generator) * 0.02
        direction = torch.randn(d, generator=generator)
        direction = direction / direction.norm()
        noise = torch.randn(n, d, generator=generator) * 0.02
        noise -= (noise @ direction)[:, None] * direction[None]
        k = torch.arange(-m, m + 1, dtype=torch.float32)
        u = direction * (0.02 * d ** 0.5)
        rows = base[None] + (k / m)[:, None] * u[None] + noise
        weight[torch.as_tensor(symbol_ids, dtype=torch.long)] = rows.to(weight.dtype).to(weight.device)
        return u

    def _forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.token(tokens) + self.modality(self.modality_ids)[None] + self.position[self.position_ids][None]
        if self.action_summary is not None:
            lay = self.layout
            summary = self.action_summary(self.action_slot(x[:, lay.action_start: lay.target_start]).flatten(1))
            x = torch.cat([x[:, : lay.target_start], x[:, lay.target_start:] + summary[:, None]], dim=1)
        attend = (tokens != PAD)[:, None, None, :]  # (b, 1, 1, n): every query sees every non-[PAD] key
        for layer in self.blocks.layers:
            x = encoder_block(layer, x, attend)
        target = self.norm(x[:, self.layout.target_start:])
        codes = self.token.weight[self.vocab.target0: self.vocab.target0 + self.vocab.target_size]
        visual = F.linear(target[:, :-1], codes, self.visual_bias)
        return visual, self.progress_head(target[:, -1])

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())
