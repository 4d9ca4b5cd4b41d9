"""Training a latent video-diffusion baseline on a harness dataset: the shared VAE, latents, then the denoiser.

Every stage resumes: the VAE is the dataset's shared one (trained by the first baseline, ``shared_vae.py``),
the latents of every training/validation frame are computed once per VAE weights (``latent_cache.npz`` in
``shared_vae.latents_dir``, the same for every baseline holding that VAE; rebuilt when missing or incomplete),
and the denoiser continues from its last checkpoint.

A window (training and validation alike): an episode, Δ ~ U{chunk_min..chunk_max}, t ~ U{0..T−Δ}; frames
t − kΔ for the history offsets k (before the start: o_0, as the first frames of a session), o_t and the target
o_{t+Δ}; with probability ``history_dropout`` every history frame is o_t (what ``without_memory`` feeds). Each
frame's incoming chunk a[i−Δ : i] is known where i ≥ Δ and the frame is not a stand-in; only a
diffusion-forcing design conditions history frames on theirs. A pose-conditioned design (Ctrl-World) gives every
context frame its recorded pose and the target the pose its chunk leads to by the fitted pose step (what a rollout
gives it: ``model.PoseModel``); with ``current_noise_max`` / ``history_noise_std`` the context frames are noised in
training, each told its level (Ctrl-World's augmentation; clean at sampling).

Every ``diagnostic_every`` updates (and at the end) the denoising loss on fixed validation windows is measured
with each window's own, another window's and no actions, at fixed noise levels: ``action_gap`` (shuffled −
own) above 0 says the target's prediction uses its actions (the same question the sensitivity suite asks of
the decoded frames).

Everything runs on ``device`` (``train(..., device=...)``): the VAE encodes the cache there, each batch of windows
is assembled on the host and sent over once, and the noise and levels of every update are drawn there from a
generator for it (``harness.compute.device_generator``). ``training_step`` is one update on a batch of tensors,
without the dataset and without waiting on the device (the tests run it on ``meta``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from adapters.latent_diffusion.config import LATER_KEYS, RESUMABLE_KEYS, Design, LatentVideoConfig
from adapters.latent_diffusion.model import DENOISER, DENOISER_EMA, MODEL_JSON, LatentVideoModel, PoseModel, words
from adapters.latent_diffusion.shared_vae import VAE_DIR, ensure_vae, latents_dir
from adapters.latent_diffusion.vae import ConvVAE
from harness.checkpoints import exists, load_checkpoint, save_checkpoint, write_json
from harness.compute import device_generator
from harness.data.reader import DatasetReader
from harness.errors import CheckpointError, ConfigError
from harness.schedule import budget_fraction, warmup_cosine
from harness.training import config_changes

LATENT_CACHE = "latent_cache.npz"
TRAIN_CONFIG = "train_config.json"
DIAGNOSTIC_EVERY = 300
DIAGNOSTIC_WINDOWS = 64


class LatentCache:
    """Scaled VAE latents float16 (T+1, V, c, h, w) and actions (T, A) of every episode, computed once."""

    def __init__(self, model: LatentVideoModel, reader: DatasetReader, refs, path: Path, log) -> None:
        if path.exists():
            with np.load(path, allow_pickle=False) as z:
                self.arrays = {k: z[k] for k in z.files}
            if all(f"{r.episode_id}|z" in self.arrays for r in refs):
                return
        log(f"{model.name}: encoding {len(refs)} episodes into {path.name}")
        arrays = {}
        for ref in refs:
            ep = reader.load_episode(ref, views=model.views)
            arrays[f"{ref.episode_id}|z"] = model.encode_frames(ep.frames).cpu().numpy().astype(np.float16)
            arrays[f"{ref.episode_id}|a"] = ep.actions.astype(np.float32)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **arrays)
        tmp.replace(path)
        self.arrays = arrays

    def latents(self, episode_id: str) -> np.ndarray:
        return self.arrays[f"{episode_id}|z"]

    def actions(self, episode_id: str) -> np.ndarray:
        return self.arrays[f"{episode_id}|a"]


def change_scale(cache: LatentCache, refs, chunk_min: int, chunk_max: int) -> float:
    """1 / std of the latent changes z_{t+Δ} − z_t over the training episodes (every t, every Δ in range), so
    the denoiser of a change-predicting model sees unit-variance targets, as ``latent_scale`` does for frames."""
    sq, n = 0.0, 0
    for r in refs:
        lat = cache.latents(r.episode_id).astype(np.float64)
        for d in range(chunk_min, chunk_max + 1):
            if len(lat) > d:
                diff = lat[d:] - lat[:-d]
                sq, n = sq + float((diff ** 2).sum()), n + diff.size
    return float(1.0 / max(np.sqrt(sq / max(n, 1)), 1e-6))


def sample_windows(cfg: LatentVideoConfig, refs, rng: np.random.Generator, n: int, chunk: int | None = None,
                   history_dropout: float | None = None) -> list[tuple[str, int, int, bool]]:
    """``n`` windows (episode id, Δ, t, history kept)."""
    p = cfg.history_dropout if history_dropout is None else history_dropout
    out = []
    for _ in range(n):
        ref = refs[rng.integers(len(refs))]
        d = min(int(chunk or rng.integers(cfg.chunk_min, cfg.chunk_max + 1)), ref.length)
        out.append((ref.episode_id, d, int(rng.integers(0, ref.length - d + 1)), not rng.random() < p))
    return out


def window_batch(model: LatentVideoModel, cache: LatentCache, texts: dict, windows,
                 poses: dict | None = None) -> dict[str, torch.Tensor]:
    """Tensors of ``windows`` on the model's device: latents (b, f, V, c, h, w), actions (b, f, k, a), steps_mask
    (b, k), has_action (b, f), text (b, l); for a pose-conditioned design also pose (b, f, p), normalised, from
    ``poses`` {episode id: the robot's recorded poses (T+1, p)}."""
    cfg = model.cfg
    pm = model.pose_model
    if pm is not None and poses is None:
        raise ValueError(f"{model.name}: a pose-conditioned design's windows need the episodes' poses")
    z, acts, masks, has, text, pose = [], [], [], [], [], []
    for ep, d, t, keep in windows:
        lat, a = cache.latents(ep), cache.actions(ep)
        idx = [t - k * d for k in sorted(cfg.history_offsets, reverse=True)] if keep else [t] * len(cfg.history_offsets)
        real = [i >= 0 and keep for i in idx] + [True, True]
        idx = [max(i, 0) for i in idx] + [t, t + d]
        frames = lat[idx].astype(np.float32)
        if cfg.predict == "change":  # the target is its change from o_t, at unit variance
            frames[-1] = (frames[-1] - frames[-2]) * model.change_scale
        z.append(frames)
        chunks = [a[i - d: i] if (i >= d and r) else np.zeros((d, a.shape[1]), np.float32)
                  for i, r in zip(idx, real)]
        arr, mask = model.action_array(chunks)
        acts.append(arr)
        masks.append(mask[0])
        h = [i >= d and r for i, r in zip(idx, real)]
        if not model.design.diffusion_forcing:  # only the target is conditioned on its chunk
            h = [False] * len(idx)
        h[-1] = True
        has.append(h)
        text.append(texts[ep])
        if pm is not None:  # recorded poses of the context; the target's from its chunk, as in a rollout
            p = poses[ep]
            target = pm.advance(p[t][None], a[t: t + d][None])[0]
            pose.append(pm.normalise(np.concatenate([p[idx[:-1]], target[None]])))
    batch = {"z": torch.from_numpy(np.stack(z).astype(np.float32)), "actions": torch.from_numpy(np.stack(acts)),
             "steps_mask": torch.from_numpy(np.stack(masks)), "has_action": torch.tensor(has),
             "text": torch.from_numpy(np.stack(text))}
    if pm is not None:
        batch["pose"] = torch.from_numpy(np.stack(pose))
    device = model.device
    return {k: v.to(device) for k, v in batch.items()}


def denoising_loss(model: LatentVideoModel, batch: dict, gen: torch.Generator, action_dropout: float = 0.0,
                   level: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared error of the objective's target: on every frame at independent levels (diffusion forcing),
    else on the target frame with clean context. ``level``: fixed levels of the noised frames (validation). The
    batch on the model's device, ``gen`` a generator for it."""
    obj, design, cfg = model.objective, model.design, model.cfg
    z = batch["z"]
    b, f = z.shape[:2]
    dev = z.device
    noise = torch.randn(z.shape, generator=gen, device=dev)
    if design.diffusion_forcing:
        lv = obj.sample_level((b, f), gen, dev) if level is None else level.expand(b, f)
    else:
        lv = torch.full((b, f), float(obj.clean_level), device=dev)
        lv[:, -1] = obj.sample_level((b,), gen, dev) if level is None else level.reshape(-1).expand(b)
        noise[:, :-1] = 0.0
        if level is None and (cfg.current_noise_max or cfg.history_noise_std):  # Ctrl-World's augmentation (EDM σ)
            lv[:, -2] = torch.rand(b, generator=gen, device=dev) * cfg.current_noise_max
            lv[:, :-2] = torch.randn((b, f - 2), generator=gen, device=dev).abs() * cfg.history_noise_std
            noise[:, :-1] = torch.randn((b, f - 1, *z.shape[2:]), generator=gen, device=dev)
    has = batch["has_action"]
    if action_dropout:
        drop = torch.rand(b, generator=gen, device=dev) < action_dropout
        has = has & ~drop[:, None]
    x = obj.corrupt(z, noise, lv)
    pred = model.predict(x, lv, batch["actions"], batch["steps_mask"], has, batch["text"], batch.get("pose"))
    if not design.diffusion_forcing:  # the target alone (a clean frame's target is undefined under EDM)
        return (pred[:, -1] - obj.target(z[:, -1:], noise[:, -1:], lv[:, -1:])[:, 0]).pow(2).mean()
    return (pred - obj.target(z, noise, lv)).pow(2).mean()


def training_step(model: LatentVideoModel, opt: torch.optim.Optimizer, batch: dict, gen: torch.Generator,
                  action_dropout: float = 0.0) -> dict[str, torch.Tensor]:
    """One AdamW update of the denoiser on ``batch`` (``window_batch``'s tensors, on the model's device): the
    denoising loss, its gradients clipped to norm 1, the step. Returns the loss and the gradient norm before
    clipping as device tensors: nothing here waits on the device (the caller reads them as floats)."""
    loss = denoising_loss(model, batch, gen, action_dropout)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(model.net.parameters(), 1.0)
    opt.step()
    return {"loss": loss.detach(), "grad_norm": grad_norm}


class WeightEMA:
    """An exponential moving average of a network's weights, kept as a copy of the network (saved and loaded
    like it). The decay warms up as min(decay, (1 + step) / (10 + step)), so the first updates are not
    dominated by the initial weights."""

    def __init__(self, net: torch.nn.Module, decay: float) -> None:
        import copy

        self.decay = float(decay)
        self.net = copy.deepcopy(net).eval().requires_grad_(False)

    @torch.no_grad()
    def update(self, net: torch.nn.Module, step: int) -> None:
        d = min(self.decay, (1 + step) / (10 + step))
        for avg, p in zip(self.net.parameters(), net.parameters()):
            avg.lerp_(p.detach(), 1.0 - d)
        for avg, b in zip(self.net.buffers(), net.buffers()):
            avg.copy_(b)


class ActionDiagnostic:
    """Teacher-forced target loss under own / shuffled (another window's) / no actions, fixed windows, noise
    and levels (a few mid-range levels, where the actions decide what the target looks like)."""

    def __init__(self, model: LatentVideoModel, batch: dict, seed: int = 1234) -> None:
        self.model, self.batch = model, batch
        b, dev = batch["z"].shape[0], batch["z"].device
        gen = device_generator(dev, seed)
        self.level = model.objective.sample_level((b,), gen, dev)
        self.seed = seed
        self.perm = torch.roll(torch.arange(b, device=dev), 1)

    @torch.no_grad()
    def __call__(self, step: int, seconds: float) -> dict:
        model, batch = self.model, self.batch
        was = model.net.training
        model.net.eval()
        out = {"step": step, "seconds": round(seconds, 1)}
        shuffled = {**batch, "actions": batch["actions"][self.perm]}
        if "pose" in batch:  # the target's pose follows its chunk: the other window's pose step from this o_t
            pose = batch["pose"].clone()
            pose[:, -1] = pose[:, -2] + (batch["pose"][:, -1] - batch["pose"][:, -2])[self.perm]
            shuffled["pose"] = pose
        none = {**batch, "has_action": torch.zeros_like(batch["has_action"])}
        for name, b in (("own", batch), ("shuffled", shuffled), ("none", none)):
            out[f"loss_{name}"] = float(self._target_loss(b))
        out["action_gap"] = out["loss_shuffled"] - out["loss_own"]
        model.net.train(was)
        return out

    def _target_loss(self, batch):
        # the target frame only, context clean, whatever the design trains on
        obj, model = self.model.objective, self.model
        z = batch["z"]
        b, f = z.shape[:2]
        gen = device_generator(z.device, self.seed)
        noise = torch.randn(z.shape, generator=gen, device=z.device)
        noise[:, :-1] = 0.0
        lv = torch.full((b, f), float(obj.clean_level), device=z.device)
        lv[:, -1] = self.level
        pred = model.predict(obj.corrupt(z, noise, lv), lv, batch["actions"], batch["steps_mask"],
                             batch["has_action"], batch["text"], batch.get("pose"))
        return (pred[:, -1] - obj.target(z[:, -1:], noise[:, -1:], lv[:, -1:])[:, 0]).pow(2).mean()


def check_resumable_config(cfg: LatentVideoConfig, out: Path, resume: bool, name: str) -> None:
    path = out / TRAIN_CONFIG
    current = json.loads(json.dumps(cfg.to_json()))
    if resume and path.exists():
        recorded = {**LATER_KEYS, **json.loads(path.read_text())}
        detail = config_changes(current, recorded, RESUMABLE_KEYS)
        if detail:
            raise CheckpointError(f"{out}: this checkpoint was trained with other [models.{name}] values ({detail}); "
                                  "delete the directory to train under the new ones")
        return
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(current, indent=1) + "\n")


def train(name: str, cfg: LatentVideoConfig, design: Design, dataset_dir: Path, out: Path, profile: str,
          resume: bool = True, show_progress: bool = True, log=print, device: str = "cpu") -> dict:
    """Train ``name`` into ``out`` on ``device`` (each stage resumes); returns the summary also written to
    train_summary.json."""
    from tqdm import tqdm

    t_all = time.time()
    out = Path(out)
    check_resumable_config(cfg, out, resume, name)
    reader = DatasetReader(dataset_dir, verify=False)
    train_refs = reader.episodes(split="train")
    if not train_refs:
        raise ConfigError(f"{name}: dataset {dataset_dir} has no train episodes; generate more episodes a task")
    val_refs = reader.episodes(split="val") or reader.episodes(split="test")
    summary: dict = {"vae": ensure_vae(reader, cfg.vae_config(), profile, out, show_progress, log, device)}
    vae = ConvVAE.load(out / VAE_DIR, device=device)

    episodes = {r.episode_id: reader.load_episode(r, views=()) for r in train_refs + val_refs}
    train_actions = np.concatenate([episodes[r.episode_id].actions for r in train_refs])
    vocabulary = sorted({w for e in episodes.values() for w in words(e.instruction)})
    pose_model, poses = None, None
    if design.pose:  # the robot's own columns of the proprio, and the pose step fitted on the training episodes
        from harness.envs import env_backend_class

        columns = env_backend_class(reader.config["env"]).robot_state_columns(
            episodes[train_refs[0].episode_id].proprio.shape[1])
        pose_model = PoseModel.fit([episodes[r.episode_id] for r in train_refs], columns, cfg.chunk_min,
                                   cfg.chunk_max)
    model = LatentVideoModel(name, cfg, design, reader.views, reader.resolution, vae, vocabulary,
                             train_actions.mean(0), train_actions.std(0), pose_model)
    recorded_change_scale = None
    if resume and (out / MODEL_JSON).exists():  # the recorded statistics and vocabulary win on a resume
        recorded = json.loads((out / MODEL_JSON).read_text())
        if design.pose and "pose_model" in recorded:
            pose_model = PoseModel.from_json(recorded["pose_model"])
        model = LatentVideoModel(name, cfg, design, reader.views, reader.resolution, vae, recorded["vocabulary"],
                                 np.array(recorded["action_mean"]), np.array(recorded["action_std"]), pose_model)
        recorded_change_scale = recorded.get("change_scale")
    if pose_model is not None:
        poses = {ep: pose_model.pose_of(e.proprio) for ep, e in episodes.items()}
        summary["pose_model"] = {"columns": list(pose_model.columns), "fit_r2": pose_model.fit_r2}
    model.to(device)  # initialised on the CPU (the same weights on every device), trained there
    write_json(out / MODEL_JSON, model.meta())
    t0 = time.time()
    cache = LatentCache(model, reader, train_refs + [r for r in val_refs if r not in train_refs],
                        latents_dir(profile, reader.recipe_hash, out / VAE_DIR) / LATENT_CACHE, log)
    summary["encode_seconds"] = round(time.time() - t0, 1)
    if cfg.predict == "change":  # measured once; a resume keeps the recorded one
        model.change_scale = float(recorded_change_scale or change_scale(cache, train_refs, cfg.chunk_min,
                                                                         cfg.chunk_max))
        write_json(out / MODEL_JSON, model.meta())
        summary["change_scale"] = model.change_scale
    texts = {ep: model.encode_text(e.instruction) for ep, e in episodes.items()}
    fixed = window_batch(model, cache, texts, sample_windows(cfg, val_refs, np.random.default_rng(7),
                                                             DIAGNOSTIC_WINDOWS, chunk=cfg.chunk_max,
                                                             history_dropout=0.0), poses)
    diagnostic = ActionDiagnostic(model, fixed)

    net = model.net
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, betas=(0.9, 0.99))
    step, losses, seconds_before, curve = 0, [], 0.0, []
    if resume and exists(out, DENOISER):
        meta = load_checkpoint(out, DENOISER, net, opt)
        step, losses, seconds_before = meta["step"], meta.get("losses", []), meta.get("seconds", 0.0)
        curve = meta.get("diagnostic_curve", [])
        log(f"{name}: resuming the denoiser at step {step}")
    ema = WeightEMA(net, cfg.ema_decay) if cfg.ema_decay > 0 else None
    if ema is not None and resume and exists(out, DENOISER_EMA):
        load_checkpoint(out, DENOISER_EMA, ema.net)
    rng = np.random.default_rng([cfg.seed, step])
    gen = device_generator(device, cfg.seed + step)
    t0, stop = time.time(), "steps"

    def meta_now() -> dict:
        return {"losses": losses, "seconds": seconds_before + time.time() - t0, "diagnostic_curve": curve}

    bar = tqdm(total=cfg.steps, initial=step, desc=f"{name} denoiser", disable=not show_progress)
    net.train()
    while step < cfg.steps:
        elapsed = seconds_before + time.time() - t0
        if elapsed > cfg.seconds:
            stop = "seconds"
            break
        batch = window_batch(model, cache, texts, sample_windows(cfg, train_refs, rng, cfg.batch_size), poses)
        for g in opt.param_groups:
            g["lr"] = warmup_cosine(cfg.lr, step, 200, budget_fraction(step, cfg.steps, elapsed, cfg.seconds))
        stats = training_step(model, opt, batch, gen, cfg.action_dropout)
        if ema is not None:
            ema.update(net, step)
        step += 1
        losses.append(round(float(stats["loss"]), 5))
        bar.update(1)
        bar.set_postfix(loss=f"{np.mean(losses[-50:]):.4f}")
        if step % DIAGNOSTIC_EVERY == 0:
            curve.append(diagnostic(step, seconds_before + time.time() - t0))
            log(f"{name} step {step}: target loss own {curve[-1]['loss_own']:.4f}, shuffled actions "
                f"{curve[-1]['loss_shuffled']:.4f}, none {curve[-1]['loss_none']:.4f} "
                f"(gap {curve[-1]['action_gap']:+.4f})")
        if step % cfg.checkpoint_every == 0:
            save_checkpoint(out, DENOISER, net, opt, meta_now(), step)
            if ema is not None:  # after the weights: a kill between the two resumes an EMA one save behind
                save_checkpoint(out, DENOISER_EMA, ema.net, None, {"decay": cfg.ema_decay}, step)
    bar.close()
    if not curve or curve[-1]["step"] != step:
        curve.append(diagnostic(step, seconds_before + time.time() - t0))
    final = meta_now()
    save_checkpoint(out, DENOISER, net, opt, final, step)
    if ema is not None:
        save_checkpoint(out, DENOISER_EMA, ema.net, None, {"decay": cfg.ema_decay}, step)
    net.eval()
    summary.update(denoiser_steps=step, denoiser_seconds=round(final["seconds"], 1), denoiser_stopped_by=stop,
                   parameters=model.parameter_count(), objective=model.objective.name, design=model.meta()["design"],
                   final_train_loss=float(np.mean(losses[-50:])) if losses else None,
                   diagnostic_curve=curve, diagnostic=curve[-1], total_seconds_this_call=round(time.time() - t_all, 1))
    write_json(out / "train_summary.json", summary)
    return summary
