"""Masked discrete diffusion (Sec. 3.3, Eq. 1): the training objective and iterative parallel decoding.

Training (Eq. 1): the context c_t stays clean; a level λ ~ U(0, 1) sets the mask rate ``m(λ) = λ`` (the linear
schedule of LLaDA/MMaDA, which dWorldEval starts from; clamped below at ``min_rate`` so 1/m stays finite) and
each target token (future views and progress) is replaced by ``[MASK]`` with probability m(λ)::

    L = E[ -1/m(λ) · Σ_{j ∈ Ω_λ} w_j log p_θ(y_j | c_t, ỹ) ] / |y|,   w = 2 progress, 1 visual (App. A)

Inference: MaskGIT-style confidence-based decoding — all target tokens start masked; each of S steps predicts
every masked position, keeps the most confident predictions and re-masks the rest so that
``N·cos(π/2 · s/S)`` stay masked after step s (a cosine schedule, as MaskGIT/MMaDA); the progress token is
decoded jointly with the views. Notation: b - batch, t - target positions, c - classes.

Opt-in levers (``DWorldEvalConfig``; each default is the paper's recipe and leaves the random stream as it
was): ``full_mask_share`` (windows trained at m = 1), ``changed_cell_weight`` (loss weight of the cells that
change), ``action_dropout`` (windows with [PAD] actions: the unconditional model) and ``guidance_scale``
(classifier-free guidance on the actions while decoding: ``l_uncond + s·(l_cond − l_uncond)``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from adapters.dworldeval.sequence import MASK, PAD, unchanged_targets


def mask_rate(lam: torch.Tensor, min_rate: float) -> torch.Tensor:
    """m(λ) = λ, clamped to [min_rate, 1]."""
    return lam.clamp(min=min_rate, max=1.0)


def corrupt(tokens: torch.Tensor, target_start: int, min_rate: float, generator: torch.Generator | None = None,
            full_mask_share: float = 0.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The forward process q_λ: mask target tokens of ``tokens`` int64 (b, n).

    Returns (noisy tokens (b, n), masked bool (b, t), m(λ) float (b,)); at least one target token per sample is
    masked (an all-visible target carries no loss). A share ``full_mask_share`` of the samples has its whole
    target masked, with m = 1 (what decoding starts from).
    """
    b, n = tokens.shape
    t = n - target_start
    # drawn on the CPU (where the seeded generator lives), then moved to the model's device
    lam = torch.rand(b, generator=generator)
    m = mask_rate(lam, min_rate)
    masked = torch.rand(b, t, generator=generator) < m[:, None]
    if full_mask_share > 0:  # drawn only when on, so the paper's recipe keeps its random stream
        full = torch.rand(b, generator=generator) < full_mask_share
        m = torch.where(full, torch.ones_like(m), m)
        masked[full] = True
    none = ~masked.any(dim=1)
    if none.any():
        pick = torch.randint(0, t, (int(none.sum()),), generator=generator)
        masked[none.nonzero()[:, 0], pick] = True
    masked, m = masked.to(tokens.device), m.to(tokens.device)
    noisy = tokens.clone()
    noisy[:, target_start:][masked] = MASK
    return noisy, masked, m


def drop_actions(tokens: torch.Tensor, layout, share: float,
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """``tokens`` int64 (b, n) with the action segment of a share ``share`` of the samples set to [PAD] (which
    attention ignores): the unconditional model of classifier-free guidance. Δ and everything else stay."""
    if share <= 0:  # nothing drawn, so the paper's recipe keeps its random stream
        return tokens
    drop = (torch.rand(tokens.shape[0], generator=generator) < share).to(tokens.device)
    out = tokens.clone()
    out[drop, layout.action_start: layout.target_start] = PAD
    return out


def changed_cell_weights(tokens: torch.Tensor, layout, vocab, weight: float) -> torch.Tensor:
    """Loss weight float (b, t-1) of every visual target cell of the clean ``tokens`` int64 (b, n): ``weight``
    where the target says something changes (``unchanged_targets``), 1 elsewhere, divided by
    the batch's mean over every visual target cell (masked or not).

    Why that normaliser: the mean visual weight stays 1, so the loss keeps the scale of the paper's uniform
    weights (and w_visual / w_progress their balance); taking every cell rather than the masked ones keeps it
    independent of the mask draw."""
    w = torch.where(unchanged_targets(tokens, layout, vocab), 1.0, float(weight))
    return w / w.mean()


def mdd_loss(model, tokens: torch.Tensor, w_visual: float, w_progress: float, min_rate: float,
             generator: torch.Generator | None = None, full_mask_share: float = 0.0,
             changed_cell_weight: float = 1.0) -> tuple[torch.Tensor, dict]:
    """Eq. 1 on a batch of clean sequences ``tokens`` int64 (b, n); returns (loss, stats).

    ``full_mask_share``: share of samples with the whole target masked (``corrupt``); ``changed_cell_weight``:
    weight of the visual cells that change (``changed_cell_weights``; 1, the paper's uniform weight, skips it).
    """
    layout, vocab = model.layout, model.vocab
    noisy, masked, m = corrupt(tokens, layout.target_start, min_rate, generator, full_mask_share)
    vis_logits, prog_logits = model(noisy)
    target = tokens[:, layout.target_start:]
    vis_y = target[:, :-1] - vocab.target0
    prog_y = target[:, -1] - vocab.progress0
    vis_ce = F.cross_entropy(vis_logits.transpose(1, 2), vis_y, reduction="none")  # (b, t-1)
    if changed_cell_weight != 1.0:
        vis_ce = vis_ce * changed_cell_weights(tokens, layout, vocab, changed_cell_weight)
    prog_ce = F.cross_entropy(prog_logits, prog_y, reduction="none")  # (b,)
    ce = torch.cat([w_visual * vis_ce, w_progress * prog_ce[:, None]], dim=1) * masked
    loss = (ce.sum(dim=1) / m).mean() / target.shape[1]
    with torch.no_grad():
        vis_acc = ((vis_logits.argmax(-1) == vis_y) & masked[:, :-1]).sum() / masked[:, :-1].sum().clamp(min=1)
        prog_mask = masked[:, -1]
        prog_acc = ((prog_logits.argmax(-1) == prog_y) & prog_mask).sum() / prog_mask.sum().clamp(min=1)
    # tensors on the model's device: the caller reads them (``stat_floats``) when it logs, so that the step itself
    # never waits on the device (and runs on ``meta`` in the tests that catch a tensor left on the host)
    return loss, {"loss": loss.detach(), "visual_acc": vis_acc, "progress_acc": prog_acc,
                  "mask_rate": masked.float().mean()}


def stat_floats(stats: dict) -> dict[str, float]:
    """``mdd_loss``'s stats as Python floats (one wait on the device)."""
    return {k: float(v) for k, v in stats.items()}


def masked_after_step(total: int, steps: int) -> list[int]:
    """How many target tokens stay masked after each decoding step: ``floor(N·cos(π/2 · s/S))``, s = 1..S.

    Strictly non-increasing, 0 after the last step, and every step unmasks at least one token.
    """
    out, prev = [], total
    for s in range(1, steps + 1):
        k = int(math.floor(total * math.cos(math.pi / 2 * s / steps)))
        k = min(k, prev - 1) if prev > 0 else 0
        out.append(max(k, 0))
        prev = out[-1]
    out[-1] = 0
    return out


def guided_logits(model, tokens: torch.Tensor, guidance_scale: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """(visual logits (b, t-1, c), progress logits (b, 11)) of ``tokens`` int64 (b, n) under classifier-free
    guidance on the actions: ``l_uncond + s·(l_cond − l_uncond)``, the unconditional logits from the same
    sequences with the action segment [PAD], both in one forward over the concatenated batch. ``s`` = 1 is
    the plain conditional forward (no second half computed)."""
    if guidance_scale == 1.0:
        return model(tokens)
    layout, b = model.layout, tokens.shape[0]
    uncond = tokens.clone()
    uncond[:, layout.action_start: layout.target_start] = PAD
    vis, prog = model(torch.cat([tokens, uncond]))
    s = float(guidance_scale)
    return vis[b:] + s * (vis[:b] - vis[b:]), prog[b:] + s * (prog[:b] - prog[b:])


@torch.inference_mode()
def decode(model, tokens: torch.Tensor, steps: int, temperature: float = 0.0,
           generator: torch.Generator | None = None,
           guidance_scale: float = 1.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Iterative parallel decoding of the target segment of ``tokens`` int64 (b, n) (target = ``[MASK]``).

    Returns (future-view tokens int64 (b, t-1): image codes or change tokens, progress class int64 (b,), progress probabilities float (b, 11)).
    ``temperature`` 0 picks the most likely token at each position; > 0 samples from the tempered softmax with
    ``generator``, which must draw on the model's device (``harness.compute.device_generator``).
    ``guidance_scale`` != 1 decodes from the guided logits (``guided_logits``; twice the batch per forward).
    The results are on the host (``decode_on_device`` keeps them on the model's device).
    """
    vis, prog, probs = decode_on_device(model, tokens, steps, temperature, generator, guidance_scale)
    return vis.cpu(), prog.cpu(), probs.cpu()


@torch.inference_mode()
def decode_on_device(model, tokens: torch.Tensor, steps: int, temperature: float = 0.0,
                     generator: torch.Generator | None = None,
                     guidance_scale: float = 1.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``decode`` with its results left on the model's device: no step waits on the host."""
    layout, vocab = model.layout, model.vocab
    device = next(model.parameters()).device
    x = tokens.to(device).clone()
    ts = layout.target_start
    t = layout.target_len
    b = x.shape[0]
    masked = torch.ones(b, t, dtype=torch.bool, device=device)
    schedule = masked_after_step(t, steps)
    prog_probs = None
    for keep_masked in schedule:
        vis_logits, prog_logits = guided_logits(model, x, guidance_scale)
        logits_v = vis_logits.float()
        probs_v = torch.softmax(logits_v / max(temperature, 1e-6), -1) if temperature > 0 else torch.softmax(logits_v, -1)
        probs_p = torch.softmax(prog_logits.float() / max(temperature, 1e-6), -1) if temperature > 0 \
            else torch.softmax(prog_logits.float(), -1)
        prog_probs = torch.softmax(prog_logits.float(), -1)
        if temperature > 0:  # sampled where the model is, with the session's seeded generator
            pick_v = torch.multinomial(probs_v.reshape(-1, probs_v.shape[-1]), 1, generator=generator).reshape(b, -1)
            pick_p = torch.multinomial(probs_p, 1, generator=generator)[:, 0]
        else:
            pick_v, pick_p = probs_v.argmax(-1), probs_p.argmax(-1)
        conf = torch.cat([probs_v.gather(-1, pick_v[..., None])[..., 0], probs_p.gather(-1, pick_p[:, None])], 1)
        ids = torch.cat([pick_v + vocab.target0, (pick_p + vocab.progress0)[:, None]], 1)
        # positions already decoded keep their token; among the masked ones, the least confident stay masked
        conf = torch.where(masked, conf, torch.full_like(conf, float("inf")))
        order = conf.argsort(dim=1)  # ascending: least confident first
        still = torch.zeros_like(masked)
        if keep_masked:
            still.scatter_(1, order[:, :keep_masked], True)
        newly = masked & ~still
        # by where, not boolean indexing: no data-dependent shapes, so no step waits on the device
        x[:, ts:] = torch.where(still, MASK, torch.where(newly, ids, x[:, ts:]))
        masked = still
    target = x[:, ts:]
    return target[:, :-1] - vocab.target0, target[:, -1] - vocab.progress0, prog_probs
