"""dWorldEval at the ``paper`` profile's shapes on PyTorch's ``meta`` device: one training step and one sampling
step of the transformer, and the image tokenizer's training step, with every tensor on the device.

A meta tensor has a shape and no data, so these run in seconds on the CPU whatever the size, and a tensor that a
code path creates on the host and then meets a device tensor fails here exactly as it would on a GPU ("Tensor on
device cpu is not on the expected device meta"); so does a step that waits on the device (``.item()``,
``float()``). ``pytest -k meta_device`` runs them alone. The same steps at the quick shapes run on the CPU with
the device given as an argument and must give finite numbers.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from harness.config import load_profile

ACTION_DIM = 4  # Meta-World's (x, y, z, gripper)


def _build(profile: str, device: str):
    from adapters.dworldeval.shapes import model_at

    return model_at(load_profile(profile), device, ACTION_DIM)


def _batch(model, cfg, b: int = 2):
    from adapters.dworldeval.shapes import batch_at

    return batch_at(model, cfg, b, ACTION_DIM)


def _steps(model, cfg, device: str, temperature: float):
    """One AdamW update and one two-step decode on ``device``; returns (stats, decoded tokens, progress)."""
    from adapters.dworldeval.diffusion import MASK, decode_on_device
    from adapters.dworldeval.train import training_step
    from harness.compute import device_generator

    tokens = _batch(model, cfg).to(device)
    opt = torch.optim.AdamW(model.net.parameters(), lr=1e-4)
    model.net.train()
    stats = training_step(model.net, opt, tokens, cfg, torch.Generator().manual_seed(0))
    model.net.eval()
    query = tokens.clone()
    query[:, model.layout.target_start:] = MASK
    vis, prog, probs = decode_on_device(model.net, query, steps=2, temperature=temperature,
                                        generator=device_generator(device, 0), guidance_scale=2.0)
    return stats, vis, prog, probs


@pytest.mark.parametrize("temperature", [0.0, 1.0])
def test_transformer_meta_device_trains_and_samples_at_paper_shapes(temperature):
    model, cfg, data = _build("paper", "meta")
    _check_meta_steps(model, cfg, temperature)


def test_transformer_meta_device_with_the_quick_recipes_levers():
    """The quick recipe's levers (change tokens, NULL bias, action broadcast, guidance) on meta too."""
    model, cfg, data = _build("quick", "meta")
    assert cfg.copy_bias and cfg.target_code == "change"
    _check_meta_steps(model, cfg, 0.0)


def _check_meta_steps(model, cfg, temperature):
    assert model.device.type == "meta" and model.image.quantizer.powers.device.type == "meta"
    stats, vis, prog, probs = _steps(model, cfg, "meta", temperature)
    assert all(v.device.type == "meta" for v in stats.values())
    assert vis.device.type == "meta"
    assert vis.shape == (2, model.layout.target_len - 1) and prog.shape == (2,) and probs.shape == (2, 11)
    assert model.layout.action_len == cfg.chunk_max * ACTION_DIM  # paper: "bound" slots, nothing truncated
    assert model.truncated_action_chunks == 0


def test_image_tokenizer_meta_device_training_step_at_paper_shapes():
    model, cfg, data = _build("paper", "meta")
    tok = model.image
    opt = torch.optim.AdamW(tok.parameters(), lr=1e-4)
    x = torch.rand(2, 3, data.resolution, data.resolution, device="meta") * 2 - 1
    recon, losses = tok(x)
    opt.zero_grad()
    losses["total"].backward()
    opt.step()
    assert recon.shape == x.shape and recon.device.type == "meta"
    h, w = tok.tokens_shape(data.resolution)
    codes = tok.quantizer.codes_to_indices(torch.randn(2, h, w, cfg.lfq_bits, device="meta"))
    assert codes.shape == (2, h, w) and codes.device.type == "meta"


def test_transformer_meta_device_steps_run_on_the_cpu_at_quick_shapes():
    """The same two steps at the quick shapes, on the CPU named as a device: real numbers, all finite."""
    from adapters.dworldeval.diffusion import stat_floats

    model, cfg, _ = _build("quick", "cpu")
    assert cfg.target_code == "change" and model.change is not None
    stats, vis, prog, probs = _steps(model, cfg, "cpu", temperature=1.0)
    floats = stat_floats(stats)
    assert all(np.isfinite(v) for v in floats.values()) and floats["loss"] > 0
    assert int(vis.min()) >= 0 and int(vis.max()) < model.vocab.target_size  # change codes and NULL
    assert torch.allclose(probs.sum(-1), torch.ones(2))
