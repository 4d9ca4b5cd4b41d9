"""A baseline at a profile's shapes without a dataset: a small vocabulary and unit action statistics in place of
a dataset's, the weights untrained, on any device (built under ``torch.device("meta")`` there, so no weights are
drawn). The meta-device tests and ``harness plan`` use it; nothing here trains or scores a model."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from harness.config import Profile

TOY_VOCABULARY = ["close", "drawer", "open", "the"]
TOY_INSTRUCTION = "open the drawer"
TOY_POSE_DIM = 4


def vae_at(cfg, device: str = "meta"):
    """The shared VAE of a baseline config's ``vae_config()`` on ``device``."""
    from adapters.latent_diffusion.vae import ConvVAE

    if torch.device(device).type == "meta":
        with torch.device("meta"):
            return ConvVAE(cfg)
    return ConvVAE(cfg).to(device)


def model_at(name: str, profile: Profile, device: str = "meta", action_dim: int = 4, **changes):
    """Baseline ``name`` (a registered latent video adapter) at ``profile``'s shapes (its ``[models.<name>]`` table
    with ``changes``, its data's views and resolution) on ``device``."""
    from adapters.latent_diffusion.model import LatentVideoModel
    from harness.models import ADAPTERS

    from adapters.latent_diffusion.model import PoseModel

    cfg = dataclasses.replace(profile.model_config(name), **changes)
    design = ADAPTERS.get(name).design
    # a pose-conditioned design: a toy pose (hand xyz and gripper) that each action step moves by itself
    pose = PoseModel(range(TOY_POSE_DIM), np.zeros(TOY_POSE_DIM), np.ones(TOY_POSE_DIM),
                     np.vstack([np.eye(action_dim, TOY_POSE_DIM), np.zeros((2, TOY_POSE_DIM))])) if design.pose else None

    def build():
        return LatentVideoModel(name, cfg, design, profile.data.views, profile.data.resolution,
                                vae_at(cfg.vae_config(), device), TOY_VOCABULARY, np.zeros(action_dim),
                                np.ones(action_dim), pose)

    if torch.device(device).type == "meta":
        with torch.device("meta"):
            model = build()
    else:
        model = build()
    if cfg.predict == "change":
        model.change_scale = 1.0  # what training measures
    return model.to(device)


def window_at(model, b: int = 2) -> dict:
    """A batch of ``b`` training windows, as ``train.window_batch`` gives them, drawn on the host and sent to the
    model's device (the inputs the harness would send over)."""
    cfg = model.cfg
    f, k = cfg.frames, cfg.chunk_max
    g = torch.Generator().manual_seed(7)  # not the steps' seed: latents equal to the noise make a zero loss
    steps_mask = torch.ones(b, k, dtype=torch.bool)
    steps_mask[0, cfg.chunk_min:] = False  # a short chunk beside a full one
    has = torch.ones(b, f, dtype=torch.bool)
    if not model.design.diffusion_forcing:  # only the target is conditioned on its chunk
        has[:, :-1] = False
    batch = {"z": torch.randn((b, f, len(model.views), *model.latent_shape), generator=g),
             "actions": torch.randn((b, f, k, model.action_dim), generator=g), "steps_mask": steps_mask,
             "has_action": has, "text": torch.from_numpy(np.stack([model.encode_text(TOY_INSTRUCTION)] * b))}
    if model.pose_model is not None:
        batch["pose"] = torch.randn((b, f, model.pose_model.dim), generator=g)
    return {key: v.to(model.device) for key, v in batch.items()}
