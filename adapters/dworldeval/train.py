"""Training dWorldEval from scratch on a harness dataset: tokenizers, then the transformer (Eq. 1).

Every stage resumes: a stage whose output exists is skipped, the image tokenizer and the transformer continue
from their last checkpoint. Windows (App. A): Δ ~ U{chunk_min..chunk_max}, t ~ U{0..T−Δ}; history keyframes at
t − kΔ, k = 1..K (the sliding window at stride Δ of Sec. 3.2.2; frames before 0 are absent), dropped as a whole
with probability ``history_dropout`` so that K = 0 at inference (the "w/o memory" ablation) is in-distribution.

Every ``diagnostic_every`` updates and once at the end the action diagnostic (``diagnostic.py``) scores the
model teacher-forced on fixed validation windows at the suites' Δ; its curve is kept in the transformer
checkpoint's meta (so it survives a resume) and written to ``train_summary.json`` as ``diagnostic_curve``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from adapters.dworldeval.action_tokenizer import FastActionTokenizer, unmerged_vocab_size
from harness.checkpoints import exists, load_checkpoint, save_checkpoint
from adapters.dworldeval.config import DWorldEvalConfig
from adapters.dworldeval.diagnostic import ActionDiagnostic, Window, fixed_windows
from adapters.dworldeval.diffusion import drop_actions, mdd_loss, stat_floats
from adapters.dworldeval.image_tokenizer import (ImageTokenizer, ImageTokenizerConfig, downsample_frames,
                                                 train_image_tokenizer)
from adapters.dworldeval.change_tokenizer import SUMMARY_FILE as CHANGE_SUMMARY
from adapters.dworldeval.change_tokenizer import ChangeTokenizer, ChangeTokenizerConfig, train_change_tokenizer
from adapters.dworldeval.change_tokenizer import is_trained as change_is_trained
from adapters.dworldeval.model import (CHANGE_DIR, IMAGE_DIR, MODEL_JSON, TRANSFORMER, DWorldEvalModel,
                                       read_model_meta)
from harness.schedule import budget_fraction, warmup_cosine
from adapters.dworldeval.sequence import unchanged_targets
from adapters.dworldeval.text_tokenizer import TextTokenizer, progress_to_token
from harness.data.reader import DatasetReader
from harness.envs import make_env
from harness.errors import CheckpointError
from harness.training import config_changes

TOKEN_CACHE = "token_cache.npz"


def training_chunks(reader: DatasetReader, refs, lo: int, hi: int) -> list[np.ndarray]:
    """Non-overlapping ground-truth chunks of every length Δ in [lo, hi] (FAST is fitted on these)."""
    out = []
    for ref in refs:
        a = reader.load_episode(ref, views=()).actions
        for d in range(lo, hi + 1):
            out.extend(a[s: s + d] for s in range(0, len(a) - d + 1, d))
    return out


class TokenCache:
    """Codebook ids of every frame of the training (and validation) episodes, computed once; with change tokens
    also the change tokens of every frame t + Δ against frame t (``chg<view>|<Δ>``, indexed by t)."""

    def __init__(self, model: DWorldEvalModel, reader: DatasetReader, refs, path: Path, log) -> None:
        if path.exists():
            with np.load(path, allow_pickle=False) as z:
                self.arrays = {k: z[k] for k in z.files}
            return
        log(f"dworldeval: tokenizing {len(refs)} episodes into {path.name}")
        arrays = {}
        views = model.views
        for ref in refs:
            ep = reader.load_episode(ref, views=views)
            key = ref.episode_id.replace("/", "__")
            for i, v in enumerate(views):
                arrays[f"{key}|cur{i}"] = model.encode_frames(ep.frames[v]).astype(np.int16)
            hist = downsample_frames(ep.frames[model.history_view], model.cfg.history_resolution)
            arrays[f"{key}|hist"] = model.encode_frames(hist).astype(np.int16)
            if model.change is not None:  # the future views' change tokens, against o_t, for every trained Δ
                for i, v in enumerate(views):
                    f = ep.frames[v]
                    for d in range(model.cfg.chunk_min, min(model.cfg.chunk_max, len(f) - 1) + 1):
                        arrays[f"{key}|chg{i}|{d}"] = model.encode_changes(f[d:], f[:-d]).astype(np.int16)
            arrays[f"{key}|progress"] = ep.progress.astype(np.float32)
            arrays[f"{key}|actions"] = ep.actions.astype(np.float32)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **arrays)
        tmp.replace(path)
        self.arrays = arrays

    def get(self, episode_id: str, what: str) -> np.ndarray:
        return self.arrays[f"{episode_id.replace('/', '__')}|{what}"]


TRAIN_CONFIG = "train_config.json"
# Keys a resumed training may change: budgets and inference settings. Every other key shapes a stage's output
# (a tokenizer, the layout, the weights), so a checkpoint trained under other values is refused, never mixed.
RESUMABLE_KEYS = frozenset({"steps", "seconds", "tokenizer_steps", "tokenizer_seconds", "checkpoint_every",
                            "change_tokenizer_steps", "change_tokenizer_seconds",
                            "decode_steps", "decode_temperature", "precision", "guidance_scale", "diagnostic_every"})
# Keys added after checkpoints were first recorded. Each defaults to the behaviour before it existed, so a
# recorded config without one of them was trained under its default (and resumes under it).
LATER_KEYS = frozenset({"copy_bias", "full_mask_share", "changed_cell_weight", "action_dropout", "guidance_scale",
                        "ordinal_action_init", "diagnostic_every", "diagnostic_windows", "action_broadcast",
                        "target_code", "change_tokenizer_steps", "change_tokenizer_seconds", "change_lfq_bits",
                        "change_pixel_weight", "change_unroll", "action_slots"})


def check_resumable_config(cfg: DWorldEvalConfig, out: Path, resume: bool) -> None:
    """Record the configuration of a new training in ``train_config.json``; on a resume, refuse by name any
    key that differs from the recorded one (outside ``RESUMABLE_KEYS``)."""
    path = out / TRAIN_CONFIG
    current = json.loads(json.dumps(cfg.to_json()))  # as JSON reads it back (tuples become lists)
    if resume and path.exists():
        try:
            recorded = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise CheckpointError(f"{path}: not valid JSON ({e})") from None
        defaults = json.loads(json.dumps(DWorldEvalConfig().to_json()))
        recorded = {**{k: defaults[k] for k in LATER_KEYS}, **recorded}
        detail = config_changes(current, recorded, RESUMABLE_KEYS)
        if detail:
            raise CheckpointError(f"{out}: this checkpoint was trained with other [models.dworldeval] values "
                                  f"({detail}); delete the directory to train under the new ones")
        return
    path.write_text(json.dumps(current, indent=1) + "\n")


def sample_windows(cfg: DWorldEvalConfig, refs, rng: np.random.Generator, batch: int, history_dropout: float,
                   chunk: int | None = None) -> list[Window]:
    """``batch`` windows (module docstring): episode, Δ (``chunk``, or drawn from the training range), t, and
    whether the history survives ``history_dropout``."""
    out = []
    for _ in range(batch):
        ref = refs[rng.integers(len(refs))]
        d = int(chunk or rng.integers(cfg.chunk_min, cfg.chunk_max + 1))
        d = min(d, ref.length)
        t = int(rng.integers(0, ref.length - d + 1))
        out.append(Window(ref.episode_id, d, t, history=not rng.random() < history_dropout))
    return out


def window_tokens(model: DWorldEvalModel, cache: TokenCache, instructions: dict, windows: list[Window]) -> torch.Tensor:
    """The clean token sequences int64 (b, n) of ``windows``: history keyframes at t − kΔ, the current views,
    the window's own actions, the target views and progress."""
    K, V, batch = model.cfg.history_frames, len(model.views), len(windows)
    texts, chunks, hidx, hcodes, cur, tgt, prog, acts = [], [], [], [], [], [], [], []
    for w in windows:
        ep, t, d = w.episode_id, w.t, w.chunk
        texts.append(instructions[ep])
        chunks.append(d)
        idx = np.array([t - k * d for k in range(K, 0, -1)], dtype=np.int64)
        if not w.history:
            idx[:] = -1
        idx[idx < 0] = -1
        hidx.append(idx)
        hist = cache.get(ep, "hist")
        hcodes.append(hist[np.maximum(idx, 0)] if K else np.zeros((0, hist.shape[1]), np.int16))
        cur.append(np.stack([cache.get(ep, f"cur{i}")[t] for i in range(V)]))
        if model.change is not None:
            tgt.append(np.stack([cache.get(ep, f"chg{i}|{d}")[t] for i in range(V)]))
        else:
            tgt.append(np.stack([cache.get(ep, f"cur{i}")[t + d] for i in range(V)]))
        prog.append(progress_to_token(float(cache.get(ep, "progress")[t + d])))
        acts.append(cache.get(ep, "actions")[t: t + d])
    return model.sequences(texts, np.array(chunks), np.stack(hidx) if K else np.zeros((batch, 0), np.int64),
                           np.stack(hcodes).astype(np.int64) if K else None, np.stack(cur).astype(np.int64),
                           model.action_tokens(acts), np.stack(tgt).astype(np.int64), np.array(prog))


def sample_batch(model: DWorldEvalModel, cache: TokenCache, refs, instructions: dict, rng: np.random.Generator,
                 batch: int, history_dropout: float, chunk: int | None = None) -> torch.Tensor:
    """The token sequences of ``batch`` random windows (``sample_windows``)."""
    windows = sample_windows(model.cfg, refs, rng, batch, history_dropout, chunk)
    return window_tokens(model, cache, instructions, windows)


def training_step(net, opt: torch.optim.Optimizer, tokens: torch.Tensor, cfg: DWorldEvalConfig,
                  gen: torch.Generator) -> dict:
    """One AdamW update of Eq. 1 on a batch of clean sequences ``tokens`` (on the net's device); returns
    ``mdd_loss``'s stats as device tensors (nothing in it waits on the device; ``stat_floats`` reads them)."""
    loss, stats = mdd_loss(net, tokens, cfg.w_visual, cfg.w_progress, cfg.min_mask_rate, gen,
                           cfg.full_mask_share, cfg.changed_cell_weight)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
    opt.step()
    return stats


def train(cfg: DWorldEvalConfig, dataset_dir: Path, out: Path, history_view: str, resume: bool = True,
          show_progress: bool = True, log=print, eval_chunk: int = 4, device: str = "cpu") -> dict:
    """Train every stage into ``out`` (each resumes) on ``device``; returns the summary written to
    ``train_summary.json``.

    ``eval_chunk``: the Δ the suites roll out at (the profile's ``[eval] chunk``), clamped into
    [chunk_min, chunk_max]; validation and the action diagnostic measure there. The masks of Eq. 1 are drawn
    on the host from the seeded generator and moved to ``device``, so a run's draws do not depend on it.
    """
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    check_resumable_config(cfg, out, resume)
    reader = DatasetReader(dataset_dir, verify=False)
    train_refs = reader.episodes(split="train")
    if not train_refs:
        from harness.errors import ConfigError

        raise ConfigError(f"dworldeval: dataset {dataset_dir} has no train episodes (its "
                          f"{len(reader.episodes())} episodes are all val/test); generate more episodes a task "
                          "(--episodes) or a smaller test_fraction to train on it")
    val_refs = reader.episodes(split="val") or reader.episodes(split="test")
    views, summary, t_all = reader.views, {}, time.time()

    # 1. FAST action tokenizer, fitted on forward and inverse training chunks (the consistency suite feeds both;
    #    the inverse is the platform's own, Sec. 4.2.2)
    t0 = time.time()
    chunks = training_chunks(reader, train_refs, cfg.chunk_min, cfg.chunk_max)
    with make_env(reader.config["env"]) as env:
        both = chunks + [env.inverse_chunk(c) for c in chunks]
    if not (out / "action_tokenizer.json").exists():
        # fast_vocab_size 0: the alphabet alone, no merges (one token per quantised coefficient)
        vocab_size = cfg.fast_vocab_size or unmerged_vocab_size(cfg.fast_scale, max(len(c) for c in both))
        fast = FastActionTokenizer().fit(both, vocab_size=vocab_size, scale=cfg.fast_scale)
        fast.save(out)
        summary["fast_compression_ratio"] = float(fast.compression_ratio(chunks[:2000]))
    fast = FastActionTokenizer.load(out)
    summary["fast_vocab_size"] = fast.vocab_size
    lengths = [len(x) for x in fast.encode_batch(both)]
    # the action segment: the longest fitted encoding, or the longest any chunk up to chunk_max can have
    bound = fast.max_tokens(cfg.chunk_max, guaranteed=True)
    action_len = bound if cfg.action_slots == "bound" else int(max(lengths))
    summary["fast_seconds"] = round(time.time() - t0, 1)
    summary.update(fast_max_tokens=int(max(lengths)), fast_bound_tokens=bound, action_slots=cfg.action_slots,
                   action_len=action_len)

    # 2. text tokens: instruction words, digits for frame indices and Δ
    if not (out / "text_tokenizer.json").exists():
        instr = sorted({reader.load_episode(r, views=()).instruction for r in reader.episodes()})
        TextTokenizer().fit(instr).save(out)
    text = TextTokenizer.load(out)

    # 3. image tokenizer (LFQ autoencoder)
    t0 = time.time()
    tok_cfg = ImageTokenizerConfig(channels=cfg.tokenizer_channels, res_blocks=cfg.tokenizer_res_blocks,
                                   lfq_bits=cfg.lfq_bits, lr=cfg.tokenizer_lr, batch_size=cfg.tokenizer_batch_size,
                                   entropy_weight=cfg.tokenizer_entropy_weight,
                                   steps=cfg.tokenizer_steps, seed=cfg.seed)
    if not (out / IMAGE_DIR / "image_tokenizer_summary.json").exists():
        summary["image_tokenizer"] = train_image_tokenizer(
            reader, tok_cfg, out / IMAGE_DIR, views, history_view, cfg.history_resolution, resume=resume,
            show_progress=show_progress, time_budget_s=cfg.tokenizer_seconds, log=log, device=device)
    else:
        summary["image_tokenizer"] = json.loads((out / IMAGE_DIR / "image_tokenizer_summary.json").read_text())
    summary["image_tokenizer_seconds_this_call"] = round(time.time() - t0, 1)
    image = ImageTokenizer.load(out / IMAGE_DIR).to(device)  # the token cache encodes every frame there
    image.eval()

    # 3b. with change tokens: the change tokenizer of the future views (change_tokenizer.py)
    delta = min(max(int(eval_chunk), cfg.chunk_min), cfg.chunk_max)  # validation's Δ: the suites', clamped
    change = None
    if cfg.target_code == "change":
        t0 = time.time()
        change_cfg = ChangeTokenizerConfig(channels=cfg.tokenizer_channels, res_blocks=cfg.tokenizer_res_blocks,
                                           lfq_bits=cfg.change_lfq_bits, entropy_weight=cfg.tokenizer_entropy_weight,
                                           changed_pixel_weight=cfg.change_pixel_weight, unroll=cfg.change_unroll,
                                           lr=cfg.tokenizer_lr, batch_size=cfg.tokenizer_batch_size,
                                           steps=cfg.change_tokenizer_steps, seed=cfg.seed)
        if not change_is_trained(out / CHANGE_DIR):
            summary["change_tokenizer"] = train_change_tokenizer(
                reader, change_cfg, out / CHANGE_DIR, views, (cfg.chunk_min, cfg.chunk_max), delta, resume=resume,
                show_progress=show_progress, time_budget_s=cfg.change_tokenizer_seconds, log=log, device=device)
        else:
            summary["change_tokenizer"] = json.loads((out / CHANGE_DIR / CHANGE_SUMMARY).read_text())
        summary["change_tokenizer_seconds_this_call"] = round(time.time() - t0, 1)
        change = ChangeTokenizer.load(out / CHANGE_DIR).to(device)

    model = DWorldEvalModel(cfg, views, history_view, reader.resolution, image, fast, text, action_len, change)
    if resume and exists(out, TRANSFORMER):
        read_model_meta(out)  # an older architecture's transformer is refused, not loaded into this one
    (out / MODEL_JSON).write_text(json.dumps(model.meta(), indent=1) + "\n")

    # 4. tokens of every training/validation frame, once
    t0 = time.time()
    cache = TokenCache(model, reader, train_refs + [r for r in val_refs if r not in train_refs],
                       out / TOKEN_CACHE, log)
    summary["tokenize_seconds"] = round(time.time() - t0, 1)
    instructions = {r.episode_id: model.encode_instruction(reader.load_episode(r, views=()).instruction)
                    for r in train_refs + val_refs}
    windows = fixed_windows(val_refs, delta, cfg.diagnostic_windows) if cfg.diagnostic_every else []
    diagnostic = None
    if len(windows) >= 2:  # the shuffled condition needs another window to take actions from
        diagnostic = ActionDiagnostic(model, windows, lambda ws: window_tokens(model, cache, instructions, ws),
                                      cfg.guidance_scale)

    # 5. the transformer (Eq. 1), AdamW
    torch.manual_seed(cfg.seed)
    net = model.net
    net.to(device)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, betas=(0.9, 0.95))
    step, losses, seconds_before, curve, diag_seconds = 0, [], 0.0, [], 0.0
    if resume and exists(out, TRANSFORMER):
        meta = load_checkpoint(out, TRANSFORMER, net, opt)
        step, losses, seconds_before = meta["step"], meta.get("losses", []), meta.get("seconds", 0.0)
        curve, diag_seconds = meta.get("diagnostic_curve", []), meta.get("diagnostic_seconds", 0.0)
        log(f"dworldeval: resuming the transformer at step {step}")
    rng = np.random.default_rng([cfg.seed, step])
    gen = torch.Generator().manual_seed(cfg.seed + step)
    t0, stop = time.time(), "steps"

    def run_diagnostic() -> None:
        # on the training clock (its time counts in the budget), and also totalled on its own
        nonlocal diag_seconds
        t1 = time.time()
        curve.append(diagnostic(step, seconds_before + t1 - t0))
        diag_seconds += time.time() - t1
        log(diagnostic.summary_line(curve[-1]))

    def checkpoint_meta() -> dict:
        return {"losses": losses, "seconds": seconds_before + time.time() - t0, "diagnostic_curve": curve,
                "diagnostic_seconds": diag_seconds}

    bar = tqdm(total=cfg.steps, initial=step, desc="dworldeval transformer", disable=not show_progress)
    net.train()
    while step < cfg.steps:
        if seconds_before + time.time() - t0 > cfg.seconds:
            stop = "seconds"
            break
        tokens = sample_batch(model, cache, train_refs, instructions, rng, cfg.batch_size,
                              cfg.history_dropout).to(device)
        tokens = drop_actions(tokens, model.layout, cfg.action_dropout, gen)
        frac = budget_fraction(step, cfg.steps, seconds_before + time.time() - t0, cfg.seconds)
        for g in opt.param_groups:
            g["lr"] = warmup_cosine(cfg.lr, step, 100, frac)
        stats = stat_floats(training_step(net, opt, tokens, cfg, gen))
        step += 1
        losses.append(round(stats["loss"], 5))
        bar.update(1)
        bar.set_postfix(loss=f"{np.mean(losses[-50:]):.3f}", vis=f"{stats['visual_acc']:.2f}")
        if diagnostic is not None and step % cfg.diagnostic_every == 0:
            run_diagnostic()
        if step % cfg.checkpoint_every == 0:
            save_checkpoint(out, TRANSFORMER, net, opt, checkpoint_meta(), step)
    bar.close()
    if diagnostic is not None and (not curve or curve[-1]["step"] != step):
        run_diagnostic()
    final = checkpoint_meta()
    seconds = final["seconds"]
    save_checkpoint(out, TRANSFORMER, net, opt, final, step)
    net.eval()
    # chunks whose encoding lost its tail in the training batches of this call (none with action_slots "bound")
    summary["truncated_action_chunks"] = model.truncated_action_chunks
    if model.truncated_action_chunks:
        log(f"dworldeval: {model.truncated_action_chunks} training chunks needed more than the {action_len} action "
            f"slots and lost their tail (action_slots = \"bound\" sizes them for every chunk)")
    summary.update(transformer_steps=step, transformer_seconds=round(seconds, 1), transformer_stopped_by=stop,
                   transformer_params=net.parameter_count(), sequence_length=model.layout.length,
                   final_train_loss=float(np.mean(losses[-50:])) if losses else None,
                   validation=validate(model, cache, val_refs, instructions, cfg, delta),
                   diagnostic_chunk=delta, diagnostic_windows=len(windows) if diagnostic else 0,
                   diagnostic_seconds=round(diag_seconds, 1), diagnostic_curve=curve,
                   total_seconds_this_call=round(time.time() - t_all, 1))
    (out / "train_summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    return summary


@torch.no_grad()
def validate(model: DWorldEvalModel, cache: TokenCache, refs, instructions: dict, cfg: DWorldEvalConfig,
             chunk: int, batches: int = 8) -> dict:
    """Eq. 1 loss and masked-token accuracies on held-out windows (fixed seed, Δ = ``chunk``, the suites' Δ
    clamped into the training range). The loss is the paper's (uniform masking and weights) whatever levers
    the training used, so variants compare on one measure.

    Two diagnostics say what the accuracies mean: ``copy_current_acc`` is the share of target tokens that say
    "no change" (the current frame's token at the same cell, or NULL: what predicting no change scores), and ``action_loss_gap`` is
    the loss with each window's action tokens swapped for another window's (same masks) minus the loss with
    its own — above 0 only when the model uses its actions (the shuffle suite's question, asked per token).
    """
    if not refs:
        return {}
    layout = model.layout
    rng, gen = np.random.default_rng(12345), torch.Generator().manual_seed(12345)
    device = next(model.net.parameters()).device
    chunk = min(max(int(chunk), cfg.chunk_min), cfg.chunk_max)
    acts = slice(layout.action_start, layout.target_start)
    stats, shuffled, copy = [], [], []
    for _ in range(batches):
        tokens = sample_batch(model, cache, refs, instructions, rng, cfg.batch_size, 0.0, chunk=chunk).to(device)
        state = gen.get_state()
        stats.append(stat_floats(mdd_loss(model.net, tokens, cfg.w_visual, cfg.w_progress, cfg.min_mask_rate, gen)[1]))
        gen.set_state(state)
        other = tokens.clone()
        other[:, acts] = tokens.roll(1, dims=0)[:, acts]
        shuffled.append(float(mdd_loss(model.net, other, cfg.w_visual, cfg.w_progress, cfg.min_mask_rate, gen)[1]["loss"]))
        copy.append(float(unchanged_targets(tokens, layout, model.vocab).float().mean()))
    out = {k: float(np.mean([s[k] for s in stats])) for k in stats[0]}
    out.update(shuffled_actions_loss=float(np.mean(shuffled)), copy_current_acc=float(np.mean(copy)),
               chunk=chunk)
    out["action_loss_gap"] = out["shuffled_actions_loss"] - out["loss"]
    return out
