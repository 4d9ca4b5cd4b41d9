"""dWorldEval: masking schedule, the objective, decoding, memorisation, the trained adapter's contract."""

import dataclasses

import numpy as np
import pytest
import torch

from adapters.dworldeval.diffusion import corrupt, decode, masked_after_step, mdd_loss
from adapters.dworldeval.sequence import MASK, PAD, SequenceLayout, Vocab, assemble
from adapters.dworldeval.transformer import MaskedDiffusionTransformer

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """As in test_dworldeval_image_tokenizer.py: tiny models gain nothing from a second thread, and on a shared
    2-core machine OpenMP's spinning threads make them many times slower (measured: the memorisation test 115 s
    with two threads, 5 s with one); restore the setting for the rest of the session."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


VOCAB = Vocab(text_size=20, codebook_size=16, action_size=12)
LAYOUT = SequenceLayout(text_len=4, history_frames=2, history_tokens=2, views=1, frame_tokens=6, action_len=4)


@pytest.mark.parametrize("total, steps", [(1, 16), (7, 16), (65, 16), (129, 16), (129, 1), (300, 8)])
def test_decoding_schedule_unmasks_everything_monotonically(total, steps):
    s = masked_after_step(total, steps)
    assert len(s) == steps and s[-1] == 0
    assert all(b < a for a, b in zip([total] + s, s) if a > 0)  # every step unmasks at least one token
    assert all(x >= 0 for x in s)


def test_corruption_masks_only_the_target_and_at_least_one_token():
    g = torch.Generator().manual_seed(0)
    tokens = torch.randint(2, VOCAB.size, (64, LAYOUT.length), generator=g)
    noisy, masked, m = corrupt(tokens, LAYOUT.target_start, 0.02, g)
    assert torch.equal(noisy[:, :LAYOUT.target_start], tokens[:, :LAYOUT.target_start])  # context stays clean
    assert masked.any(dim=1).all()
    assert torch.equal(noisy[:, LAYOUT.target_start:] == MASK, masked)
    assert (m >= 0.02).all() and (m <= 1).all()
    # the expected mask share follows m(λ) = λ
    assert abs(masked.float().mean(1).mean() - m.mean()) < 0.1


def _fixed_sequences(n=4, seed=0):
    rng = np.random.default_rng(seed)
    tokens = assemble(LAYOUT, VOCAB, rng.integers(0, 20, (n, 4)), rng.integers(0, 10, n),
                      rng.integers(0, 10, (n, 2, 3)), rng.integers(0, 16, (n, 2, 2)), np.ones((n, 2), bool),
                      rng.integers(0, 16, (n, 1, 6)), [list(rng.integers(0, 12, 3)) for _ in range(n)],
                      rng.integers(0, 16, (n, 1, 6)), rng.integers(0, 11, n))
    return torch.from_numpy(tokens)


def test_loss_weights_progress_twice_visual():
    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2)
    tokens = _fixed_sequences()
    l1, _ = mdd_loss(net, tokens, 1.0, 2.0, 0.02, torch.Generator().manual_seed(1))
    l0, _ = mdd_loss(net, tokens, 1.0, 0.0, 0.02, torch.Generator().manual_seed(1))
    lv, _ = mdd_loss(net, tokens, 0.0, 2.0, 0.02, torch.Generator().manual_seed(1))
    assert float(l1) == pytest.approx(float(l0) + float(lv), rel=1e-5)


def test_tiny_model_memorises_and_decodes_its_targets():
    """Loss falls, and 16-step parallel decoding from a fully masked target reproduces memorised targets."""
    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 64, 2, 4)
    tokens = _fixed_sequences()
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(600):
        loss, _ = mdd_loss(net, tokens, 1.0, 2.0, 0.02, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-20:]) < 0.05 * np.mean(losses[:20])
    net.eval()
    context = tokens.clone()
    context[:, LAYOUT.target_start:] = MASK
    codes, prog, probs = decode(net, context, steps=16)
    target = tokens[:, LAYOUT.target_start:]
    assert torch.equal(codes, target[:, :-1] - VOCAB.image0)
    assert torch.equal(prog, target[:, -1] - VOCAB.progress0)
    assert probs.shape == (4, 11)


def test_padding_is_ignored_by_attention():
    """A sequence's output does not depend on what sits in its [PAD] slots' embeddings."""
    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2).eval()
    t = _fixed_sequences(1)
    t[0, LAYOUT.action_start + 3] = PAD
    out1 = net(t)
    with torch.no_grad():
        net.token.weight[PAD] += 5.0
    out2 = net(t)
    assert torch.allclose(out1[0], out2[0], atol=1e-5) and torch.allclose(out1[1], out2[1], atol=1e-5)


def test_future_views_share_the_current_views_position_embeddings():
    ids = LAYOUT.position_ids()
    frames = LAYOUT.views * LAYOUT.frame_tokens
    cur = ids[LAYOUT.current_start: LAYOUT.current_start + frames]
    assert np.array_equal(ids[LAYOUT.target_start: LAYOUT.target_start + frames], cur)
    rest = np.delete(ids, np.arange(LAYOUT.target_start, LAYOUT.target_start + frames))
    assert len(np.unique(rest)) == len(rest)  # every other slot has its own position
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2)
    assert net.position.shape[0] == LAYOUT.length - frames


def test_sdpa_blocks_match_pytorchs_encoder_layer():
    """The hand-written block computes what nn.TransformerEncoderLayer computes with the same parameters and
    padding mask (so the speed-up changes no checkpoint)."""
    from adapters.dworldeval.transformer import encoder_block

    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 2, 4).eval()
    x = torch.randn(3, LAYOUT.length, 32)
    pad = torch.zeros(3, LAYOUT.length, dtype=torch.bool)
    pad[:, 2:5] = True
    ours = x
    for layer in net.blocks.layers:
        ours = encoder_block(layer, ours, ~pad[:, None, None, :])
    with torch.no_grad():
        ref = net.blocks(x, src_key_padding_mask=pad)
    assert torch.allclose(ours, ref, atol=1e-5)


def test_image_head_is_tied_to_the_code_embeddings():
    """Raising one code's embedding changes the image logits: the head reads the token table."""
    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2).eval()
    t = _fixed_sequences(1)
    assert not any("visual_head" in k for k in net.state_dict())
    before, _ = net(t)
    with torch.no_grad():
        net.token.weight[VOCAB.image0 + 3] *= 10.0
    after, _ = net(t)
    assert not torch.allclose(before[..., 3], after[..., 3])


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_precision_keeps_fp32_weights_and_outputs(precision):
    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2, precision=precision).eval()
    vis, prog = net(_fixed_sequences(2))
    assert vis.dtype == prog.dtype == torch.float32 and torch.isfinite(vis).all()
    assert all(p.dtype == torch.float32 for p in net.parameters())
    ref = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2, precision="fp32").eval()
    ref.load_state_dict(net.state_dict())
    assert torch.allclose(vis, ref(_fixed_sequences(2))[0], atol=0.1 if precision == "bf16" else 0)


def test_lr_schedule_warms_up_decays_and_ends_on_the_clock():
    from adapters.dworldeval.schedule import budget_fraction, warmup_cosine

    assert warmup_cosine(1.0, 0, 10, 0.0) == pytest.approx(0.1)
    assert warmup_cosine(1.0, 9, 10, 0.0) == pytest.approx(1.0)
    assert warmup_cosine(1.0, 50, 10, 1.0) == pytest.approx(0.1)  # the floor at the end
    assert warmup_cosine(1.0, 50, 10, 0.5) == pytest.approx(0.55)
    assert budget_fraction(10, 100, 0.0, None) == pytest.approx(0.1)
    assert budget_fraction(10, 100, 30.0, 60.0) == pytest.approx(0.5)  # time ahead of steps
    assert budget_fraction(100, 100, 1.0, 60.0) == 1.0


# ---- the whole pipeline on the smoke data ------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained(tmp_path_factory, suite_dataset, smoke_profile):
    from adapters.dworldeval.adapter import DWorldEvalAdapter
    from harness.data.reader import DatasetReader
    from harness.world_model import LoadContext

    reader = DatasetReader(suite_dataset)
    ctx = LoadContext(profile=smoke_profile, dataset_dir=suite_dataset, dataset_hash=reader.dataset_hash,
                      resolution=reader.resolution, views=reader.views,
                      checkpoint_dir=tmp_path_factory.mktemp("dworldeval_ckpt"))
    summary = DWorldEvalAdapter.train(ctx, show_progress=False)
    return ctx, summary


def test_training_runs_every_stage(trained):
    ctx, summary = trained
    assert summary["transformer_steps"] == 30 and np.isfinite(summary["final_train_loss"])
    val = summary["validation"]
    assert 0 <= val["copy_current_acc"] <= 1 and np.isfinite(val["action_loss_gap"])
    assert val["action_loss_gap"] == pytest.approx(val["shuffled_actions_loss"] - val["loss"])
    for f in ("model.json", "transformer.safetensors", "transformer.json", "action_tokenizer.json",
              "text_tokenizer.json", "image_tokenizer/image_tokenizer.safetensors"):
        assert (ctx.checkpoint_dir / f).exists(), f
    assert not list(ctx.checkpoint_dir.rglob("*.pt")) and not list(ctx.checkpoint_dir.rglob("*.pkl"))


def test_training_resumes_from_its_checkpoint(trained, smoke_profile):
    from adapters.dworldeval.adapter import DWorldEvalAdapter

    ctx, _ = trained
    more = dataclasses.replace(smoke_profile, models={
        "dworldeval": dataclasses.replace(smoke_profile.model_config("dworldeval"), steps=35)})
    summary = DWorldEvalAdapter.train(dataclasses.replace(ctx, profile=more), show_progress=False)
    assert summary["transformer_steps"] == 35


def _rollout(adapter, reader, chunk=4, steps=3):
    from harness.rollout import imagine
    from harness.suites.base import RolloutRequest, ground_truth_chunks

    refs = sorted(reader.episodes(split="test"), key=lambda r: r.episode_id)[:2]
    reqs = [RolloutRequest(key=f"t/{r.episode_id}", ref=r,
                           chunks=ground_truth_chunks(reader.load_episode(r, views=()), chunk)[:steps]) for r in refs]
    (batch, outputs, _), = list(imagine(adapter, reqs, reader, reader.views, chunk, 8, "metaworld"))
    return outputs


def test_adapter_contract_and_reload_determinism(trained, suite_dataset):
    from adapters.dworldeval.adapter import DWorldEvalAdapter
    from harness.data.reader import DatasetReader

    ctx, _ = trained
    reader = DatasetReader(suite_dataset)
    a = DWorldEvalAdapter.load(ctx)
    caps = a.capabilities()
    assert caps.progress and caps.memory and caps.no_memory_variant and caps.views == reader.views
    out1 = _rollout(a, reader)
    out2 = _rollout(DWorldEvalAdapter.load(ctx), reader)  # reloaded from disk, same seed
    for o1, o2 in zip(out1, out2):
        for v in reader.views:
            assert o1.frames[v].shape == (4, 32, 32, 3)
            assert np.array_equal(o1.frames[v], o2.frames[v])
        assert np.array_equal(o1.progress, o2.progress)
        assert ((o1.progress >= 0) & (o1.progress <= 1)).all()
    ablation = a.without_memory()
    assert ablation.variant == "no-memory" and not ablation.capabilities().memory
    _rollout(ablation, reader)


def test_resuming_under_other_model_values_is_refused_by_name(trained, smoke_profile):
    from adapters.dworldeval.adapter import DWorldEvalAdapter
    from harness.errors import CheckpointError

    ctx, _ = trained
    cfg = smoke_profile.model_config("dworldeval")
    other = dataclasses.replace(smoke_profile, models={"dworldeval": dataclasses.replace(cfg, fast_vocab_size=70)})
    with pytest.raises(CheckpointError, match="fast_vocab_size: .* -> 70.*delete the directory"):
        DWorldEvalAdapter.train(dataclasses.replace(ctx, profile=other), show_progress=False)


def test_a_checkpoint_of_another_architecture_is_refused_by_name(trained, tmp_path):
    import json
    import shutil

    from adapters.dworldeval.model import DWorldEvalModel
    from harness.errors import CheckpointError

    ctx, _ = trained
    old = tmp_path / "old"
    shutil.copytree(ctx.checkpoint_dir, old)
    meta = json.loads((old / "model.json").read_text())
    del meta["architecture"]  # what architecture 1 wrote
    (old / "model.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="architecture 1.*reads 2.*train again"):
        DWorldEvalModel.load(old)
    (old / "model.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="model.json: not valid JSON"):
        DWorldEvalModel.load(old)
    with pytest.raises(CheckpointError, match="missing"):
        DWorldEvalModel.load(tmp_path / "nowhere")


def test_profile_table_typos_are_named():
    from adapters.dworldeval.config import DWorldEvalConfig
    from harness.config import config_from_table
    from harness.errors import ConfigError

    where = "p.toml [models.dworldeval]"
    with pytest.raises(ConfigError, match=r"p.toml \[models.dworldeval\]: unknown key 'd_modle'. Did you mean: "
                                          "d_model?"):
        config_from_table(DWorldEvalConfig, {"d_modle": 3}, where)
    with pytest.raises(ConfigError, match="layers must be int"):
        config_from_table(DWorldEvalConfig, {"layers": "four"}, where)
    with pytest.raises(ConfigError, match=r'\[models.dworldeval\]: dworldeval config: precision must be one of "auto"'):
        config_from_table(DWorldEvalConfig, {"precision": "fp16"}, where)
    cfg = config_from_table(DWorldEvalConfig, {"tokenizer_channels": [8, 16], "lr": 1}, where)
    assert cfg.tokenizer_channels == (8, 16) and cfg.lr == 1.0 and cfg.layers == DWorldEvalConfig().layers


def test_a_dataset_without_train_episodes_is_refused_by_name(tmp_path, smoke_profile):
    from adapters.dworldeval.adapter import DWorldEvalAdapter
    from harness.data.generate import generate_dataset
    from harness.data.reader import DatasetReader
    from harness.errors import ConfigError
    from harness.world_model import LoadContext

    # one expert and one failure episode: each group's single member goes to the test split (harness/data/plan.py)
    cfg = dataclasses.replace(smoke_profile.data, tasks=("reach-v3",), episodes_per_task=2, failure_share=0.5,
                              test_fraction=0.5, max_steps=8)
    generate_dataset(cfg, tmp_path / "ds", show_progress=False)
    reader = DatasetReader(tmp_path / "ds")
    ctx = LoadContext(profile=smoke_profile, dataset_dir=tmp_path / "ds", dataset_hash=reader.dataset_hash,
                      resolution=reader.resolution, views=reader.views, checkpoint_dir=tmp_path / "ckpt")
    with pytest.raises(ConfigError, match="no train episodes.*--episodes"):
        DWorldEvalAdapter.train(ctx, show_progress=False)
