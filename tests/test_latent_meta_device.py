"""The video-diffusion baselines (worldgym, ctrlworld, worldeval) on the device they are given: one training step
and one sampling step without the dataset, at the paper profile's shapes on PyTorch's ``meta`` device and at the
quick profile's shapes on the CPU (``pytest -k meta_device`` selects them all).

On ``meta`` a tensor holds a shape and no data, so a 200M-parameter model costs nothing, and a tensor that the
code creates on the CPU fails against the model's meta tensors the way it would fail against CUDA ones: these
tests are what keeps the paper profile's GPU runs from meeting a CPU tensor hours in. The models are built under
``torch.device("meta")`` (no weights drawn) and every step runs outside it, so nothing the code creates without a
device lands on meta by default. On the CPU the same steps must give finite numbers.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from adapters.latent_diffusion.shapes import TOY_INSTRUCTION as INSTRUCTION
from harness.compute import device_generator
from harness.config import load_profile
from harness.models import ADAPTERS
from harness.world_model import LoadContext, RolloutStart

BASELINES = ("worldgym", "ctrlworld", "worldeval")
ACTION_DIM = 4  # MetaWorld's
# (profile, device): the paper's shapes where only a GPU could run them, checked on meta; the quick profile's on
# the CPU, where they run for real
PLACES = [pytest.param("paper", "meta", id="paper-meta"), pytest.param("quick", "cpu", id="quick-cpu")]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # small models: threads cost more than they give
    yield
    torch.set_num_threads(before)


def _vae(cfg, device: str):
    from adapters.latent_diffusion.shapes import vae_at

    return vae_at(cfg, device)


def _model(name: str, profile: str, device: str, **changes):
    from adapters.latent_diffusion.shapes import model_at

    return model_at(name, load_profile(profile), device, ACTION_DIM, **changes)


def _window(model, b: int = 2) -> dict:
    from adapters.latent_diffusion.shapes import window_at

    return window_at(model, b)


def _on(t: torch.Tensor, device: str) -> bool:
    return t.device.type == torch.device(device).type


@pytest.mark.parametrize("profile, device", PLACES)
@pytest.mark.parametrize("name", BASELINES)
def test_denoiser_meta_device_training_step(name, profile, device):
    """One AdamW update of the denoiser (loss, backward, clipping, step; action dropout where the baseline trains
    with it) runs where the model is and hands back its stats as device tensors, without reading them."""
    from adapters.latent_diffusion.train import training_step

    model = _model(name, profile, device)
    cfg = model.cfg
    opt = torch.optim.AdamW(model.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, betas=(0.9, 0.99))
    head = model.net.dit.head.weight
    before = None if device == "meta" else head.detach().clone()
    model.net.train()
    stats = training_step(model, opt, _window(model), device_generator(device, 0), cfg.action_dropout)
    assert set(stats) == {"loss", "grad_norm"}
    for v in stats.values():
        assert v.shape == () and _on(v, device) and not v.requires_grad
    assert all(_on(p, device) for p in model.net.parameters())
    if device != "meta":
        assert np.isfinite(float(stats["loss"])) and np.isfinite(float(stats["grad_norm"]))
        assert not torch.equal(before, head.detach())  # the update reached the weights


@pytest.mark.parametrize("profile, device", PLACES)
@pytest.mark.parametrize("name", BASELINES)
def test_denoiser_meta_device_sampling_step(name, profile, device):
    """``sample_next`` (context re-noising, the cached context frames, guidance where the baseline has it) gives
    the target latents (b, V, c, h, w) on the model's device, drawing its noise there."""
    model = _model(name, profile, device)
    model.net.eval()
    batch, b = _window(model), 2
    z = model.sample_next(batch["z"][:, :-1], batch["has_action"][:, :-1], batch["actions"], batch["steps_mask"],
                          batch["text"], device_generator(device, 1), steps=2, pose=batch.get("pose"))
    assert z.shape == (b, len(model.views), *model.latent_shape) and _on(z, device)
    if device != "meta":
        assert torch.isfinite(z).all()


@pytest.mark.parametrize("profile, device", PLACES)
@pytest.mark.parametrize("name", BASELINES)
def test_session_meta_device_samples_where_the_model_is(name, profile, device):
    """An adapter session encodes o_0 onto the model's device, keeps its instruction and generator there and
    samples the next latents there (``next_latents``); on the CPU a whole step decodes valid frames too (a meta
    tensor has no data to bring back as frames)."""
    cls = ADAPTERS.get(name)
    model = _model(name, profile, device, sampling_steps=2)
    model.net.eval()
    prof = load_profile(profile)
    res, views, b, chunk = prof.data.resolution, prof.data.views, 2, prof.eval.chunk
    adapter = cls(model)
    adapter.start(RolloutStart(["a", "b"], {v: np.zeros((b, res, res, 3), np.uint8) for v in views},
                               [INSTRUCTION] * b, chunk, proprio=np.zeros((b, 4))))
    s = adapter._s
    assert _on(s["latents"][0], device) and _on(s["text"], device)
    assert s["gen"].device.type == ("cuda" if torch.device(device).type == "cuda" else "cpu")
    actions = np.random.default_rng(0).normal(size=(b, chunk, ACTION_DIM)).astype(np.float32)
    z = adapter.next_latents(actions)
    assert z.shape == (b, len(views), *model.latent_shape) and _on(z, device)
    if device != "meta":
        pred = adapter.step(actions)
        for v in views:
            assert pred.frames[v].shape == (b, res, res, 3) and pred.frames[v].dtype == np.uint8
        assert _on(s["latents"][chunk], device)


@pytest.mark.parametrize("profile, device", PLACES)
def test_vae_meta_device_encode_decode_and_training_step(profile, device):
    """The shared VAE at the profile's shapes: uint8 frames encode to latents on its device, latents decode to
    uint8 frames there, and one training update (with its reparametrisation noise drawn there) gives device
    losses."""
    from adapters.latent_diffusion.vae import to_float, vae_training_step

    prof = load_profile(profile)
    cfg = prof.model_config("worldeval").vae_config()
    vae = _vae(cfg, device)
    res, b = prof.data.resolution, 2
    frames = np.random.default_rng(0).integers(0, 256, (b, res, res, 3), dtype=np.uint8)
    vae.eval()
    z = vae.encode(frames)
    assert z.shape == (b, *vae.latent_shape(res)) and _on(z, device)
    out = vae.decode_tensor(z)
    assert out.shape == (b, res, res, 3) and out.dtype == torch.uint8 and _on(out, device)
    if device != "meta":
        assert np.array_equal(vae.decode(z), out.numpy())  # ``decode``: the same frames, on the host
    vae.train()
    opt = torch.optim.AdamW(vae.parameters(), lr=cfg.lr)
    losses = vae_training_step(vae, opt, to_float(frames, device), device_generator(device, 0))
    assert set(losses) == {"total", "recon", "kl"}
    assert all(v.shape == () and _on(v, device) for v in losses.values())
    if device != "meta":
        assert all(np.isfinite(float(v)) for v in losses.values())


@pytest.mark.parametrize("name", BASELINES)
def test_checkpoint_meta_device_load_puts_the_denoiser_and_the_vae_there(name, tmp_path):
    """``load`` with ``ctx.device``: a saved checkpoint (here the quick profile's shapes, untrained) comes back
    with every weight of the denoiser and of its VAE on that device, in eval mode."""
    from adapters.latent_diffusion.model import DENOISER, MODEL_JSON
    from adapters.latent_diffusion.shared_vae import VAE_DIR
    from harness.checkpoints import save_checkpoint, write_json

    model = _model(name, "quick", "cpu")
    write_json(tmp_path / MODEL_JSON, model.meta())
    save_checkpoint(tmp_path, DENOISER, model.net, None, {}, 0)
    model.vae.save(tmp_path / VAE_DIR)
    loaded = ADAPTERS.get(name).load(LoadContext(profile=load_profile("quick"), checkpoint_dir=tmp_path,
                                                 device="meta")).model
    assert loaded.device.type == "meta" and not loaded.net.training and not loaded.vae.training
    tensors = [*loaded.net.parameters(), *loaded.vae.parameters(), *loaded.vae.buffers()]
    assert all(t.device.type == "meta" for t in tensors)


def test_activation_checkpointing_meta_device_same_gradients_less_memory():
    """Recomputing each DiT block in the backward pass changes what is kept, not what is computed: the same loss
    and gradients on the CPU at the quick shapes; at the paper shapes on meta, far fewer saved activations."""
    from adapters.latent_diffusion.train import denoising_loss
    from harness.plan import saved_activation_bytes

    grads = []
    for checkpointing in (False, True):
        model = _model("ctrlworld", "quick", "cpu", activation_checkpointing=checkpointing)
        model.net.train()
        loss = denoising_loss(model, _window(model), device_generator("cpu", 0))
        loss.backward()
        grads.append((float(loss.detach()), [p.grad.clone() for p in model.net.parameters() if p.grad is not None]))
    assert grads[0][0] == pytest.approx(grads[1][0], rel=1e-6)
    for a, b in zip(grads[0][1], grads[1][1]):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    saved = []
    for checkpointing in (False, True):
        model = _model("worldgym", "paper", "meta", activation_checkpointing=checkpointing)
        model.net.train()
        batch = _window(model, 4)
        saved.append(saved_activation_bytes(lambda: denoising_loss(model, batch, device_generator("meta", 0)).backward(),
                                            list(model.net.parameters())))
    assert saved[1] < saved[0] / 4
