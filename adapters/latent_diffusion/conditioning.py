"""How actions (and the instruction) reach the shared transformer: the three routes of ``Design.action_route``.

Every route returns ``(cond, context, context_padding)`` for ``LatentVideoDiT.forward``: ``cond`` (b, f, d) drives
each frame's AdaLN, ``context`` (b, f, l, d) is what each frame's tokens cross-attend to (None: no
cross-attention). With a robot pose (``pose_dim`` > 0, Ctrl-World), every frame's context starts with a token of
that frame's pose, history frames included, whatever its chunk. A frame "has an action" when the chunk that led into it is known (the target always; a
history frame in WorldGym's window when it is not before the episode's start); a dropped or unknown chunk is
the learned null embedding, which is also the unconditional model of classifier-free guidance.

Einstein notation: b batch, f frames, k steps of a chunk (padded to chunk_max), a action dims, l context tokens,
p pose dims.
"""

from __future__ import annotations

import torch
from torch import nn

from adapters.latent_diffusion.dit import timestep_embedding


class Conditioner(nn.Module):
    def __init__(self, route: str, d: int, action_dim: int, chunk_max: int, vocab_size: int, text_len: int,
                 language: bool, pose_dim: int = 0) -> None:
        super().__init__()
        self.route, self.d, self.chunk_max, self.language = route, d, chunk_max, language
        self.pose_dim = pose_dim
        if pose_dim and route != "cross-per-frame":
            raise ValueError(f"a pose token per frame needs the cross-per-frame route, not {route!r}")
        if pose_dim:  # Ctrl-World: each frame's pose embedded as one more context token of that frame
            self.pose_mlp = nn.Sequential(nn.Linear(pose_dim, d), nn.SiLU(), nn.Linear(d, d))
        self.level_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        if route == "adaln":  # WorldGym: embed(action chunk) added to the noise-level embedding
            self.action_mlp = nn.Sequential(nn.Linear(chunk_max * action_dim + chunk_max, d), nn.SiLU(), nn.Linear(d, d))
            self.null_action = nn.Parameter(torch.zeros(d))
        else:  # per-step action embeddings (Ctrl-World's tokens, WorldEval's pooled latent action)
            self.step_mlp = nn.Sequential(nn.Linear(action_dim, d), nn.SiLU(), nn.Linear(d, d))
            self.step_pos = nn.Parameter(torch.randn(chunk_max, d) * 0.02)
            self.null_action = nn.Parameter(torch.randn(d) * 0.02)
        if route == "cross-pooled":
            self.pool_proj = nn.Linear(d, d)
        if language and route != "adaln":
            self.words = nn.Embedding(vocab_size, d, padding_idx=0)
            # small, as the action embeddings: at nn.Embedding's N(0, 1) the word tokens' keys dwarf the action
            # tokens' and the cross-attention never looks at the actions (measured: no action gap after 1500
            # updates)
            nn.init.normal_(self.words.weight, std=0.02)
            with torch.no_grad():
                self.words.weight[0].zero_()
            self.word_pos = nn.Parameter(torch.randn(text_len, d) * 0.02)
        if route != "adaln":  # one scale for every context token, whatever produced it
            self.context_norm = nn.LayerNorm(d)

    def forward(self, net_level: torch.Tensor, actions: torch.Tensor, steps_mask: torch.Tensor,
                has_action: torch.Tensor, text: torch.Tensor | None, pose: torch.Tensor | None = None):
        """``net_level`` (b, f); ``actions`` float (b, f, k, a) normalised, zero-padded; ``steps_mask`` bool (b, k)
        (True: a step of the chunk, Δ ≤ chunk_max); ``has_action`` bool (b, f); ``text`` int64 (b, l) or None;
        ``pose`` float (b, f, p) normalised, each frame's robot pose (required when ``pose_dim``)."""
        b, f = net_level.shape
        cond = self.level_mlp(timestep_embedding(net_level, self.d))
        if self.route == "adaln":
            m = steps_mask[:, None, :, None].expand(b, f, -1, 1).to(actions.dtype)
            a = self.action_mlp(torch.cat([(actions * m).flatten(2), m.flatten(2)], dim=-1))
            cond = cond + torch.where(has_action[..., None], a, self.null_action)
            return cond, None, None
        step = self.step_mlp(actions) + self.step_pos[: actions.shape[2]]  # (b, f, k, d)
        text_tok, text_pad = None, None
        if self.language and text is not None:
            text_tok = self.words(text) + self.word_pos[: text.shape[1]]  # (b, l, d)
            text_pad = text == 0
        if self.route == "cross-per-frame":  # Ctrl-World: [its pose | its chunk's steps | instruction] per frame
            step = torch.where(has_action[..., None, None], step, self.null_action)
            pad = (~steps_mask)[:, None, :].expand(b, f, -1)
            if self.pose_dim:
                if pose is None or pose.shape != (b, f, self.pose_dim):
                    raise ValueError(f"pose: expected float (b={b}, f={f}, {self.pose_dim}), got "
                                     f"{None if pose is None else tuple(pose.shape)}")
                step = torch.cat([self.pose_mlp(pose.to(step.dtype))[:, :, None], step], dim=2)
                pad = torch.cat([torch.zeros(b, f, 1, dtype=torch.bool, device=pad.device), pad], dim=2)
            if text_tok is None:
                return cond, self.context_norm(step), pad
            ctx = torch.cat([step, text_tok[:, None].expand(b, f, -1, -1)], dim=2)
            return cond, self.context_norm(ctx), torch.cat([pad, text_pad[:, None].expand(b, f, -1)], dim=2)
        # WorldEval: the target's chunk, mean-pooled over its steps, projected and added to every instruction
        # token; all frames attend to that one context
        target = step[:, -1]  # (b, k, d): the chunk into the target frame
        m = steps_mask[..., None].to(target.dtype)
        pooled = (target * m).sum(1) / m.sum(1).clamp_min(1.0)
        pooled = torch.where(has_action[:, -1, None], pooled, self.null_action)
        lat = self.pool_proj(pooled)[:, None]  # (b, 1, d)
        if text_tok is None:
            ctx, pad = lat, torch.zeros(b, 1, dtype=torch.bool, device=lat.device)
        else:
            # a pooled-action token as well, so the action still reaches frames whose instruction is padding
            ctx = torch.cat([lat, text_tok + lat], dim=1)
            pad = torch.cat([torch.zeros(b, 1, dtype=torch.bool, device=lat.device), text_pad], dim=1)
        return cond, self.context_norm(ctx)[:, None].expand(b, f, -1, -1), pad[:, None].expand(b, f, -1)
