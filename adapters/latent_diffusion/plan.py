"""A baseline's stages in ``harness plan``: the shared VAE (one stage for the three) and its denoiser, built at
the profile's shapes on the meta device and stepped once there (``harness/plan.py``)."""

from __future__ import annotations

import numpy as np
import torch

from harness.plan import ADAMW_BYTES_PER_PARAM, GB, PlanData, StagePlan, saved_activation_bytes

VAE_STAGE = "baselines: shared VAE"


def plan_stages(name: str, profile, data: PlanData) -> list[StagePlan]:
    from adapters.latent_diffusion.shapes import model_at, vae_at, window_at
    from adapters.latent_diffusion.train import training_step
    from adapters.latent_diffusion.vae import vae_training_step

    cfg = profile.model_config(name)
    res, n_views = profile.data.resolution, len(profile.data.views)
    vcfg = cfg.vae_config()
    vae = vae_at(vcfg, "meta")
    x = torch.zeros(vcfg.batch_size, 3, res, res, device="meta")
    vopt = torch.optim.AdamW(vae.parameters())
    act = saved_activation_bytes(lambda: vae_training_step(vae, vopt, x), list(vae.parameters()))
    n = sum(p.numel() for p in vae.parameters())
    out = [StagePlan(VAE_STAGE, n, n * ADAMW_BYTES_PER_PARAM / GB, vcfg.batch_size, act / GB,
                     data.frame_cache_bytes / GB, vcfg.seconds, "frame cache; trained once for the three")]

    def activations(checkpointing: bool):
        m = model_at(name, profile, "meta", activation_checkpointing=checkpointing)
        batch = window_at(m, m.cfg.batch_size)
        mopt = torch.optim.AdamW(m.net.parameters())
        m.net.train()
        return m, saved_activation_bytes(lambda: training_step(m, mopt, batch, torch.Generator().manual_seed(0),
                                                               m.cfg.action_dropout), list(m.net.parameters()))

    m, full = activations(False)
    act, how = full, "all activations kept"
    if cfg.activation_checkpointing:  # the block inputs kept, and one block's activations while it is recomputed
        act = activations(True)[1] + full / cfg.layers
        how = "activation checkpointing: block inputs + one block recomputed"
    n = sum(p.numel() for p in m.net.parameters())
    latent_cache = data.frames_per_view * n_views * int(np.prod(m.latent_shape)) * 2  # float16
    out.append(StagePlan(f"{name}: denoiser", n, n * ADAMW_BYTES_PER_PARAM / GB, cfg.batch_size, act / GB,
                         latent_cache / GB, cfg.seconds,
                         f"{cfg.frames} frames a window; {how} (without: {full / GB:.0f} GB); "
                         f"precision {cfg.precision}; latent cache (fp16)"))
    return out
