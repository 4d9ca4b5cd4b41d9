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
    from harness.schedule import budget_fraction, warmup_cosine

    assert warmup_cosine(1.0, 0, 10, 0.0) == pytest.approx(0.1)
    assert warmup_cosine(1.0, 9, 10, 0.0) == pytest.approx(1.0)
    assert warmup_cosine(1.0, 50, 10, 1.0) == pytest.approx(0.1)  # the floor at the end
    assert warmup_cosine(1.0, 50, 10, 0.5) == pytest.approx(0.55)
    assert budget_fraction(10, 100, 0.0, None) == pytest.approx(0.1)
    assert budget_fraction(10, 100, 30.0, 60.0) == pytest.approx(0.5)  # time ahead of steps
    assert budget_fraction(100, 100, 1.0, 60.0) == 1.0


# ---- the whole pipeline on the smoke data ------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained(dworldeval_smoke):
    """The session's smoke dworldeval (conftest), trained once for every test file that needs one."""
    return dworldeval_smoke


def test_training_runs_every_stage(trained):
    ctx, summary = trained
    assert summary["transformer_steps"] == 30 and np.isfinite(summary["final_train_loss"])
    val = summary["validation"]
    assert 0 <= val["copy_current_acc"] <= 1 and np.isfinite(val["action_loss_gap"])
    assert val["action_loss_gap"] == pytest.approx(val["shuffled_actions_loss"] - val["loss"])
    assert val["chunk"] == 4 == summary["diagnostic_chunk"]  # the suites' Δ, not the middle of [2, 8]
    # smoke's 30 steps are below diagnostic_every (300): one point, at the end
    (point,) = summary["diagnostic_curve"]
    assert point["step"] == 30 and point["seconds"] <= summary["transformer_seconds"]
    assert summary["diagnostic_windows"] == 128 and summary["diagnostic_seconds"] >= 0
    for name in ("own", "shuffled", "zeroed"):
        assert all(v is None or np.isfinite(v) for v in point[name].values()), name
    assert np.isfinite(point["gap_shuffled_ce_changed"]) and np.isfinite(point["gap_zeroed_ce_changed"])
    for f in ("model.json", "transformer.safetensors", "transformer.json", "action_tokenizer.json",
              "text_tokenizer.json", "image_tokenizer/image_tokenizer.safetensors"):
        assert (ctx.checkpoint_dir / f).exists(), f
    assert not list(ctx.checkpoint_dir.rglob("*.pt")) and not list(ctx.checkpoint_dir.rglob("*.pkl"))


def test_training_resumes_from_its_checkpoint(trained, smoke_profile):
    import json

    from adapters.dworldeval.adapter import DWorldEvalAdapter
    from adapters.dworldeval.train import LATER_KEYS

    ctx, first = trained
    # a checkpoint recorded before the levers existed resumes: a missing key had its default's behaviour
    path = ctx.checkpoint_dir / "train_config.json"
    recorded = json.loads(path.read_text())
    path.write_text(json.dumps({k: v for k, v in recorded.items() if k not in LATER_KEYS}))
    more = dataclasses.replace(smoke_profile, models={
        "dworldeval": dataclasses.replace(smoke_profile.model_config("dworldeval"), steps=35)})
    summary = DWorldEvalAdapter.train(dataclasses.replace(ctx, profile=more), show_progress=False)
    assert summary["transformer_steps"] == 35
    # the curve survives the resume (it lives in the checkpoint's meta) and gains the new end
    assert [p["step"] for p in summary["diagnostic_curve"]] == [30, 35]
    assert summary["diagnostic_curve"][0] == first["diagnostic_curve"][0]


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


def test_training_with_every_lever_on_runs_decodes_and_reloads(trained, suite_dataset, smoke_profile, tmp_path):
    """Every lever at once, on the smoke model's tokenizers and token cache (as the ablation runner shares a
    base): the unmerged FAST vocabulary, the copy bias, full masks, changed-cell weights, action dropout with
    guided decoding, the ordinal init; the diagnostic runs every 2 updates and scores the guided condition."""
    import shutil

    from adapters.dworldeval.action_tokenizer import unmerged_vocab_size
    from adapters.dworldeval.adapter import DWorldEvalAdapter
    from adapters.dworldeval.model import DWorldEvalModel
    from adapters.dworldeval.train import train
    from harness.data.reader import DatasetReader

    ctx, _ = trained
    out = tmp_path / "levers"
    out.mkdir()
    shutil.copytree(ctx.checkpoint_dir / "image_tokenizer", out / "image_tokenizer")
    for name in ("token_cache.npz", "text_tokenizer.json"):
        shutil.copy2(ctx.checkpoint_dir / name, out / name)
    cfg = dataclasses.replace(smoke_profile.model_config("dworldeval"), steps=4, checkpoint_every=2,
                              fast_vocab_size=0, copy_bias=True, full_mask_share=0.5, changed_cell_weight=3.0,
                              action_dropout=0.25, guidance_scale=2.0, ordinal_action_init=True,
                              diagnostic_every=2, diagnostic_windows=8)
    summary = train(cfg, suite_dataset, out, "corner", show_progress=False, log=lambda m: None)
    assert summary["transformer_steps"] == 4 and np.isfinite(summary["final_train_loss"])
    assert summary["fast_vocab_size"] == unmerged_vocab_size(cfg.fast_scale, cfg.chunk_max)
    assert summary["fast_max_tokens"] == cfg.chunk_max * 4  # Δ·A tokens: nothing merged
    assert [p["step"] for p in summary["diagnostic_curve"]] == [2, 4]
    assert "own_guided" in summary["diagnostic_curve"][-1] and summary["diagnostic_windows"] == 8
    model = DWorldEvalModel.load(out)
    assert model.net.copy_scale is not None and model.cfg.guidance_scale == 2.0
    outputs = _rollout(DWorldEvalAdapter(model), DatasetReader(suite_dataset), steps=2)
    assert all(np.isfinite(o.progress).all() for o in outputs)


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
    ctx = LoadContext(profile=smoke_profile, dataset_dir=tmp_path / "ds", recipe_hash=reader.recipe_hash,
                      resolution=reader.resolution, views=reader.views, checkpoint_dir=tmp_path / "ckpt")
    with pytest.raises(ConfigError, match="no train episodes.*--episodes"):
        DWorldEvalAdapter.train(ctx, show_progress=False)


# ---- levers (each off in the paper's recipe) and the action diagnostic ---------------------------------------
def test_copy_bias_alone_scores_the_current_code_highest():
    """With the flag on and every other visual logit zeroed, the argmax at a target cell is the current code
    there; without the flag the transformer has no extra parameter (older checkpoints still load)."""
    torch.manual_seed(0)
    assert not any("copy" in k for k in MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2).state_dict())
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2, copy_bias=True).eval()
    assert net.copy_scale.shape == (LAYOUT.views,) and torch.all(net.copy_scale == 1.0)
    with torch.no_grad():
        net.token.weight[VOCAB.image0: VOCAB.image0 + VOCAB.codebook_size] = 0.0  # the tied head reads these
        net.visual_bias.zero_()
    tokens = _fixed_sequences(4)
    vis, _ = net(tokens)
    frames = LAYOUT.views * LAYOUT.frame_tokens
    current = tokens[:, LAYOUT.current_start: LAYOUT.current_start + frames] - VOCAB.image0
    assert torch.equal(vis.argmax(-1), current)
    assert torch.allclose(vis.gather(-1, current[..., None]), torch.ones(4, frames, 1))


def test_full_mask_share_masks_the_whole_target_at_rate_one():
    g = torch.Generator().manual_seed(0)
    tokens = torch.randint(2, VOCAB.size, (32, LAYOUT.length), generator=g)
    noisy, masked, m = corrupt(tokens, LAYOUT.target_start, 0.02, torch.Generator().manual_seed(1), 1.0)
    assert masked.all() and torch.all(m == 1.0) and (noisy[:, LAYOUT.target_start:] == MASK).all()
    # share 0 draws nothing extra: the paper's recipe keeps its masks
    a = corrupt(tokens, LAYOUT.target_start, 0.02, torch.Generator().manual_seed(1))
    b = corrupt(tokens, LAYOUT.target_start, 0.02, torch.Generator().manual_seed(1), 0.0)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    _, masked, m = corrupt(tokens, LAYOUT.target_start, 0.02, torch.Generator().manual_seed(1), 0.5)
    full = m == 1.0  # λ < 1 always, so m = 1 marks the windows drawn for a full mask
    assert 0 < int(full.sum()) < 32 and masked[full].all()


def test_changed_cell_weight_weighs_changed_cells_and_keeps_the_mean():
    from adapters.dworldeval.diffusion import changed_cell_weights

    tokens = _fixed_sequences(4)
    frames = LAYOUT.views * LAYOUT.frame_tokens
    cur = tokens[:, LAYOUT.current_start: LAYOUT.current_start + frames]
    tokens[:, LAYOUT.target_start: LAYOUT.target_start + 3] = cur[:, :3]  # three cells unchanged per window
    changed = cur != tokens[:, LAYOUT.target_start: LAYOUT.target_start + frames]
    assert changed.any() and (~changed).any()
    w = changed_cell_weights(tokens, LAYOUT, VOCAB, 5.0)
    assert float(w.mean()) == pytest.approx(1.0)
    assert torch.allclose(w[changed] / w[~changed].mean(), torch.tensor(5.0))
    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2)
    plain, _ = mdd_loss(net, tokens, 1.0, 2.0, 0.02, torch.Generator().manual_seed(1))
    one, _ = mdd_loss(net, tokens, 1.0, 2.0, 0.02, torch.Generator().manual_seed(1), changed_cell_weight=1.0)
    five, _ = mdd_loss(net, tokens, 1.0, 2.0, 0.02, torch.Generator().manual_seed(1), changed_cell_weight=5.0)
    assert float(plain) == float(one) and float(five) != float(plain)


def test_action_dropout_pads_the_action_segment_only():
    from adapters.dworldeval.diffusion import drop_actions

    tokens = _fixed_sequences(4)
    acts = slice(LAYOUT.action_start, LAYOUT.target_start)
    dropped = drop_actions(tokens, LAYOUT, 1.0, torch.Generator().manual_seed(0))
    assert (dropped[:, acts] == PAD).all()
    rest = torch.ones(LAYOUT.length, dtype=torch.bool)
    rest[acts] = False
    assert torch.equal(dropped[:, rest], tokens[:, rest])  # Δ, history, views and target stay
    assert drop_actions(tokens, LAYOUT, 0.0) is tokens


def test_guidance_scale_one_is_plain_decoding_and_zero_the_unconditional_model():
    from adapters.dworldeval.diffusion import guided_logits

    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2).eval()
    context = _fixed_sequences(3)
    context[:, LAYOUT.target_start:] = MASK
    plain = decode(net, context, steps=4)
    guided = decode(net, context, steps=4, guidance_scale=1.0)
    assert all(torch.equal(a, b) for a, b in zip(plain, guided))
    uncond = context.clone()
    uncond[:, LAYOUT.action_start: LAYOUT.target_start] = PAD
    with torch.no_grad():
        lc, lu = net(context), net(uncond)
        g0, g2 = guided_logits(net, context, 0.0), guided_logits(net, context, 2.0)
    for i in range(2):  # visual, progress
        assert torch.allclose(g0[i], lu[i], atol=1e-5)
        assert torch.allclose(g2[i], 2 * lc[i] - lu[i], atol=1e-4)
    codes, _, _ = decode(net, context, steps=4, guidance_scale=3.0)
    assert codes.shape == plain[0].shape


def test_ordinal_action_init_orders_the_base_symbols_along_one_direction():
    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2)
    before = net.token.weight.detach().clone()
    ids = [VOCAB.action0 + 1 + i for i in range(9)]  # M = 4: integers -4..4; action ids 0 and 10, 11 untouched
    u = net.init_ordinal_actions(ids, torch.Generator().manual_seed(0))
    rows = net.token.weight.detach()[ids]
    proj = rows @ u / u.norm()
    steps = proj.diff()
    assert torch.all(steps > 0) and torch.allclose(steps, steps.mean().expand(8), atol=1e-5)  # evenly spaced
    assert float(u.norm()) == pytest.approx(0.02 * 32 ** 0.5, rel=1e-5)
    assert float(torch.cdist(rows, rows).add(torch.eye(9)).min()) > 0.02  # distinct rows, not collinear
    untouched = [i for i in range(VOCAB.size) if i not in ids]
    assert torch.equal(net.token.weight.detach()[untouched], before[untouched])


def test_config_refuses_out_of_range_levers_by_name():
    from adapters.dworldeval.config import DWorldEvalConfig
    from harness.errors import ConfigError

    for bad, match in [({"full_mask_share": 1.5}, "full_mask_share must be in"),
                       ({"changed_cell_weight": 0.0}, "changed_cell_weight must be > 0"),
                       ({"action_dropout": -0.1}, "action_dropout must be in"),
                       ({"guidance_scale": 2.0}, "guidance_scale must be 1 when action_dropout is 0"),
                       ({"fast_vocab_size": -1}, "fast_vocab_size must be >= 0"),
                       ({"diagnostic_every": -1}, "diagnostic_every must be >= 0")]:
        with pytest.raises(ConfigError, match=match):
            DWorldEvalConfig(**bad)
    assert DWorldEvalConfig(action_dropout=0.1, guidance_scale=2.0).guidance_scale == 2.0


def test_diagnostic_scores_every_condition_and_shuffling_identical_actions_changes_nothing():
    from adapters.dworldeval.diagnostic import condition_inputs, teacher_forced_diagnostic

    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2)
    own = _fixed_sequences(6)
    acts = slice(LAYOUT.action_start, LAYOUT.target_start)
    own[:, acts] = own[0, acts]  # every window has the same actions
    inputs, truth = condition_inputs(own, LAYOUT, VOCAB, [3, 4])
    assert all((x[:, LAYOUT.target_start:] == MASK).all() for x in inputs.values())
    assert (inputs["zeroed"][:, LAYOUT.action_start + 2: LAYOUT.target_start] == PAD).all()
    out = teacher_forced_diagnostic(net, inputs, truth, guidance_scale=1.5, batch=4)
    assert net.training  # the mode is restored
    keys = {"ce_changed", "acc_changed", "ce_unchanged", "acc_unchanged", "ce", "acc", "progress_ce",
            "progress_acc", "changed_share", "predicted_change_share"}
    for name in ("own", "shuffled", "zeroed", "own_guided"):
        assert set(out[name]) == keys and all(np.isfinite(v) for v in out[name].values()), name
    assert out["shuffled"] == out["own"] and out["gap_shuffled_ce_changed"] == 0.0
    assert out["gap_zeroed_ce_changed"] == pytest.approx(out["zeroed"]["ce_changed"] - out["own"]["ce_changed"])
    frames = LAYOUT.views * LAYOUT.frame_tokens
    true_share = (own[:, LAYOUT.target_start: LAYOUT.target_start + frames]
                  != own[:, LAYOUT.current_start: LAYOUT.current_start + frames]).float().mean()
    assert out["own"]["changed_share"] == pytest.approx(float(true_share))
    # different actions per window: the shuffled condition really gives each window another's
    other = _fixed_sequences(6)
    inputs, _ = condition_inputs(other, LAYOUT, VOCAB, [3])
    assert torch.equal(inputs["shuffled"][1:, acts], other[:-1, acts])
    assert torch.equal(inputs["shuffled"][0, acts], other[-1, acts])


def test_the_transformer_init_follows_the_config_seed_alone(trained):
    from adapters.dworldeval.model import DWorldEvalModel

    ctx, _ = trained
    m = DWorldEvalModel.load(ctx.checkpoint_dir, with_weights=False)

    def init(seed):
        torch.rand(7)  # whatever drew from the global RNG before must not matter
        return DWorldEvalModel(dataclasses.replace(m.cfg, seed=seed), m.views, m.history_view, m.resolution, m.image,
                               m.actions, m.text, m.layout.action_len).net.state_dict()

    a, b, c = init(0), init(0), init(1)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["token.weight"], c["token.weight"])


def test_action_broadcast_starts_as_the_paper_model_and_then_reads_the_actions():
    """Zero at initialisation (the same outputs as without the lever), and once its output layer is non-zero
    the target logits change with the action tokens even in a model whose attention never reaches them."""
    torch.manual_seed(0)
    plain = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2).eval()
    torch.manual_seed(0)
    net = MaskedDiffusionTransformer(VOCAB, LAYOUT, 32, 1, 2, action_broadcast=True).eval()
    net.load_state_dict({**net.state_dict(), **plain.state_dict()})
    tokens = _fixed_sequences(4)
    assert torch.allclose(net(tokens)[0], plain(tokens)[0], atol=1e-6)
    other = tokens.clone()
    acts = slice(LAYOUT.action_start, LAYOUT.target_start)
    other[:, acts] = tokens.roll(1, dims=0)[:, acts]
    with torch.no_grad():
        net.action_summary.weight.normal_(std=0.5)
        for layer in net.blocks.layers:  # attention cannot carry the actions: only the summary can
            layer.self_attn.out_proj.weight.zero_()
    assert not torch.allclose(net(tokens)[0], net(other)[0])
    with torch.no_grad():
        net.action_summary.weight.zero_()
    assert torch.allclose(net(tokens)[0], net(other)[0], atol=1e-6)  # with attention cut, nothing else reads them
    assert "action_summary.weight" not in plain.state_dict()


def test_change_tokens_train_decode_onto_the_last_frame_and_bring_their_ceiling(trained, suite_dataset, smoke_profile,
                                                                              tmp_path):
    """target_code "change": the change tokenizer trains after the image tokenizer (shared here), the future views
    are change tokens (their own id range, NULL last), a rollout decodes them onto the session's last frames, and
    the reference row is the change tokenizer's ceiling; the display name says "change tokens"."""
    import shutil

    from adapters import change_coding
    from adapters.dworldeval.adapter import DWorldEvalAdapter
    from adapters.dworldeval.model import DWorldEvalModel
    from adapters.dworldeval.train import train
    from harness.data.reader import DatasetReader

    ctx, _ = trained
    out = tmp_path / "change"
    out.mkdir()
    shutil.copytree(ctx.checkpoint_dir / "image_tokenizer", out / "image_tokenizer")
    cfg = dataclasses.replace(smoke_profile.model_config("dworldeval"), steps=4, checkpoint_every=2,
                              target_code="change", change_tokenizer_steps=6, change_lfq_bits=4, copy_bias=True,
                              diagnostic_every=2, diagnostic_windows=8)
    summary = train(cfg, suite_dataset, out, "corner", show_progress=False, log=lambda m: None)
    assert summary["change_tokenizer"]["steps"] == 6 and set(summary["change_tokenizer"]["per_view"]) == {"corner",
                                                                                                     "gripperPOV"}
    assert summary["transformer_steps"] == 4 and 0 < summary["validation"]["copy_current_acc"] < 1
    model = DWorldEvalModel.load(out)
    v = model.vocab
    assert v.change_size == 2 ** 4 + 1 and v.target0 == v.progress0 + v.progress_size and v.null == 16
    assert model.net.visual_bias.shape == (17,)
    adapter = DWorldEvalAdapter(model, recipe="smoke")
    assert "change tokens" in adapter.display_name and adapter.levers()["target_code"] == "change"
    (row,) = adapter.reference_models()
    assert row.result_key == "tokenized-oracle[change]" and "change tokenizer" in row.display_name
    reader = DatasetReader(suite_dataset)
    outputs = _rollout(adapter, reader, steps=2)
    for o in outputs:
        for view in reader.views:
            assert o.frames[view].shape == (3, 32, 32, 3)
    # the ceiling codes each true frame against its own previous output, NULL cells copied exactly
    tok = model.change
    ref = sorted(reader.episodes(split="test"), key=lambda r: r.episode_id)[0]
    f = reader.load_episode(ref, views=("corner",)).frames["corner"][[0, 4, 8]]
    from harness.suites.base import RolloutOutput

    (derived,) = row.derive([RolloutOutput(frames={"corner": f}, progress=None)])
    prev = f[0]
    for k in (1, 2):
        ids = tok.encode(f[k][None], prev[None])
        assert np.array_equal(derived.frames["corner"][k], tok.decode(ids, prev[None])[0])
        null = change_coding.upsample(ids == tok.null_id, tok.downsample)[0]
        assert np.array_equal(derived.frames["corner"][k][null], prev[null])
        prev = derived.frames["corner"][k]


def test_fsq_codes_and_indices_are_one_grid():
    """FSQ: every index of the ∏ L_k grid decodes to a code whose index is itself again, codes lie on the levels,
    and the rounding passes gradients straight through."""
    from adapters.dworldeval.image_tokenizer import FiniteScalarQuantizer

    q = FiniteScalarQuantizer((7, 5, 3))
    idx = torch.arange(q.codebook_size)
    codes = q.indices_to_codes(idx)
    assert q.codebook_size == 105 and codes.shape == (105, 3) and float(codes.abs().max()) == 1.0
    assert torch.equal(q.codes_to_indices(torch.atanh(codes * 0.999)), idx)
    z = torch.randn(16, 3, requires_grad=True)
    c = q.quantize(z)
    assert torch.equal(q.codes_to_indices(z.detach()), q.codes_to_indices(torch.atanh(c.detach() * 0.999)))
    c.sum().backward()
    assert float(z.grad.abs().sum()) > 0
    with pytest.raises(ValueError, match="odd"):
        FiniteScalarQuantizer((4, 5))


@pytest.mark.parametrize("quantizer", ["lfq", "fsq"])
def test_change_tokenizer_nulls_exactly_the_unchanged_cells_and_copies_them(quantizer):
    from adapters import change_coding
    from adapters.dworldeval.change_tokenizer import ChangeTokenizer, ChangeTokenizerConfig

    torch.manual_seed(0)
    tok = ChangeTokenizer(ChangeTokenizerConfig(channels=(8, 16), lfq_bits=4, quantizer=quantizer,
                                                fsq_levels=(5, 3))).eval()
    rng = np.random.default_rng(0)
    ref = rng.integers(0, 256, (2, 16, 16, 3), dtype=np.uint8)
    target = ref.copy()
    target[0, 0:3, 0:3] = 255 - target[0, 0:3, 0:3]  # cell (0, 0) of the 4-pixel grid changes
    target[1, 9, 13, 1] = np.uint8((int(ref[1, 9, 13, 1]) + 2) % 256)  # 2 levels (or a wrap): see below
    ids = tok.encode(target, ref)
    visible = change_coding.cells_of(change_coding.changed_pixels(ref, target), 4)
    assert np.array_equal(ids != tok.null_id, visible)
    out = tok.decode(ids, ref)
    gate = change_coding.upsample(visible, 4)
    assert np.array_equal(out[~gate], ref[~gate])
    with pytest.raises(ValueError, match="NULL"):
        tok.decode(np.full((2, 4, 4), tok.null_id + 1), ref)
    with pytest.raises(ValueError, match="uint8"):
        tok.encode(target.astype(np.float32), ref)
    frames = [torch.from_numpy(x).permute(0, 3, 1, 2).float() / 127.5 - 1 for x in (ref, target, target)]
    loss, stats = tok.train().training_loss(frames)
    assert torch.isfinite(loss) and 0 < stats["coded_share"] < 1


def test_the_paper_recipe_has_no_levers_and_quick_names_each_of_its_own():
    from adapters.dworldeval.config import DWorldEvalConfig, lever_labels
    from harness.config import load_profile

    assert lever_labels(DWorldEvalConfig()) == {}
    assert lever_labels(load_profile("paper").model_config("dworldeval")) == {}  # the paper profile is the paper's
    quick = lever_labels(load_profile("quick").model_config("dworldeval"))
    assert {"target_code", "copy_bias", "action_broadcast", "guidance_scale", "decode_steps"} <= set(quick)
    assert quick["target_code"] == "change tokens" and quick["copy_bias"] == "NULL bias"
    assert quick["guidance_scale"] == "guidance 2" and quick["chunk_min"] == "Δ = 4"
