"""dWorldEval's stages in ``harness plan``: the image tokenizer (and the change tokenizer), the transformer, each
built at the profile's shapes on the meta device and stepped once there (``harness/plan.py``)."""

from __future__ import annotations

import torch

from harness.plan import ADAMW_BYTES_PER_PARAM, GB, PlanData, StagePlan, saved_activation_bytes


def plan_stages(profile, data: PlanData) -> list[StagePlan]:
    from adapters.dworldeval.shapes import batch_at, model_at
    from adapters.dworldeval.train import training_step

    model, cfg, d = model_at(profile, "meta")
    res, cache = d.resolution, data.frame_cache_bytes / GB
    out = []
    tok = model.image
    x = torch.zeros(cfg.tokenizer_batch_size, 3, res, res, device="meta")
    act = saved_activation_bytes(lambda: tok(x)[1]["total"].backward(), list(tok.parameters()))
    n = sum(p.numel() for p in tok.parameters())
    out.append(StagePlan("dworldeval: image tokenizer", n, n * ADAMW_BYTES_PER_PARAM / GB, cfg.tokenizer_batch_size,
                         act / GB, cache, cfg.tokenizer_seconds, "frame cache"))
    if model.change is not None:
        n = sum(p.numel() for p in model.change.parameters())
        out.append(StagePlan("dworldeval: change tokenizer", n, n * ADAMW_BYTES_PER_PARAM / GB,
                             cfg.tokenizer_batch_size, float("nan"), cache, cfg.change_tokenizer_seconds,
                             "activations not measured (its loss reads the coded cells on the host)"))
    tokens = batch_at(model, cfg, cfg.batch_size).to("meta")
    opt = torch.optim.AdamW(model.net.parameters())
    act = saved_activation_bytes(lambda: training_step(model.net, opt, tokens, cfg, torch.Generator().manual_seed(0)),
                                 list(model.net.parameters()))
    n = model.net.parameter_count()
    layout = model.layout
    token_cache = data.frames_per_view * (layout.views * layout.frame_tokens + layout.history_tokens) * 2  # int16
    out.append(StagePlan("dworldeval: transformer", n, n * ADAMW_BYTES_PER_PARAM / GB, cfg.batch_size, act / GB,
                         token_cache / GB, cfg.seconds,
                         f"sequence {layout.length} tokens; token cache (int16) on the host"))
    return out
