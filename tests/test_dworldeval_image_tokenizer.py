"""The dWorldEval image tokenizer (MAGVIT-v2-style, lookup-free quantization; paper Sec. 3.2.1-3.2.2)."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from adapters.dworldeval.image_tokenizer import (
    CONFIG_FILE,
    OPTIM_FILE,
    SUMMARY_FILE,
    WEIGHTS_FILE,
    ImageTokenizer,
    ImageTokenizerConfig,
    LookupFreeQuantizer,
    downsample_frames,
    train_image_tokenizer,
)
from harness.errors import CheckpointError
from metrics import psnr

@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Tiny models gain nothing from a second thread, and on a shared 2-core machine OpenMP's spinning threads
    make them several times slower (measured); restore the setting for the rest of the session."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


TINY = ImageTokenizerConfig(channels=(8, 16), lfq_bits=6, batch_size=8, lr=3e-3, seed=0)


def _squares(n=6, res=32, seed=0) -> np.ndarray:
    """uint8 (n, res, res, 3): one coloured square on a grey background per frame."""
    rng = np.random.default_rng(seed)
    out = np.full((n, res, res, 3), 128, np.uint8)
    for i in range(n):
        s = int(rng.integers(res // 4, res // 2))
        y, x = rng.integers(0, res - s, 2)
        out[i, y:y + s, x:x + s] = rng.integers(0, 256, 3)
    return out


class _FakeReader:
    """The subset of ``DatasetReader`` the trainer uses, over in-memory synthetic episodes."""

    def __init__(self, frames: np.ndarray, views=("corner",)):
        from harness.data.reader import Episode, EpisodeRef

        self.resolution, self.views = frames.shape[1], tuple(views)
        T = len(frames) - 1
        self._eps = {}
        for split in ("train", "test"):
            ref = EpisodeRef(f"syn/{split}", "syn", 0, 0, "expert", 0.0, split, True, T, "none")
            self._eps[ref.episode_id] = Episode(ref, "", {v: frames for v in views}, np.zeros((T, 4), np.float32),
                                                np.zeros((T + 1, 1)), np.zeros((T + 1, 1)),
                                                np.zeros(T + 1, np.float32), np.zeros(T + 1, bool))

    def episodes(self, split=None):
        return [e.ref for e in self._eps.values() if split is None or e.ref.split == split]

    def load_episode(self, ref, views=None):
        return self._eps[ref.episode_id]


# ---- LFQ -------------------------------------------------------------------------------------------------------
def test_lfq_indices_codes_and_straight_through():
    q = LookupFreeQuantizer(6).train()
    z = torch.randn(3, 6, 4, 5, requires_grad=True)
    qz, idx, losses = q(z)
    assert idx.dtype == torch.long and idx.shape == (3, 4, 5)
    assert int(idx.min()) >= 0 and int(idx.max()) < 2**6
    assert set(torch.unique(qz.detach()).tolist()) <= {-1.0, 1.0}
    codes = q.indices_to_codes(idx)  # (b, h, w, d)
    assert torch.equal(codes.permute(0, 3, 1, 2), qz.detach())
    # bit k of the index is channel k's sign
    assert torch.equal((idx >> 2) & 1, (z[:, 2] > 0).long())
    (qz * torch.arange(6.0).reshape(1, 6, 1, 1)).sum().backward()
    assert torch.allclose(z.grad, torch.arange(6.0).reshape(1, 6, 1, 1).expand_as(z))  # identity gradient
    assert set(losses) == {"commitment", "entropy"} and all(torch.isfinite(v) for v in losses.values())


def test_lfq_entropy_lower_for_uniform_usage_than_collapse():
    q = LookupFreeQuantizer(4)
    all_codes = q.indices_to_codes(torch.arange(16)) * 0.9  # every code once, confidently
    collapsed = all_codes[:1].expand(16, 4).clone()  # one code for every position
    assert float(q.entropy_loss(all_codes)) < float(q.entropy_loss(collapsed)) - 2.0
    assert float(q.entropy_loss(all_codes)) == pytest.approx(-np.log(16), abs=1e-3)


def test_lfq_entropy_matches_explicit_softmax_over_codes():
    from adapters.dworldeval.image_tokenizer import ENTROPY_TEMPERATURE

    q = LookupFreeQuantizer(5)
    z = torch.randn(40, 5, dtype=torch.float64) * 0.01  # near 0, where the soft assignment is not one-hot
    codes = q.indices_to_codes(torch.arange(32)).double()
    p = (-torch.cdist(z, codes).square() / ENTROPY_TEMPERATURE).softmax(-1)  # (m, n), the definition
    h = lambda p: -(p * p.clamp_min(1e-12).log()).sum(-1)  # noqa: E731
    assert float(q.entropy_loss(z)) == pytest.approx(float(h(p).mean() - h(p.mean(0))), rel=1e-6)
    assert torch.isfinite(LookupFreeQuantizer(14).entropy_loss(torch.randn(8, 14)))  # product-of-marginals path


def test_lfq_rejects_bad_input():
    q = LookupFreeQuantizer(4)
    with pytest.raises(ValueError, match="z: expected"):
        q(torch.zeros(1, 3, 2, 2))
    with pytest.raises(ValueError, match="indices: expected values in"):
        q.indices_to_codes(torch.tensor([16]))


# ---- model shapes, downsampling, config ------------------------------------------------------------------------
def test_encode_decode_shapes_default_config():
    m = ImageTokenizer().eval()
    assert m.downsample == 8 and m.codebook_size == 1024
    assert m.tokens_shape(64) == (8, 8) and m.tokens_shape(32) == (4, 4)
    for res, tok in ((64, 8), (32, 4)):
        frames = np.random.default_rng(0).integers(0, 256, (3, res, res, 3), dtype=np.uint8)
        idx = m.encode(frames)
        assert idx.dtype == torch.long and idx.shape == (3, tok, tok)
        assert torch.equal(idx, m.encode(torch.from_numpy(frames)))
        out = m.decode(idx)
        assert out.dtype == np.uint8 and out.shape == (3, res, res, 3)
    with pytest.raises(ValueError, match="resolution: expected multiples"):
        m.tokens_shape(60)
    with pytest.raises(ValueError, match="frames: expected uint8"):
        m.encode(np.zeros((1, 64, 64, 3), np.float32))


def test_downsample_frames_area_average():
    f = np.zeros((1, 4, 4, 3), np.uint8)
    f[0, :2, :2] = 255
    f[0, 2:, 2:, 0] = [[1, 2], [2, 2]]  # mean 1.75 rounds to 2
    out = downsample_frames(f, 2)
    assert out.dtype == np.uint8 and out.shape == (1, 2, 2, 3)
    assert out[0, 0, 0].tolist() == [255, 255, 255] and out[0, 1, 1].tolist() == [2, 0, 0]
    assert downsample_frames(f, 4) is f
    with pytest.raises(ValueError, match="resolution: expected an integer factor"):
        downsample_frames(f, 3)


def test_config_json_round_trip_and_unknown_keys():
    cfg = ImageTokenizerConfig(channels=(8, 16), lfq_bits=6)
    assert ImageTokenizerConfig.from_json(json.loads(json.dumps(cfg.to_json()))) == cfg
    with pytest.raises(ValueError, match="unknown keys"):
        ImageTokenizerConfig.from_json({**cfg.to_json(), "codebook": 3})
    with pytest.raises(ValueError, match="channels"):
        ImageTokenizerConfig(channels=())


# ---- training ----------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def overfit(tmp_path_factory):
    """A tiny tokenizer trained 150 steps on 6 synthetic frames, and the untrained one of the same seed."""
    frames = _squares()
    out = tmp_path_factory.mktemp("overfit")
    summary = train_image_tokenizer(_FakeReader(frames), dataclasses.replace(TINY, steps=150), out, ("corner",),
                                    show_progress=False, log=lambda *_: None)
    torch.manual_seed(0)
    return frames, out, summary, ImageTokenizer(TINY).eval()


def test_tiny_tokenizer_overfits_synthetic_frames(overfit):
    frames, out, summary, untrained = overfit
    trained = ImageTokenizer.load(out)
    before = psnr(frames, untrained.decode(untrained.encode(frames))).mean()
    after = psnr(frames, trained.decode(trained.encode(frames))).mean()
    assert after > before + 5.0, (before, after)
    assert summary["steps"] == 150 and summary["stopped"] == "steps"
    assert summary["test_psnr_db"] == pytest.approx(after, abs=1e-6)  # test split = the same frames here


def test_save_load_identical_codes_and_decodes(overfit, tmp_path):
    frames, out, _, _ = overfit
    a = ImageTokenizer.load(out)
    a.save(tmp_path)
    b = ImageTokenizer.load(tmp_path)
    assert b.training_state["step"] == 150
    ia, ib = a.encode(frames), b.encode(frames)
    assert torch.equal(ia, ib)
    assert np.array_equal(a.decode(ia), b.decode(ib))
    assert not list(tmp_path.glob("*.tmp"))


def test_resume_after_kill_matches_straight_run(tmp_path, monkeypatch):
    import adapters.dworldeval.image_tokenizer as it

    reader, quiet, cfg = _FakeReader(_squares()), (lambda *_: None), dataclasses.replace(TINY, steps=40)
    real = it._checkpoint

    def kill_at_20(model, opt, out_dir, step, *rest):
        real(model, opt, out_dir, step, *rest)
        if step == 20:
            raise KeyboardInterrupt  # a kill right after the step-20 checkpoint

    monkeypatch.setattr(it, "CHECKPOINT_EVERY", 20)
    monkeypatch.setattr(it, "_checkpoint", kill_at_20)
    with pytest.raises(KeyboardInterrupt):
        train_image_tokenizer(reader, cfg, tmp_path / "r", ("corner",), show_progress=False, log=quiet)
    monkeypatch.setattr(it, "_checkpoint", real)
    logs = []
    s = train_image_tokenizer(reader, cfg, tmp_path / "r", ("corner",), show_progress=False, log=logs.append)
    assert s["steps"] == 40 and any("resuming from step 20" in m for m in logs)
    straight = train_image_tokenizer(reader, cfg, tmp_path / "s", ("corner",), show_progress=False, log=quiet)
    assert straight["final_loss"] == s["final_loss"]  # bit-identical: weights, AdamW state and RNG restored
    wa, wb = ImageTokenizer.load(tmp_path / "r").state_dict(), ImageTokenizer.load(tmp_path / "s").state_dict()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_checkpoint_faults_are_checkpoint_errors_naming_the_file(overfit, tmp_path):
    """One checkpoint module for the tokenizer and the transformer: a missing, corrupt or half-written checkpoint
    is a CheckpointError naming the file, and a resume continues from exactly what was saved."""
    import shutil

    from harness.checkpoints import load_checkpoint, save_checkpoint

    _, out, _, _ = overfit
    with pytest.raises(CheckpointError, match=f"{CONFIG_FILE}: missing"):
        ImageTokenizer.load(tmp_path / "nowhere")
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    (bad / CONFIG_FILE).write_text("{not json")
    with pytest.raises(CheckpointError, match=f"{CONFIG_FILE}: not valid JSON"):
        ImageTokenizer.load(bad)
    shutil.copy(out / CONFIG_FILE, bad / CONFIG_FILE)
    (bad / WEIGHTS_FILE).write_bytes(b"\0" * 16)
    with pytest.raises(CheckpointError, match=f"{WEIGHTS_FILE}: not a readable safetensors file"):
        ImageTokenizer.load(bad)
    doc = json.loads((out / CONFIG_FILE).read_text())
    (bad / CONFIG_FILE).write_text(json.dumps({**doc, "format_version": 99}))
    with pytest.raises(CheckpointError, match="format_version 99"):
        ImageTokenizer.load(bad)

    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-2)
    net(torch.ones(4, 3)).sum().backward()
    opt.step()
    save_checkpoint(tmp_path / "a", "net", net, opt, {"losses": [1.0]}, step=1)
    save_checkpoint(tmp_path / "b", "net", net, opt, {"losses": [1.0]}, step=2)
    again = torch.nn.Linear(3, 2)
    again_opt = torch.optim.AdamW(again.parameters(), lr=1e-2)
    meta = load_checkpoint(tmp_path / "a", "net", again, again_opt)
    assert meta["step"] == 1 and meta["losses"] == [1.0] and torch.equal(again.weight, net.weight)
    assert torch.equal(again_opt.state_dict()["state"][0]["exp_avg"], opt.state_dict()["state"][0]["exp_avg"])
    # a kill between the renames: the step-2 weights beside the step-1 meta
    shutil.copy(tmp_path / "b" / "net.safetensors", tmp_path / "a" / "net.safetensors")
    with pytest.raises(CheckpointError, match="net.safetensors: saved at step 2, but net.json is at step 1 "
                                              ".*interrupted"):
        load_checkpoint(tmp_path / "a", "net", again)
    with pytest.raises(CheckpointError, match="net.safetensors: does not fit this Linear"):
        load_checkpoint(tmp_path / "b", "net", torch.nn.Linear(3, 5))
    (tmp_path / "b" / "net.optim.safetensors").unlink()
    with pytest.raises(CheckpointError, match="net.optim.safetensors: missing"):
        load_checkpoint(tmp_path / "b", "net", again, again_opt)


def test_resume_with_more_steps_and_config_mismatch(tmp_path):
    reader, quiet, cfg = _FakeReader(_squares()), (lambda *_: None), dataclasses.replace(TINY, steps=20)
    assert train_image_tokenizer(reader, cfg, tmp_path, ("corner",), show_progress=False, log=quiet)["steps"] == 20
    s = train_image_tokenizer(reader, dataclasses.replace(cfg, steps=40), tmp_path, ("corner",),
                              show_progress=False, log=quiet)
    assert s["steps"] == 40 and np.isfinite(s["final_loss"]["total"])
    with pytest.raises(CheckpointError, match="differs from the checkpoint"):
        train_image_tokenizer(reader, dataclasses.replace(cfg, lr=1e-2), tmp_path, ("corner",),
                              show_progress=False, log=quiet)


def test_time_budget_stops_early(tmp_path):
    s = train_image_tokenizer(_FakeReader(_squares()), dataclasses.replace(TINY, steps=10_000), tmp_path,
                              ("corner",), show_progress=False, time_budget_s=0.5, log=lambda *_: None)
    assert s["stopped"] == "time_budget" and 0 < s["steps"] < 10_000
    assert json.loads((tmp_path / CONFIG_FILE).read_text())["training"]["step"] == s["steps"]


def test_train_on_generated_dataset(smoke_dataset, tmp_path):
    from harness.data.reader import DatasetReader

    root, _ = smoke_dataset
    reader = DatasetReader(root)
    cfg = dataclasses.replace(TINY, steps=30)  # 2 stages: 32² -> 8x8 tokens, 16² history -> 4x4
    s = train_image_tokenizer(reader, cfg, tmp_path, ("corner", "gripperPOV"), history_view="corner",
                              history_resolution=16, show_progress=False, log=lambda *_: None)
    for key in ("steps", "seconds", "params", "stopped", "test_psnr_db", "test_lpips", "lpips_metric",
                "codebook_usage", "per_view"):
        assert key in s, key
    assert s["steps"] == 30 and s["params"] > 0 and 0 < s["codebook_usage"] <= 1
    assert s["lpips_metric"].startswith("lpips[alex")
    assert set(s["per_view"]) == {"corner", "gripperPOV", "corner@16"}
    assert s["per_view"]["corner@16"]["lpips"] is None  # below AlexNet's 31-pixel minimum
    for name in (WEIGHTS_FILE, CONFIG_FILE, OPTIM_FILE, SUMMARY_FILE):
        assert (tmp_path / name).is_file(), name
    assert json.loads((tmp_path / SUMMARY_FILE).read_text())["steps"] == 30
    reader.close()
