"""The latent video transformer the three baselines share: DiT blocks over a short sequence of latent frames.

Input: F latent frames of V views, each view patchified into P tokens, so a frame is N = V·P tokens. Every
block does, in order (WorldGym's / Ctrl-World's factorised video DiT):

    spatial self-attention   over the N tokens of one frame
    temporal self-attention  over the F frames at one token position, causal (frame j sees frames <= j)
    cross-attention          (optional) from the frame's tokens to that frame's context tokens
    MLP

each of the first, second and fourth modulated by AdaLN-Zero from a per-frame conditioning vector c_j (shift,
scale and a gate initialised at zero, so every block starts as the identity, as DiT). What goes into c_j and
into the cross-attention context is each baseline's own way of listening to actions (``conditioning.py``);
this module only gives both routes.

Einstein notation: b batch, f frames, n tokens of a frame, l context tokens, d model width.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
import torch.utils.checkpoint
from einops import rearrange
from torch import nn


def timestep_embedding(level: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoidal features of a scalar noise level (any real value; the objective scales it): (...,) -> (..., dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=level.device, dtype=torch.float32) / half)
    args = level.float()[..., None] * 1000.0 * freqs
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


def canvas_positions(rows: int, cols: int, dim: int) -> torch.Tensor:
    """Fixed 2-D sin-cos positions (rows·cols, dim) of a grid in row-major order: half the features encode the
    row, half the column (as ViT/MAE), so tokens side by side on a canvas are neighbours across a view's seam."""
    if dim % 4:
        raise ValueError(f"d_model {dim}: 2-D sin-cos positions need a multiple of 4")
    quarter = dim // 4
    omega = 1.0 / 10000 ** (torch.arange(quarter, dtype=torch.float32) / quarter)

    def axis(pos: torch.Tensor) -> torch.Tensor:
        out = pos.float()[:, None] * omega[None]
        return torch.cat([torch.sin(out), torch.cos(out)], dim=1)

    r, c = torch.meshgrid(torch.arange(rows), torch.arange(cols), indexing="ij")
    return torch.cat([axis(r.reshape(-1)), axis(c.reshape(-1))], dim=1)


class Attention(nn.Module):
    def __init__(self, d: int, heads: int, context_dim: int | None = None) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(context_dim or d, 2 * d)
        self.out = nn.Linear(d, d)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None, causal: bool = False,
                key_padding: torch.Tensor | None = None) -> torch.Tensor:
        """x (B, n, d), context (B, l, d) or None (self-attention); ``key_padding`` bool (B, l), True = ignore."""
        ctx = x if context is None else context
        q = rearrange(self.q(x), "b n (h e) -> b h n e", h=self.heads)
        k, v = rearrange(self.kv(ctx), "b l (two h e) -> two b h l e", two=2, h=self.heads)
        mask = None
        if key_padding is not None:
            mask = ~key_padding[:, None, None, :]
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal and mask is None)
        return self.out(rearrange(y, "b h n e -> b n (h e)"))

    def attend(self, x: torch.Tensor, ctx: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """x (B, n, d) attending to ctx (B, l, d) under a bool (n, l) mask (True = may attend)."""
        q = rearrange(self.q(x), "b n (h e) -> b h n e", h=self.heads)
        k, v = rearrange(self.kv(ctx), "b l (two h e) -> two b h l e", two=2, h=self.heads)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.out(rearrange(y, "b h n e -> b n (h e)"))


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """x (b, f, n, d); shift/scale (b, f, d)."""
    return x * (1 + scale[:, :, None]) + shift[:, :, None]


class VideoDiTBlock(nn.Module):
    def __init__(self, d: int, heads: int, mlp_ratio: float, cross_attention: bool) -> None:
        super().__init__()
        self.norm_s, self.attn_s = nn.LayerNorm(d, elementwise_affine=False), Attention(d, heads)
        self.norm_t, self.attn_t = nn.LayerNorm(d, elementwise_affine=False), Attention(d, heads)
        self.cross = None
        if cross_attention:
            self.norm_c, self.cross = nn.LayerNorm(d), Attention(d, heads)
        self.norm_m = nn.LayerNorm(d, elementwise_affine=False)
        self.mlp = nn.Sequential(nn.Linear(d, int(d * mlp_ratio)), nn.GELU(approximate="tanh"),
                                 nn.Linear(int(d * mlp_ratio), d))
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 9 * d))
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor, context: torch.Tensor | None,
                context_padding: torch.Tensor | None, past: torch.Tensor | None = None,
                keep: list | None = None) -> torch.Tensor:
        """x (b, f, n, d); c (b, f, d); context (b, f, l, d) or None; context_padding bool (b, f, l) or None.

        ``past`` (b, p, n, d): the temporal-attention inputs of p earlier frames, computed before (``keep``);
        ``x`` is then the frames after them, which attend to those p frames as well as to themselves. ``keep``: a
        list to append this call's temporal-attention inputs to, for a later call's ``past``."""
        b, f, n, d = x.shape
        sh_s, sc_s, g_s, sh_t, sc_t, g_t, sh_m, sc_m, g_m = self.ada(c).chunk(9, dim=-1)
        h = modulate(self.norm_s(x), sh_s, sc_s).reshape(b * f, n, d)
        x = x + g_s[:, :, None] * self.attn_s(h).reshape(b, f, n, d)
        ht = modulate(self.norm_t(x), sh_t, sc_t)
        if keep is not None:
            keep.append(ht)
        q = rearrange(ht, "b f n d -> (b n) f d")
        if past is None:
            h = self.attn_t(q, causal=True)
        else:  # frames after ``past`` see all of it; among themselves, still causally
            seq = rearrange(torch.cat([past, ht], dim=1), "b f n d -> (b n) f d")
            p = past.shape[1]
            mask = torch.ones(f, p + f, dtype=torch.bool, device=x.device).tril(p)
            h = self.attn_t.attend(q, seq, mask)
        x = x + g_t[:, :, None] * rearrange(h, "(b n) f d -> b f n d", b=b)
        if self.cross is not None and context is not None:
            pad = None if context_padding is None else context_padding.reshape(b * f, -1)
            h = self.cross(self.norm_c(x).reshape(b * f, n, d), context.reshape(b * f, -1, d), key_padding=pad)
            x = x + h.reshape(b, f, n, d)
        return x + g_m[:, :, None] * self.mlp(modulate(self.norm_m(x), sh_m, sc_m))


class LatentVideoDiT(nn.Module):
    """Latents (b, f, V, c, h, w) + per-frame conditioning (b, f, d) [+ context (b, f, l, d)] -> the objective's
    prediction for every frame, (b, f, V, c, h, w)."""

    def __init__(self, latent_shape: tuple[int, int, int], views: int, frames: int, patch: int, d: int, layers: int,
                 heads: int, mlp_ratio: float = 4.0, cross_attention: bool = False, canvas: bool = False) -> None:
        super().__init__()
        c, h, w = latent_shape
        if h % patch or w % patch:
            raise ValueError(f"patch {patch}: expected a divisor of the latent grid {h}x{w}")
        if d % heads:
            raise ValueError(f"d_model {d}: expected a multiple of heads {heads}")
        self.latent_shape, self.views, self.patch, self.canvas = (c, h, w), views, patch, canvas
        self.frames = frames
        self.checkpoint_blocks = False  # activation checkpointing in training (LatentVideoConfig)
        self.tokens = views * (h // patch) * (w // patch)
        self.embed = nn.Linear(c * patch * patch, d)
        if canvas:  # Ctrl-World: the views are one wide image, so a token's position is its place on that image
            self.register_buffer("canvas_pos", canvas_positions(h // patch, views * (w // patch), d), persistent=False)
            self.pos = None
        else:  # one learned position per token of the frame (each view's tokens their own)
            self.pos = nn.Parameter(torch.randn(self.tokens, d) * 0.02)
        self.time_pos = nn.Parameter(torch.randn(frames, d) * 0.02)
        self.blocks = nn.ModuleList(VideoDiTBlock(d, heads, mlp_ratio, cross_attention) for _ in range(layers))
        self.final_norm = nn.LayerNorm(d, elementwise_affine=False)
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        self.head = nn.Linear(d, c * patch * patch)
        for m in (self.final_ada[1], self.head):
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def patchify(self, z: torch.Tensor) -> torch.Tensor:
        p = self.patch
        if self.canvas:  # Ctrl-World: the views side by side as one wide image
            return rearrange(z, "b f v c (h p) (w q) -> b f (h v w) (c p q)", p=p, q=p)
        return rearrange(z, "b f v c (h p) (w q) -> b f (v h w) (c p q)", p=p, q=p)

    def unpatchify(self, x: torch.Tensor) -> torch.Tensor:
        c, h, w = self.latent_shape
        p = self.patch
        pattern = "b f (h v w) (c p q) -> b f v c (h p) (w q)" if self.canvas else \
            "b f (v h w) (c p q) -> b f v c (h p) (w q)"
        return rearrange(x, pattern, v=self.views, h=h // p, w=w // p, c=c, p=p, q=p)

    def forward(self, z: torch.Tensor, cond: torch.Tensor, context: torch.Tensor | None = None,
                context_padding: torch.Tensor | None = None, past: list[torch.Tensor] | None = None,
                keep: list[torch.Tensor] | None = None) -> torch.Tensor | None:
        """The prediction for every frame of ``z``.

        Temporal attention is causal, so earlier frames never depend on later ones: a sampler that denoises only
        the last frame computes the frames before it once (``keep``: a list that receives each block's
        temporal-attention inputs; nothing is predicted then, None is returned) and passes them as ``past`` to
        every denoising call of the frames after them, which then cost one frame's pass, not the whole window's.
        Up to floating-point rounding the outputs are those of one call over all frames."""
        p = 0 if past is None else past[0].shape[1]
        f = z.shape[1]
        if p + f > self.frames:
            raise ValueError(f"{p + f} frames: this model was built for at most {self.frames}")
        pos = self.canvas_pos if self.pos is None else self.pos
        x = self.embed(self.patchify(z)) + pos + self.time_pos[p:p + f, None]
        recompute = self.checkpoint_blocks and self.training and torch.is_grad_enabled() and past is None \
            and keep is None
        for i, block in enumerate(self.blocks):
            if recompute:  # keep only the block's inputs; its activations are recomputed in the backward pass
                x = torch.utils.checkpoint.checkpoint(block, x, cond, context, context_padding, use_reentrant=False)
            else:
                x = block(x, cond, context, context_padding, past=None if past is None else past[i], keep=keep)
        if keep is not None:
            return None
        shift, scale = self.final_ada(cond).chunk(2, dim=-1)
        return self.unpatchify(self.head(modulate(self.final_norm(x), shift, scale)))
