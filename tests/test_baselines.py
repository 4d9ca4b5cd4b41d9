"""The video-diffusion baselines (worldgym, ctrlworld, worldeval) on the shared latent backbone: samplers, the
contract, reload determinism, memorisation of a tiny dataset, the shared VAE and refusals by name."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from harness.data.reader import DatasetReader
from harness.errors import CheckpointError, ConfigError
from harness.models import ADAPTERS
from harness.rollout import imagine
from harness.suites.base import RolloutRequest, ground_truth_chunks
from harness.world_model import LoadContext

BASELINES = ("worldgym", "ctrlworld", "worldeval")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny models: threads cost more than they give
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, suite_dataset, smoke_profile):
    """Each baseline trained briefly on the smoke suite dataset (the VAE once, shared): name -> (ctx, summary)."""
    reader = DatasetReader(suite_dataset)
    out = {}
    for name in BASELINES:
        ctx = LoadContext(profile=smoke_profile, dataset_dir=suite_dataset, recipe_hash=reader.recipe_hash,
                          resolution=reader.resolution, views=reader.views,
                          checkpoint_dir=tmp_path_factory.mktemp(f"{name}_ckpt"))
        out[name] = (ctx, ADAPTERS.get(name).train(ctx, show_progress=False))
    return out


# ---- objectives --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("objective", ["v-prediction", "edm", "flow-matching"])
def test_each_sampler_reaches_the_data_under_a_perfect_denoiser(objective):
    """Given the exact prediction for a known x0 at every level, the sampler's last step lands on x0: the
    corruption, the training target and the sampler update agree."""
    from adapters.latent_diffusion.objectives import make_objective

    obj = make_objective(objective)
    gen = torch.Generator().manual_seed(0)
    x0 = torch.randn(2, 1, 3, 4, 4, generator=gen)
    x = obj.start(x0.shape, gen)
    levels = obj.levels(8)
    for lv, nxt in zip(levels[:-1], levels[1:]):
        level = torch.full((2, 1), lv)
        # the noise that explains x at this level, then the target the network is trained to give for it
        noise = (x - obj.corrupt(x0, torch.zeros_like(x0), level)) / (
            obj.corrupt(torch.zeros_like(x0), torch.ones_like(x0), level))
        x = obj.step(x, obj.target(x0, noise, level), lv, nxt)
    assert torch.allclose(x, x0, atol=1e-3), (x - x0).abs().max()


def test_an_unknown_objective_or_route_is_named():
    from adapters.latent_diffusion.config import Design
    from adapters.latent_diffusion.objectives import make_objective

    with pytest.raises(ValueError, match="objective 'ddpm'"):
        make_objective("ddpm")
    with pytest.raises(ValueError, match="action_route 'film'"):
        Design(objective="edm", action_route="film")


def test_config_refuses_bad_values_by_name():
    cls = ADAPTERS.get("ctrlworld").config_class
    with pytest.raises(ConfigError, match="history_offsets"):
        cls(history_offsets=(2, 2))
    with pytest.raises(ConfigError, match="guidance_scale"):
        cls(action_dropout=0.0, guidance_scale=2.0)
    with pytest.raises(ConfigError, match="chunk_min/chunk_max"):
        cls(chunk_min=5, chunk_max=4)


# ---- training, the contract, reloading ---------------------------------------------------------------------
def test_training_shares_one_vae_and_writes_a_complete_checkpoint(trained):
    summaries = {n: s for n, (_, s) in trained.items()}
    vae_files = {n: (ctx.checkpoint_dir / "vae" / "vae.safetensors").read_bytes() for n, (ctx, _) in trained.items()}
    assert len(set(vae_files.values())) == 1  # one VAE for the three
    for name, s in summaries.items():
        ctx = trained[name][0]
        assert s["denoiser_steps"] == 30 and s["parameters"]["denoiser"] > 0
        assert np.isfinite(s["final_train_loss"]) and np.isfinite(s["diagnostic"]["action_gap"])
        meta = json.loads((ctx.checkpoint_dir / "model.json").read_text())
        assert meta["design"] == dataclasses.asdict(ADAPTERS.get(name).design)
        assert not list(ctx.checkpoint_dir.glob("*.pt")) and not list(ctx.checkpoint_dir.glob("*.pkl"))
        # the checkpoint's VAE copy is the VAE alone (the latent cache and optimizer state stay shared)
        assert sorted(f.name for f in (ctx.checkpoint_dir / "vae").iterdir()) == \
            ["vae.json", "vae.safetensors", "vae_summary.json"]


def _requests(reader, n=2, chunk=4, k=3):
    refs = sorted(reader.episodes(split="test"), key=lambda r: r.episode_id)[:n]
    return [RolloutRequest(key=f"t/{r.episode_id}", ref=r,
                           chunks=ground_truth_chunks(reader.load_episode(r, views=()), chunk)[:k]) for r in refs]


@pytest.mark.parametrize("name", BASELINES)
def test_contract_and_reload_give_identical_rollouts(name, trained, suite_dataset):
    """Valid batched outputs for every view, one per chunk, no progress; the memory variant where the model has
    memory; two loads of one checkpoint imagine the same frames for a fixed seed."""
    ctx, _ = trained[name]
    reader = DatasetReader(suite_dataset)
    cls = ADAPTERS.get(name)
    runs = []
    for _ in range(2):
        model = cls.load(ctx)
        caps = model.capabilities()
        assert not caps.progress and caps.views == reader.views and caps.resolutions == (reader.resolution,)
        assert caps.memory == (name != "worldeval") == caps.no_memory_variant
        (batch, outputs, _), = list(imagine(model, _requests(reader), reader, reader.views, 4, 8, "metaworld"))
        for r, o in zip(batch, outputs):
            for v in reader.views:
                assert o.frames[v].shape == (r.n_chunks + 1, reader.resolution, reader.resolution, 3)
            assert o.progress is None
        runs.append(outputs)
        if caps.no_memory_variant:
            ablation = model.without_memory()
            assert ablation.variant == "no-memory" and not ablation.capabilities().memory
            list(imagine(ablation, _requests(reader), reader, reader.views, 4, 8, "metaworld"))
    for a, b in zip(*runs):
        for v in reader.views:
            assert np.array_equal(a.frames[v], b.frames[v])


@pytest.mark.parametrize("name", BASELINES)
def test_a_memorised_rollout_is_reproduced(name, trained, suite_dataset):
    """Trained on one episode only, the denoiser reproduces that episode's next latent frames from its actions,
    far closer than the no-dynamics guess (the current frame), over a two-chunk rollout."""
    from adapters.latent_diffusion.model import LatentVideoModel
    from adapters.latent_diffusion.train import LatentCache, denoising_loss, window_batch

    ctx, _ = trained[name]
    cls = ADAPTERS.get(name)
    base = LatentVideoModel.load(ctx.checkpoint_dir, cls.config_class, cls.design)
    cfg = dataclasses.replace(base.cfg, d_model=64, heads=4, layers=2, history_dropout=0.0, action_dropout=0.0,
                              guidance_scale=1.0, sampling_steps=20)
    model = LatentVideoModel(name, cfg, cls.design, base.views, base.resolution, base.vae, base.vocabulary,
                             base.action_mean, base.action_std, base.pose_model)
    reader = DatasetReader(suite_dataset)
    ref = sorted(reader.episodes(split="train"), key=lambda r: r.episode_id)[0]
    cache = LatentCache(model, reader, [ref], ctx.checkpoint_dir / "one_episode.npz", lambda m: None)
    ep = reader.load_episode(ref, views=())
    texts = {ref.episode_id: model.encode_text(ep.instruction)}
    poses = {ref.episode_id: model.pose_model.pose_of(ep.proprio)} if model.pose_model else None
    # windows at the rollout's chunk boundaries only, so a few hundred updates suffice
    starts = [0, 4]
    opt = torch.optim.AdamW(model.net.parameters(), lr=2e-3)
    gen, rng = torch.Generator().manual_seed(0), np.random.default_rng(0)
    model.net.train()
    for _ in range(400):
        windows = [(ref.episode_id, 4, int(rng.choice(starts)), True) for _ in range(8)]
        loss = denoising_loss(model, window_batch(model, cache, texts, windows, poses), gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.net.eval()
    adapter = cls(model)
    from harness.world_model import RolloutStart

    z = torch.from_numpy(cache.latents(ref.episode_id).astype(np.float32))
    full = reader.load_episode(ref, views=reader.views)
    adapter.start(RolloutStart(["s"], {v: full.frames[v][:1] for v in reader.views}, [ep.instruction], 4,
                               proprio=ep.proprio[:1]))
    for k, t in enumerate(starts):
        adapter.step(ep.actions[t: t + 4][None].astype(np.float32))
        predicted, truth, current = adapter._s["latents"][t + 4][0], z[t + 4], z[t]
        err, copy = (predicted - truth).pow(2).mean(), (current - truth).pow(2).mean()
        assert err < 0.25 * copy, (name, k, float(err), float(copy))


def test_resuming_under_other_values_is_refused_by_name(trained, smoke_profile):
    ctx, _ = trained["worldgym"]
    cls = ADAPTERS.get("worldgym")
    changed = dataclasses.replace(smoke_profile.model_config("worldgym"), d_model=64)
    from adapters.latent_diffusion.train import train

    with pytest.raises(CheckpointError, match="d_model: 32 -> 64"):
        train("worldgym", changed, cls.design, ctx.dataset_dir, ctx.checkpoint_dir, smoke_profile.name,
              show_progress=False, log=lambda m: None)


def test_a_checkpoint_of_another_design_is_refused_by_name(trained):
    ctx, _ = trained["worldeval"]
    with pytest.raises(CheckpointError, match="design"):
        ADAPTERS.get("ctrlworld").load(ctx)


def test_bad_action_chunks_are_named(trained):
    ctx, _ = trained["worldeval"]
    model = ADAPTERS.get("worldeval").load(ctx).model
    with pytest.raises(ValueError, match=r"worldeval: an action chunk must be \(Δ, 4\)"):
        model.action_array([np.zeros((4, 3), np.float32)])


def test_a_session_keeps_only_the_frames_its_history_can_reach(trained, suite_dataset):
    """Long rollouts stay bounded: after each step a session holds o_0 (the stand-in before the start) and the
    frames at t − kΔ a later step can still ask for, never every frame so far."""
    from harness.world_model import RolloutStart

    ctx, _ = trained["ctrlworld"]  # history offsets 4 and 2
    model = ADAPTERS.get("ctrlworld").load(ctx)
    reader = DatasetReader(suite_dataset)
    ref = sorted(reader.episodes(split="test"), key=lambda r: r.episode_id)[0]
    ep = reader.load_episode(ref, views=reader.views)
    model.start(RolloutStart(["s"], {v: ep.frames[v][:1] for v in reader.views}, [ep.instruction], 4,
                             proprio=ep.proprio[:1]))
    for k in range(1, 8):
        model.step(np.zeros((1, 4, ep.actions.shape[1]), np.float32))
        t = 4 * k
        assert sorted(model._s["latents"]) == sorted({0} | {i for i in range(4, t + 1, 4) if i >= t - 16})


def test_training_resumes_from_its_last_checkpoint(trained, smoke_profile, tmp_path):
    """A longer budget continues the denoiser from the step it stopped at (weights, AdamW state, curve), and
    the VAE is not trained again."""
    import shutil

    from adapters.latent_diffusion.train import train

    ctx, first = trained["worldeval"]
    ckpt = tmp_path / "resumed"
    shutil.copytree(ctx.checkpoint_dir, ckpt)
    cfg = dataclasses.replace(smoke_profile.model_config("worldeval"), steps=40)
    said = []
    summary = train("worldeval", cfg, ADAPTERS.get("worldeval").design, ctx.dataset_dir, ckpt, smoke_profile.name,
                    show_progress=False, log=said.append)
    assert any("resuming the denoiser at step 30" in m for m in said)
    assert not any("training the baselines' shared VAE" in m for m in said)
    assert summary["denoiser_steps"] == 40 and [p["step"] for p in summary["diagnostic_curve"]][-2:] == [30, 40]


def test_a_checkpoint_that_brought_its_own_vae_trains_on_that_vaes_latents(trained, smoke_profile, tmp_path,
                                                                           monkeypatch):
    """A shipped checkpoint brings a VAE that another machine trained. A baseline trained from that VAE (another
    recipe of worldeval, say) encodes its latents with it, into a cache named by its weights: on a machine with
    no shared VAE (it crashed there for want of the shared VAE's folder), and on one whose shared VAE of the same
    dataset already has latents (it must not read those)."""
    import shutil

    from safetensors import safe_open
    from safetensors.torch import save_file

    from adapters.latent_diffusion.shared_vae import latents_dir
    from adapters.latent_diffusion.train import LATENT_CACHE, train

    ctx, _ = trained["worldeval"]  # trained with the shared VAE of this test session's cache
    reader = DatasetReader(ctx.dataset_dir)
    ref = reader.episodes(split="train")[0]
    frames = reader.load_episode(ref, views=reader.views).frames
    shared_latents = ADAPTERS.get("worldeval").load(ctx).model.encode_frames(frames).cpu().numpy()

    def brought_checkpoint(where):
        """A checkpoint folder holding only a VAE, perturbed so that its latents are not the shared VAE's."""
        where.mkdir()
        shutil.copytree(ctx.checkpoint_dir / "vae", where / "vae")
        weights = where / "vae" / "vae.safetensors"
        with safe_open(str(weights), "pt") as f:
            tensors, header = {k: f.get_tensor(k) for k in f.keys()}, f.metadata()
        tensors = {k: t * 1.1 if t.is_floating_point() else t for k, t in tensors.items()}
        save_file(tensors, str(weights), metadata=header)
        return where

    cfg = dataclasses.replace(smoke_profile.model_config("worldeval"), predict="change")
    for case in ("fresh cache", "cache with the shared VAE's latents"):
        with monkeypatch.context() as m:
            if case == "fresh cache":
                m.setenv("HARNESS_CACHE", str(tmp_path / "fresh_cache"))
            ckpt = brought_checkpoint(tmp_path / case.replace(" ", "_"))
            said = []
            summary = train("worldeval", cfg, ADAPTERS.get("worldeval").design, ctx.dataset_dir, ckpt,
                            smoke_profile.name, show_progress=False, log=said.append)
            assert summary["denoiser_steps"] == 30, case
            assert not any("training the baselines' shared VAE" in line for line in said), case
            cache = latents_dir(smoke_profile.name, reader.recipe_hash, ckpt / "vae") / LATENT_CACHE
            with np.load(cache) as z:
                cached = z[f"{ref.episode_id}|z"].astype(np.float32)
            own = ADAPTERS.get("worldeval").load(dataclasses.replace(ctx, checkpoint_dir=ckpt)).model
            own_latents = own.encode_frames(frames).cpu().numpy()
            assert not np.allclose(own_latents, shared_latents, atol=2e-2), "the perturbation changed nothing"
            assert np.allclose(cached, own_latents, atol=2e-2), (case, np.abs(cached - own_latents).max())


def _full_window_sample(model, context, has_context, actions, steps_mask, text, gen, scale, pose=None):
    """The sampler as written before the context frames were cached: every step (and both passes of guidance)
    runs the network over the whole window. The reference the cached sampler must equal."""
    obj, cfg = model.objective, model.cfg
    b, fc = context.shape[:2]
    ctx_level = torch.full((b, fc), float(cfg.context_noise if cfg.context_noise else obj.clean_level))
    if cfg.context_noise:
        context = obj.corrupt(context, torch.randn(context.shape, generator=gen), ctx_level)
    has = torch.cat([has_context, torch.ones(b, 1, dtype=torch.bool)], dim=1)
    levels = obj.levels(cfg.sampling_steps)
    x = obj.start((b, 1, *context.shape[2:]), gen)
    for lv, nxt in zip(levels[:-1], levels[1:]):
        z = torch.cat([context, x], dim=1)
        level = torch.cat([ctx_level, torch.full((b, 1), float(lv))], dim=1)
        pred = model.predict(z, level, actions, steps_mask, has, text, pose)[:, -1:]
        if scale != 1.0:
            un = has.clone()
            un[:, -1] = False
            pred_u = model.predict(z, level, actions, steps_mask, un, text, pose)[:, -1:]
            pred = pred_u + scale * (pred - pred_u)
        x = obj.step(x, pred, lv, nxt)
    return x[:, 0]


@pytest.mark.parametrize("name", BASELINES)
def test_the_cached_sampler_equals_the_full_window_one(name, trained):
    """sample_next computes the history and o_t once per conditioning (temporal attention is causal) and
    denoises only the target frame: the same latents as running the network over the whole window at every step,
    with guidance on (Ctrl-World's 1.5) and off, on weights perturbed away from AdaLN-Zero's identity init."""
    from adapters.latent_diffusion.model import LatentVideoModel

    ctx, _ = trained[name]
    cls = ADAPTERS.get(name)
    model = LatentVideoModel.load(ctx.checkpoint_dir, cls.config_class, cls.design)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in model.net.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.05)
    cfg = model.cfg
    b, fc = 3, cfg.frames - 1
    context = torch.randn((b, fc, len(model.views), *model.latent_shape), generator=g)
    has_context = torch.tensor([[True] * fc, [False] + [True] * (fc - 1), [False] * fc])[:, :fc]
    actions = torch.randn((b, cfg.frames, cfg.chunk_max, model.action_dim), generator=g)
    steps_mask = torch.ones(b, cfg.chunk_max, dtype=torch.bool)
    steps_mask[2, 2:] = False
    text = torch.as_tensor(np.stack([model.encode_text("open the drawer")] * b)) if cls.design.language else None
    pose = torch.randn((b, cfg.frames, model.pose_model.dim), generator=g) if model.pose_model else None
    for scale in (1.0, 1.5):
        cached = model.sample_next(context, has_context, actions, steps_mask, text, torch.Generator().manual_seed(1),
                                   guidance_scale=scale, pose=pose)
        full = _full_window_sample(model, context, has_context, actions, steps_mask, text,
                                   torch.Generator().manual_seed(1), scale, pose)
        assert cached.shape == full.shape == (b, len(model.views), *model.latent_shape)
        assert torch.allclose(cached, full, atol=1e-4, rtol=1e-4), (name, scale, (cached - full).abs().max())


def test_the_vae_oracle_rows_are_the_shared_vaes_reconstruction_and_change(trained, suite_dataset):
    """Each baseline brings vae-oracle and vae-oracle[residual]: the VAE's round trip of the simulator's frames,
    and the same decoded as changes (the previous frame exactly where the decoded change is below the gate)."""
    from adapters import change_coding
    from adapters.latent_diffusion.reference import GATE_MARGIN_PX
    from adapters.oracle import OracleAdapter

    reader = DatasetReader(suite_dataset)
    keys = {name: [r.result_key for r in ADAPTERS.get(name).load(trained[name][0]).reference_models()]
            for name in BASELINES}
    assert all(k == ["vae-oracle", "vae-oracle[residual]"] for k in keys.values())
    plain, residual = ADAPTERS.get("worldgym").load(trained["worldgym"][0]).reference_models()
    assert "VAE" in plain.display_name and "decoded as changes" in residual.display_name
    req = _requests(reader, n=1)
    (_, (truth,), _), = list(imagine(OracleAdapter(), req, reader, reader.views, 4, 8, "metaworld"))
    (_, (got,), _), = list(imagine(residual, req, reader, reader.views, 4, 8, "metaworld"))
    (_, (rec,), _), = list(imagine(plain, req, reader, reader.views, 4, 8, "metaworld"))
    vae = plain.vae
    for v in reader.views:
        true = truth.frames[v]
        decoded = np.concatenate([vae.decode(vae.encode(f[None])) for f in true])
        assert np.array_equal(rec.frames[v][1:], decoded[1:])
        out = got.frames[v]
        assert np.array_equal(out[0], true[0])
        for k in range(1, len(true)):
            change = change_coding.decoded_change(decoded[k:k + 1], decoded[k - 1:k])
            closed = ~change_coding.pixel_gate(change, change_coding.CHANGE_THRESHOLD, GATE_MARGIN_PX)[0]
            assert np.array_equal(out[k][closed], out[k - 1][closed])
        assert np.array_equal(residual.derive([truth])[0].frames[v], out)


def test_baselines_sharing_one_vae_give_one_row_of_each_vae_oracle(trained, suite_dataset, smoke_profile, tmp_path):
    from harness.results import RunResult
    from harness.runner import run_suite

    run_suite("sensitivity", models=["oracle", "worldgym", "ctrlworld"], profile=smoke_profile, dataset=suite_dataset,
              out=tmp_path, checkpoints={n: trained[n][0].checkpoint_dir for n in ("worldgym", "ctrlworld")},
              show_progress=False, say=lambda m: None)
    res = RunResult.load(tmp_path)
    assert set(res.models) == {"oracle", "worldgym", "ctrlworld", "vae-oracle", "vae-oracle[residual]"}
    assert res.models["vae-oracle"].metrics["lpips_own"].value > 1e-3


def test_change_prediction_samples_the_latent_change_and_writes_it_onto_the_last_frames(trained, suite_dataset,
                                                                                       smoke_profile, tmp_path):
    """predict = "change": the denoiser's target is the scaled latent change; a session adds the sample to z_t and
    writes the decoded change onto its last frames where it reaches the gate, copying them exactly elsewhere;
    the displayed name says so and results keep the lever."""
    import shutil

    from adapters import change_coding
    from adapters.latent_diffusion.reference import GATE_MARGIN_PX

    reader = DatasetReader(suite_dataset)
    ctx0, _ = trained["worldgym"]
    out = tmp_path / "worldgym-change"
    out.mkdir()
    shutil.copytree(ctx0.checkpoint_dir / "vae", out / "vae")  # the shared VAE, as a real run reuses it
    cfg = dataclasses.replace(smoke_profile.model_config("worldgym"), predict="change", steps=6)
    profile = dataclasses.replace(smoke_profile, models={**smoke_profile.models, "worldgym": cfg})
    ctx = dataclasses.replace(ctx0, profile=profile, checkpoint_dir=out)
    cls = ADAPTERS.get("worldgym")
    summary = cls.train(ctx, show_progress=False)
    assert summary["change_scale"] > 0 and summary["denoiser_steps"] == 6
    model = cls.load(ctx)
    assert model.levers() == {"predict": "change"} and "change prediction" in model.display_name
    assert json.loads((out / "model.json").read_text())["change_scale"] == pytest.approx(summary["change_scale"])
    req = _requests(reader, n=1, k=1)
    first = {v: reader.load_episode(req[0].ref, views=(v,)).frames[v][:1] for v in reader.views}
    (_, (o,), _), = list(imagine(model, req, reader, reader.views, 4, 8, "metaworld"))
    # the same step by hand from the session's latents: z_1 = z_0 + sample / scale, decoded as a change
    m = model.model
    from harness.world_model import RolloutStart

    model.start(RolloutStart(session_ids=["a"], frames=first, instructions=["x"], chunk=4,
                             context=[None]))
    pred = model.step(req[0].chunks[:1].astype(np.float32))
    z0, z1 = model._s["latents"][0], model._s["latents"][4]
    before, after = m.decode_frames(z0), m.decode_frames(z1)
    for v in reader.views:
        change = change_coding.decoded_change(after[v], before[v])
        gate = change_coding.pixel_gate(change, change_coding.CHANGE_THRESHOLD, GATE_MARGIN_PX)
        assert np.array_equal(pred.frames[v], change_coding.composite(first[v], change, gate))
        assert np.array_equal(pred.frames[v][~gate], first[v][~gate])
        assert o.frames[v].shape == (2, reader.resolution, reader.resolution, 3)


def test_a_weight_ema_is_kept_beside_the_weights_and_sampling_reads_it(trained, smoke_profile, tmp_path):
    """ema_decay > 0 (WorldGym's original samples from an EMA): the average is saved beside the weights, it is
    what ``load`` puts in the network for sampling, and it differs from the last trained weights."""
    import shutil

    import torch

    from adapters.latent_diffusion.model import DENOISER, DENOISER_EMA, LatentVideoModel
    from adapters.latent_diffusion.train import WeightEMA, train
    from harness.checkpoints import exists, load_checkpoint

    net = torch.nn.Linear(2, 1, bias=False)
    ema = WeightEMA(net, 0.9)
    with torch.no_grad():
        net.weight.fill_(1.0)
    before = ema.net.weight.detach().clone()
    ema.update(net, step=1000)  # past the warm-up: decay 0.9
    torch.testing.assert_close(ema.net.weight, 0.9 * before + 0.1 * torch.ones_like(before))

    ctx, _ = trained["worldgym"]
    ckpt = tmp_path / "ema"
    shutil.copytree(ctx.checkpoint_dir, ckpt)
    for stem in (DENOISER,):
        for f in ckpt.glob(f"{stem}.*"):
            f.unlink()
    cfg = dataclasses.replace(smoke_profile.model_config("worldgym"), ema_decay=0.9)
    train("worldgym", cfg, ADAPTERS.get("worldgym").design, ctx.dataset_dir, ckpt, smoke_profile.name,
          resume=False, show_progress=False, log=lambda *_: None)
    assert exists(ckpt, DENOISER_EMA)
    model = LatentVideoModel.load(ckpt, type(cfg), ADAPTERS.get("worldgym").design)
    raw = LatentVideoModel.load(ckpt, type(cfg), ADAPTERS.get("worldgym").design)
    load_checkpoint(ckpt, DENOISER, raw.net)
    loaded = dict(model.net.named_parameters())
    assert any(not torch.equal(p, loaded[k]) for k, p in raw.net.named_parameters())
    for f in ckpt.glob(f"{DENOISER_EMA}.*"):
        f.unlink()
    with pytest.raises(CheckpointError, match="its weight EMA"):
        LatentVideoModel.load(ckpt, type(cfg), ADAPTERS.get("worldgym").design)


def test_context_noise_label_mode_keeps_the_context_clean(trained):
    """WorldGym's original stabilises the context by its level label alone: "label" samples from the clean
    context under the noisy level's label, "add" from a re-noised context; both differ from clean levels."""
    from adapters.latent_diffusion.shapes import window_at
    from harness.compute import device_generator

    ctx, _ = trained["worldgym"]
    model = ADAPTERS.get("worldgym").load(ctx).model
    batch = window_at(model, 2)

    def sample(mode: str):
        model.cfg = dataclasses.replace(model.cfg, context_noise=0.1, context_noise_mode=mode)
        return model.sample_next(batch["z"][:, :-1], batch["has_action"][:, :-1], batch["actions"],
                                 batch["steps_mask"], batch["text"], device_generator("cpu", 3), steps=2)

    label, add = sample("label"), sample("add")
    assert not torch.equal(label, add)
    model.cfg = dataclasses.replace(model.cfg, context_noise=0.0)
    clean_levels = model.sample_next(batch["z"][:, :-1], batch["has_action"][:, :-1], batch["actions"],
                                     batch["steps_mask"], batch["text"], device_generator("cpu", 3), steps=2)
    assert not torch.equal(label, clean_levels)  # the label alone changes the prediction


# ---- Ctrl-World's own mechanisms: pose-conditioned frames, context noise augmentation, a 2-D canvas ----------
def test_the_pose_model_fits_a_linear_pose_step_and_names_a_short_state():
    """The pose step is fitted by least squares on (Σ actions, Δ, 1): a pose that moves by a fixed map of the
    actions is recovered exactly (R² 1) and advances a session's pose as the data does."""
    from types import SimpleNamespace

    from adapters.latent_diffusion.model import PoseModel

    rng = np.random.default_rng(0)
    true_step = np.array([[0.01, 0.0], [0.0, 0.02], [0.0, 0.0]])  # two action dims move two pose dims
    episodes = []
    for _ in range(3):
        a = rng.normal(size=(30, 3))
        pose = np.concatenate([np.zeros((1, 2)), np.cumsum(a @ true_step, 0)]) + 0.5
        episodes.append(SimpleNamespace(actions=a, proprio=np.concatenate([pose, rng.normal(size=(31, 5))], 1)))
    pm = PoseModel.fit(episodes, (0, 1), 4, 4)
    assert np.allclose(pm.step[:3], true_step, atol=1e-9) and np.allclose(pm.fit_r2, 1.0)
    ep = episodes[0]
    assert np.allclose(pm.advance(pm.pose_of(ep.proprio[[2]]), ep.actions[None, 2:6]), pm.pose_of(ep.proprio[[6]]))
    again = PoseModel.from_json(json.loads(json.dumps(pm.to_json())))
    assert np.array_equal(again.step, pm.step) and again.columns == (0, 1)
    with pytest.raises(ValueError, match=r"pose columns \[0, 1\]"):
        pm.pose_of(np.zeros((1, 1)))


def test_ctrlworld_conditions_every_frame_history_included_on_its_pose(trained):
    """The target's prediction changes when only a history frame's pose changes (its chunk is the null action, so
    the pose is all that frame's context says about the arm), and the trained checkpoint records its pose model
    (the robot's own columns of Meta-World's state: hand xyz and gripper)."""
    from adapters.latent_diffusion.shapes import window_at

    from adapters.latent_diffusion.model import LatentVideoModel

    ctx, summary = trained["ctrlworld"]
    base = ADAPTERS.get("ctrlworld").load(ctx).model
    assert base.pose_model.columns == (0, 1, 2, 3) and summary["pose_model"]["columns"] == [0, 1, 2, 3]
    # two blocks: a frame's cross-attention comes after its temporal attention, so an earlier frame's context
    # reaches the target from the second block on
    model = LatentVideoModel("ctrlworld", dataclasses.replace(base.cfg, layers=2), base.design, base.views,
                             base.resolution, base.vae, base.vocabulary, base.action_mean, base.action_std,
                             base.pose_model)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():  # away from AdaLN-Zero's identity, so every input reaches the output
        for p in model.net.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.05)
    batch = window_at(model, 2)
    assert not batch["has_action"][:, 0].any()
    lv = torch.full(batch["has_action"].shape, 0.0)
    lv[:, -1] = 1.0
    moved = batch["pose"].clone()
    moved[:, 0] += 1.0

    def target(pose):
        return model.predict(batch["z"], lv, batch["actions"], batch["steps_mask"], batch["has_action"],
                             batch["text"], pose)[:, -1]

    with torch.no_grad():
        assert not torch.allclose(target(batch["pose"]), target(moved))
    with pytest.raises(ValueError, match="pose"):
        target(None)
    worldeval = ADAPTERS.get("worldeval").load(trained["worldeval"][0]).model
    assert worldeval.pose_model is None and not hasattr(worldeval.net.cond, "pose_mlp")


def test_a_ctrlworld_session_needs_the_robots_start_state_and_tracks_its_pose(trained, suite_dataset):
    from harness.world_model import RolloutStart

    ctx, _ = trained["ctrlworld"]
    model = ADAPTERS.get("ctrlworld").load(ctx)
    reader = DatasetReader(suite_dataset)
    ref = sorted(reader.episodes(split="test"), key=lambda r: r.episode_id)[0]
    ep = reader.load_episode(ref, views=reader.views)
    with pytest.raises(ValueError, match=r"ctrlworld: .*RolloutStart.proprio"):
        model.start(RolloutStart(["s"], {v: ep.frames[v][:1] for v in reader.views}, [ep.instruction], 4))
    model.start(RolloutStart(["s"], {v: ep.frames[v][:1] for v in reader.views}, [ep.instruction], 4,
                             proprio=ep.proprio[:1]))
    pm = model.model.pose_model
    model.step(ep.actions[None, 0:4].astype(np.float32))
    assert np.allclose(model._s["poses"][4], pm.advance(pm.pose_of(ep.proprio[:1]), ep.actions[None, 0:4]))


def test_ctrlworld_trains_on_noised_context_frames_told_their_level(trained):
    """Ctrl-World's augmentation: in training o_t is at σ in [0, current_noise_max] and each history frame at
    σ = |N(0, history_noise_std²)|, the network told each level; validation (fixed levels) keeps them clean, and
    the other baselines have no augmentation."""
    from adapters.latent_diffusion.shapes import window_at
    from adapters.latent_diffusion.train import denoising_loss

    model = ADAPTERS.get("ctrlworld").load(trained["ctrlworld"][0]).model
    cfg = model.cfg
    assert (cfg.current_noise_max, cfg.history_noise_std) == (0.2, 0.3)
    seen = []
    inner = model.predict
    model.predict = lambda z, level, *a: seen.append(level.clone()) or inner(z, level, *a)
    batch = window_at(model, 64)
    denoising_loss(model, batch, torch.Generator().manual_seed(0))
    lv = seen[-1]
    assert 0 < float(lv[:, -2].max()) <= 0.2 and float(lv[:, -2].min()) >= 0
    assert float(lv[:, :-2].min()) >= 0 and 0.3 < float(lv[:, :-2].max()) < 2.0
    denoising_loss(model, batch, torch.Generator().manual_seed(0), level=torch.tensor(1.0))
    assert float(seen[-1][:, :-1].abs().max()) == 0.0
    for name in ("worldgym", "worldeval"):
        c = ADAPTERS.get(name).config_class()
        assert (c.current_noise_max, c.history_noise_std) == (0.0, 0.0)
    with pytest.raises(ConfigError, match="EDM"):
        from adapters.latent_diffusion.model import LatentVideoModel

        wg = ADAPTERS.get("worldgym").load(trained["worldgym"][0]).model
        LatentVideoModel("worldgym", dataclasses.replace(wg.cfg, current_noise_max=0.1), wg.design, wg.views,
                         wg.resolution, wg.vae, wg.vocabulary, wg.action_mean, wg.action_std)


def test_the_canvas_places_tokens_by_their_row_and_column_on_the_wide_image(trained):
    """Ctrl-World's canvas: fixed 2-D positions of the views side by side (no learned per-token table), so the
    last column of one view and the first of the next are neighbouring columns of one image; separate views
    (WorldGym) keep a learned position per token."""
    from adapters.latent_diffusion.dit import canvas_positions

    dit = ADAPTERS.get("ctrlworld").load(trained["ctrlworld"][0]).model.net.dit
    assert dit.pos is None and "pos" not in dict(dit.named_parameters())
    c, h, w = dit.latent_shape
    rows, cols = h // dit.patch, w // dit.patch
    grid = dit.canvas_pos.reshape(rows, dit.views * cols, -1)
    assert torch.equal(dit.canvas_pos, canvas_positions(rows, dit.views * cols, grid.shape[-1]))
    half = grid.shape[-1] // 2
    assert rows > 1 and not torch.equal(grid[0, :, :half], grid[-1, :, :half])  # one row code per row
    assert torch.equal(grid[:, :, :half], grid[:, :1, :half].expand_as(grid[:, :, :half]))
    assert torch.equal(grid[:, 0, half:], grid[:, 0, half:][[0] * rows])  # one column: one column code
    seam = (grid[0, cols - 1, half:] - grid[0, cols, half:]).norm()
    far = (grid[0, 0, half:] - grid[0, cols, half:]).norm()
    assert seam < far  # across the seam: neighbours on the canvas
    worldgym = ADAPTERS.get("worldgym").load(trained["worldgym"][0]).model.net.dit
    assert isinstance(worldgym.pos, torch.nn.Parameter)


def test_policy_evaluation_gives_imagination_the_start_state_even_from_an_older_real_store(suite_dataset):
    """A real store written before start states were kept has none: the runner reads them from a reset of the
    simulator (deterministic per task and seed), the same vector a new store keeps."""
    from harness.envs import make_env
    from harness.policy_eval.episodes import EvalEpisode
    from harness.policy_eval.runner import start_proprio
    from harness.policy_eval.worker import WorkerSpec

    reader = DatasetReader(suite_dataset)
    task = reader.episodes(split="test")[0].task
    eps = [EvalEpisode(task, 3, "x", 2), EvalEpisode(task, 4, "x", 2)]
    spec = WorkerSpec(env="metaworld", resolution=reader.resolution, views=reader.views,
                      third_person_view=reader.views[0], chunk=4, policies={})
    with make_env("metaworld", resolution=reader.resolution, views=reader.views) as env:
        truth = [env.reset(e.task, e.seed).state for e in eps]
    kept = {"start_proprio": np.asarray(truth[0]) + 1.0}  # a store's own value wins
    got = start_proprio([kept, {}], eps, spec, reader)
    assert got.shape == (2, len(truth[0]))
    assert np.array_equal(got[0], truth[0] + 1.0) and np.array_equal(got[1], truth[1])


def test_each_platform_names_the_robots_own_columns_of_its_state_vector():
    """What a pose-conditioned model may read of the recorded state: the arm, never the objects or the goal."""
    from harness.envs import env_backend_class

    assert env_backend_class("metaworld").robot_state_columns(39) == (0, 1, 2, 3)
    assert env_backend_class("libero").robot_state_columns(15) == tuple(range(9))
    maniskill = env_backend_class("maniskill")
    assert maniskill.robot_state_columns(18) == tuple(range(12))
    assert maniskill.robot_state_columns(33) == tuple(range(21)) + (27, 28, 29)
    assert env_backend_class("lerobot").robot_state_columns(6) == tuple(range(6))
    with pytest.raises(ValueError, match="maniskill: a proprio of 20 values"):
        maniskill.robot_state_columns(20)
    with pytest.raises(ValueError, match="metaworld"):
        env_backend_class("metaworld").robot_state_columns(3)
