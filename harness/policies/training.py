"""``harness policies train``: the learned policy family, by behaviour cloning on the dataset's demonstrations.

Data: the **train** split's expert episodes (the scripted experts' successful demonstrations); a sample is the
frame of every policy view at step t and the chunk of the next Δ actions (the last action repeated past the
episode's end), so a policy that acts every Δ steps emits what the expert did over them. Loss: mean squared error
on the chunk. Frames are translated by up to ``shift_pixels`` (the standard augmentation of visual BC on few
demonstrations); the frozen-feature MLP trains on features computed once, without it.

Families (``PolicyConfig``), each its own training, saved as policies at the listed update counts:

    bc-cnn             all demonstrations               snapshots cnn_snapshots        (spread by training length)
    bc-cnn-small       small_data_fraction of each task  snapshot max(cnn_snapshots)    (spread by data size)
    alexnet-mlp        all demonstrations               snapshots mlp_snapshots        (another architecture)
    bc-cnn-seed<s>     all demonstrations, seed s        snapshots seed_snapshots       (independent runs)
    alexnet-mlp-seed<s> all demonstrations, seed s       snapshot max(seed_snapshots)

Each family is one training run: the statistics over policies group its snapshots (``policy_run``).

Budget: a family stops at its last snapshot or after ``seconds``; when the clock binds, the last state is saved
as a policy under the update count it reached (its id says so) and the summary records ``stopped_by``. A family
saves a resumable state (weights + AdamW, ``harness.checkpoints``) every ``RESUME_EVERY`` updates into
``<root>/.train/<family>/``, so a killed training resumes; ``<root>/.train/<family>/complete.json`` marks a
finished one, which is never retrained (``--restart`` discards them).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.config import PolicyConfig, Profile
from harness.data.reader import DatasetReader
from harness.errors import CheckpointError, ConfigError
from harness.policies.learned import WEIGHTS, build_network, policy_root

RESUME_EVERY = 200
#: [policies] keys of how policies are evaluated, not trained: trained policies stay valid when they change
EVALUATION_KEYS = frozenset({"episodes_per_task", "max_steps", "sessions_per_job", "explaining_rows"})
TRAIN_DIR = ".train"
COMPLETE = "complete.json"
SUMMARY = "summary.json"
LOCK = ".lock"  # held by the process that trains a family (``_train_one``)


#: [policies] keys that only add families: a family already trained stays valid when they change (but a seed family
#: checks its own snapshots, which ``seed_snapshots`` defines: ``_check_recorded``)
FAMILY_LIST_KEYS = frozenset({"cnn_seeds", "mlp_seeds", "seed_snapshots"})


@dataclass(frozen=True)
class Family:
    """One training run, saved as a policy at each of its ``snapshots``."""

    name: str
    architecture: str
    data_fraction: float
    snapshots: tuple[int, ...]
    seed: int = 0  # torch's initial weights and the batches drawn


def families(cfg: PolicyConfig) -> list[Family]:
    out = [Family("bc-cnn", "bc-cnn", 1.0, tuple(cfg.cnn_snapshots), cfg.seed)]
    if cfg.small_data_fraction > 0:
        out.append(Family("bc-cnn-small", "bc-cnn", cfg.small_data_fraction, (max(cfg.cnn_snapshots),), cfg.seed))
    if cfg.mlp_snapshots:
        out.append(Family("alexnet-mlp", "alexnet-mlp", 1.0, tuple(cfg.mlp_snapshots), cfg.seed))
    out += [Family(f"bc-cnn-seed{s}", "bc-cnn", 1.0, tuple(cfg.seed_snapshots), s) for s in cfg.cnn_seeds]
    out += [Family(f"alexnet-mlp-seed{s}", "alexnet-mlp", 1.0, (max(cfg.seed_snapshots),), s) for s in cfg.mlp_seeds]
    return out


@dataclass
class Demonstrations:
    frames: dict[str, np.ndarray]  # view -> uint8 (N, H, W, 3)
    chunks: np.ndarray  # float32 (N, Δ, A)
    instruction_ids: np.ndarray  # int64 (N,)
    vocabulary: list[str]
    episodes: int


@dataclass
class Demonstration:
    task: str
    instruction: str
    frames: dict[str, np.ndarray]  # view -> uint8 (T + 1, H, W, 3)
    actions: np.ndarray  # float32 (T, A)


def family_policy_ids(cfg: PolicyConfig, root: Path) -> list[str]:
    """The policy ids of the family ``cfg`` defines: those a finished training under ``root`` saved (a clock-bound
    family names its last update), else one per configured snapshot."""
    out = []
    for fam in families(cfg):
        summary = root / TRAIN_DIR / fam.name / SUMMARY
        if (root / TRAIN_DIR / fam.name / COMPLETE).is_file() and summary.is_file():
            out += json.loads(summary.read_text())["policies"]
        else:
            out += [f"{fam.name}@{at}" for at in fam.snapshots]
    return out


def dataset_demonstrations(reader: DatasetReader, views: tuple[str, ...]) -> list[Demonstration]:
    """The train split's expert episodes, by id."""
    refs = sorted((r for r in reader.episodes(split="train") if r.policy == "expert"), key=lambda r: r.episode_id)
    out = []
    for ref in refs:
        ep = reader.load_episode(ref, views=views)
        out.append(Demonstration(ref.task, ep.instruction, {v: ep.frames[v] for v in views}, ep.actions))
    return out


def extra_demonstrations(cfg: PolicyConfig, reader: DatasetReader, root: Path, say=print) -> list[Demonstration]:
    """``extra_demonstrations_per_task`` successful expert episodes a task on fresh seeds (recorded first where
    they are not yet: ``record_extra_demonstrations``), in task order."""
    path = record_extra_demonstrations(cfg, reader, root, say)
    if path is None:
        return []
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        return [Demonstration(task, instruction, {v: z[f"{i}__{v}"] for v in cfg.views}, z[f"{i}__actions"])
                for i, (task, instruction) in enumerate(meta)]


def record_extra_demonstrations(cfg: PolicyConfig, reader: DatasetReader, root: Path, say) -> Path | None:
    """The cached recording of the extra demonstrations (``<root>/.train/demonstrations-<digest>.npz``; only the
    policy views), recorded once; None when the profile asks for none. With ``workers`` > 1 the tasks are
    recorded on that many processes (an episode depends on its task and seed alone, so the file is the same)."""
    import hashlib

    n = cfg.extra_demonstrations_per_task
    if n == 0:
        return None
    env_name, tasks = reader.config["env"], sorted({r.task for r in reader.episodes()})
    hold = int(reader.config.get("success_hold", 10))
    key = json.dumps([env_name, tasks, list(cfg.views), reader.resolution, n, cfg.demonstration_seed, hold])
    path = root / TRAIN_DIR / f"demonstrations-{hashlib.sha256(key.encode()).hexdigest()[:12]}.npz"
    if path.is_file():
        return path
    t0 = time.time()
    args = (env_name, reader.resolution, tuple(cfg.views), n, cfg.demonstration_seed, hold)
    workers = min(cfg.workers, len(tasks))
    if workers > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        groups = [tasks[i::workers] for i in range(workers)]  # one simulator a process
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            try:
                futures = [ex.submit(_record_demonstrations, group, *args) for group in groups]
                recorded = [r for fut in futures for r in fut.result()]
            except BaseException:
                ex.shutdown(wait=False, cancel_futures=True)
                raise
        recorded.sort(key=lambda r: tasks.index(r[0]))  # stable: each task's episodes stay in seed order
    else:
        recorded = _record_demonstrations(tasks, *args)
    arrays, meta = {}, []
    for i, (task, instruction, actions, frames) in enumerate(recorded):
        arrays[f"{i}__actions"] = actions
        arrays.update({f"{i}__{v}": frames[v] for v in cfg.views})
        meta.append([task, instruction])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, meta=np.array(json.dumps(meta)), **arrays)
    tmp.replace(path)
    say(f"policies: recorded {len(meta)} extra expert demonstrations in {time.time() - t0:.0f} s"
        f"{f' on {workers} processes' if workers > 1 else ''} ({path})")
    return path


def _record_demonstrations(tasks: list[str], env_name: str, resolution: int, views: tuple[str, ...], n: int,
                           first_seed: int, hold: int) -> list[tuple[str, str, np.ndarray, dict]]:
    """The scripted expert's first ``n`` successful episodes of each task from seed ``first_seed`` on (it fails
    now and then; at most 4n seeds are tried): ``(task, instruction, actions, {view: frames})`` in task order."""
    from harness.data.episode import record_episode
    from harness.envs import make_env

    env, out = make_env(env_name, resolution=resolution, views=views), []
    try:
        for task in tasks:
            spec, kept, seed = env.task_spec(task), 0, first_seed
            while kept < n and seed < first_seed + 4 * n:
                try:
                    rec = record_episode(env, env.expert_policy(), task, seed, views, spec.max_steps, hold)
                except Exception as e:
                    e.add_note(f"while recording the expert's demonstration of {task} from seed {seed}")
                    raise
                seed += 1
                if rec.success:
                    out.append((task, rec.instruction, rec.actions, {v: rec.frames[v] for v in views}))
                    kept += 1
    finally:
        env.close()
    return out


def subset(demos: list[Demonstration], fraction: float) -> list[Demonstration]:
    """All of them, or the first ``ceil(fraction * n)`` of each task's (at least one)."""
    if fraction >= 1.0:
        return demos
    out = []
    for task in sorted({d.task for d in demos}):
        mine = [d for d in demos if d.task == task]
        out += mine[:max(1, int(np.ceil(fraction * len(mine))))]
    return out


def to_samples(demos: list[Demonstration], views: tuple[str, ...], chunk: int, vocabulary: list[str]
               ) -> Demonstrations:
    index = {s: i for i, s in enumerate(vocabulary)}
    frames = {v: [] for v in views}
    chunks, ids = [], []
    for d in demos:
        T = len(d.actions)
        if T == 0:
            continue
        padded = np.concatenate([d.actions, np.repeat(d.actions[-1:], chunk - 1, axis=0)]).astype(np.float32)
        for v in views:
            frames[v].append(d.frames[v][:T])  # the frame after the last action has no chunk to follow it
        chunks.append(np.stack([padded[t:t + chunk] for t in range(T)]))
        ids.append(np.full(T, index[d.instruction], dtype=np.int64))
    if not chunks:
        raise ConfigError("no expert demonstrations with actions to learn policies from (the train split has none)")
    return Demonstrations({v: np.concatenate(f) for v, f in frames.items()}, np.concatenate(chunks),
                          np.concatenate(ids), vocabulary, len(demos))


def check_views(cfg: PolicyConfig, reader: DatasetReader) -> None:
    missing = [v for v in cfg.views if v not in reader.views]
    if missing:
        raise ConfigError(f"[policies] views {missing}: the dataset {reader.root} has views {list(reader.views)}")


def train_policies(profile: Profile, reader: DatasetReader, chunk: int | None = None, restart: bool = False,
                   show_progress: bool = True, say=print, root: Path | None = None) -> dict:
    """Train every family of ``profile.policies`` that is not finished yet (resuming unfinished ones); returns
    ``{family: summary}``. Policies land in ``root`` (default ``policy_root(profile, dataset recipe hash)``);
    ``[policies] workers`` > 1 trains that many families at once, each in its own process."""
    cfg = profile.policies
    check_views(cfg, reader)
    chunk = profile.eval.chunk if chunk is None else chunk
    root = policy_root(profile.name, reader.recipe_hash) if root is None else Path(root)
    vocabulary = sorted(set(_instructions(reader)))
    out, pending = {}, []
    for fam in families(cfg):
        state_dir = root / TRAIN_DIR / fam.name
        if restart and state_dir.exists():
            shutil.rmtree(state_dir)
            for d in root.glob(f"{fam.name}@*"):
                shutil.rmtree(d)
        if (state_dir / COMPLETE).is_file():
            _check_recorded(cfg, state_dir, fam)
            out[fam.name] = json.loads((state_dir / SUMMARY).read_text())
            say(f"policies: {fam.name} already trained ({', '.join(out[fam.name]['policies'])})")
            continue
        _check_recorded(cfg, state_dir, fam)  # a killed training resumes only under its own values: said now
        pending.append(fam)
    if not pending:
        return out
    # the extra demonstrations are recorded here once (a simulator's work), before any family trains from them
    record_extra_demonstrations(cfg, reader, root, say)
    workers = min(cfg.workers, len(pending))
    if workers > 1:
        out.update(_train_in_processes(pending, profile, reader.root, chunk, vocabulary, root, workers, say))
    else:
        demonstrations = _all_demonstrations(cfg, reader, root, say)
        for fam in pending:
            out[fam.name] = _train_one(fam, cfg, reader, demonstrations, chunk, vocabulary, root, show_progress,
                                       say)
    return {fam.name: out[fam.name] for fam in families(cfg)}


def _all_demonstrations(cfg: PolicyConfig, reader: DatasetReader, root: Path, say) -> list[Demonstration]:
    """What every family learns from (before its ``data_fraction``): the train split's, then the extra ones."""
    return dataset_demonstrations(reader, tuple(cfg.views)) + extra_demonstrations(cfg, reader, root, say)


def _train_one(fam: Family, cfg: PolicyConfig, reader: DatasetReader, demonstrations: list[Demonstration],
               chunk: int, vocabulary: list[str], root: Path, show_progress: bool, say) -> dict:
    """One family, holding its training folder's lock: a second process that would train the same family into
    the same folder (another `harness policies train`, the workers of a killed one) is refused by name."""
    import fcntl

    from harness.judges.classifier import torch_threads

    state_dir = root / TRAIN_DIR / fam.name
    state_dir.mkdir(parents=True, exist_ok=True)
    with open(state_dir / LOCK, "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise CheckpointError(f"{state_dir}: another process is training the policy family {fam.name} "
                                  "there; wait for it to finish or stop it") from None
        demos = to_samples(subset(demonstrations, fam.data_fraction), tuple(cfg.views), chunk, vocabulary)
        with torch_threads(cfg.threads):
            return _train_family(fam, cfg, reader, demos, chunk, vocabulary, root, state_dir, show_progress, say)


def _train_in_processes(pending: list[Family], profile: Profile, dataset: Path, chunk: int, vocabulary: list[str],
                        root: Path, workers: int, say) -> dict:
    """The families on ``workers`` processes, the ones with the most updates first, each with ``threads`` torch
    threads. A family's updates depend on its seed and data alone, so its policies are bitwise the ones one
    process would train with as many threads (``tests/test_policy_eval.py``), as long as the ``seconds`` cap
    does not bind (families side by side are slower than one alone). Each process's lines reach ``say`` as it
    goes. A family that fails stops none of the others; every failure is raised, by family, once they are done."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    if any(f.architecture == "alexnet-mlp" for f in pending):
        import metrics

        metrics.lpips_net()  # the trunk fetched once here, not by each process at once
    order = sorted(pending, key=lambda f: -max(f.snapshots))  # stable: the configured order among equals
    say(f"policies: training {', '.join(f.name for f in order)} on {workers} processes "
        f"({profile.policies.threads} thread(s) each)")
    # spawned, not forked: a fork of a process whose torch has started its thread pools can hang
    context = multiprocessing.get_context("spawn")
    out, errors = {}, {}
    with context.Manager() as manager, ProcessPoolExecutor(workers, mp_context=context) as ex:
        lines = manager.Queue()
        futures = {ex.submit(_train_family_process, f.name, profile, str(dataset), chunk, vocabulary, str(root),
                             lines): f.name for f in order}
        try:
            waiting = set(futures)
            while waiting:
                done, waiting = wait(waiting, timeout=2.0, return_when=FIRST_COMPLETED)
                _relay(lines, say)
                for fut in done:
                    name = futures[fut]
                    try:
                        out[name] = fut.result()
                    except Exception as e:  # noqa: BLE001 - by family (a dead process too), raised below
                        errors[name] = e
            _relay(lines, say)
        except BaseException:  # Ctrl-C: the queued families are not started, the running ones stop with it
            ex.shutdown(wait=False, cancel_futures=True)
            raise
    if errors:
        raise _failures(errors, sorted(out))
    return out


def _relay(lines, say) -> None:
    import queue

    while True:
        try:
            say(lines.get_nowait())
        except queue.Empty:
            return


def _failures(errors: dict[str, BaseException], trained: list[str]) -> Exception:
    """One error naming every family that failed and why (a process that died fails every family not finished
    by then: they are named as such), of the failures' own type when they are all the same harness error."""
    from concurrent.futures.process import BrokenProcessPool

    from harness.errors import HarnessError

    died = [n for n, e in errors.items() if isinstance(e, BrokenProcessPool)]
    failed = {n: e for n, e in errors.items() if n not in died}
    parts = [f"{n}: {type(e).__name__}: {e}" for n, e in failed.items()]
    if died:
        parts.append(f"a training process died (killed, or out of memory?) before {', '.join(died)} finished")
    message = (f"policies: training failed ({'; '.join(parts)}); trained and kept: {', '.join(trained) or 'none'} "
               "(run it again to resume the others)")
    kinds = {type(e) for e in failed.values()}
    cls = RuntimeError
    if len(kinds) == 1 and not died and issubclass(next(iter(kinds)), HarnessError):
        cls = next(iter(kinds))
    err = cls(message)
    err.__cause__ = next(iter(errors.values()))
    return err


def _train_family_process(name: str, profile: Profile, dataset: str, chunk: int, vocabulary: list[str],
                          root: str, lines) -> dict:
    """One family in a process of its own (``_train_in_processes``); what it says goes to the parent's ``say``
    through ``lines``."""
    cfg = profile.policies
    fam = next(f for f in families(cfg) if f.name == name)
    reader = DatasetReader(dataset, verify=False)  # the parent has read it; nothing here checks it again
    demonstrations = _all_demonstrations(cfg, reader, Path(root), lines.put)
    return _train_one(fam, cfg, reader, demonstrations, chunk, vocabulary, Path(root), False, lines.put)


def _instructions(reader: DatasetReader) -> list[str]:
    seen = {}
    for ref in reader.episodes(split="train"):
        if ref.task not in seen:
            seen[ref.task] = reader.load_episode(ref, views=()).instruction
    return list(seen.values())


def _check_recorded(cfg: PolicyConfig, state_dir: Path, fam: Family) -> None:
    from harness.training import config_changes

    path = state_dir / "train_config.json"
    if not path.is_file():
        return
    recorded = json.loads(path.read_text())
    detail = config_changes(json.loads(json.dumps(cfg.to_json())), recorded,
                            EVALUATION_KEYS | FAMILY_LIST_KEYS | {"seconds", "threads", "workers"})
    # a seed family's snapshots come from seed_snapshots (the others' predate the key): it is refused when its own
    # snapshots change, not when the list gains a count it does not save (alexnet-mlp-seed<s> saves only the last)
    if fam.seed != cfg.seed and "seed_snapshots" in recorded:
        before = _family_named(fam.name, recorded, state_dir)
        if before is not None and before.snapshots != fam.snapshots:
            change = f"seed_snapshots: {recorded['seed_snapshots']!r} -> {list(cfg.seed_snapshots)!r}"
            detail = f"{detail}, {change}" if detail else change
    if detail:
        raise CheckpointError(f"{state_dir}: these policies were trained under other [policies] values ({detail}); "
                              "train them again with `harness policies train --restart`")


def _family_named(name: str, recorded_config: dict, state_dir: Path) -> Family | None:
    """The family ``name`` as a recorded [policies] config (``state_dir``'s) defined it."""
    try:
        cfg = PolicyConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in recorded_config.items()
                              if k in {f.name for f in dataclasses.fields(PolicyConfig)}})
    except (TypeError, ValueError, ConfigError) as e:
        raise CheckpointError(f"{state_dir}/train_config.json: not a [policies] config this harness reads ({e}); "
                              "train the policies again with `harness policies train --restart`") from None
    return next((f for f in families(cfg) if f.name == name), None)


def _train_family(fam: Family, cfg: PolicyConfig, reader: DatasetReader, demos: Demonstrations, chunk: int,
                  vocabulary: list[str], root: Path, state_dir: Path, show_progress: bool, say) -> dict:
    import torch
    from tqdm import tqdm

    from harness.checkpoints import exists, load_checkpoint, save_checkpoint, write_json
    from harness.judges.classifier import random_shift
    from harness.schedule import warmup_cosine

    t_all = time.time()
    state_dir.mkdir(parents=True, exist_ok=True)
    resuming = exists(state_dir, WEIGHTS)
    if resuming:
        _check_recorded(cfg, state_dir, fam)
    else:
        write_json(state_dir / "train_config.json", cfg.to_json())
    action_dim = demos.chunks.shape[-1]
    torch.manual_seed(fam.seed)
    net = build_network(fam.architecture, cfg, len(cfg.views), len(vocabulary), chunk, action_dim)
    features, backbone = None, None
    if fam.architecture == "alexnet-mlp":  # the frozen trunk's features of every frame, once
        from harness.policies.networks import AlexNetFeatures

        trunk = AlexNetFeatures()
        backbone = trunk.backbone
        with torch.inference_mode():
            features = torch.cat([torch.cat([trunk(torch.from_numpy(demos.frames[v][i:i + 256]))
                                             for i in range(0, len(demos.chunks), 256)]) for v in cfg.views], dim=1)
        say(f"policies: {fam.name}: frozen {backbone} features of {len(demos.chunks)} frames in "
            f"{time.time() - t_all:.0f} s")
    opt = torch.optim.AdamW([p for p in net.parameters() if p.requires_grad], lr=cfg.lr,
                            weight_decay=cfg.weight_decay)
    step, seconds_before, losses = 0, 0.0, []
    if resuming:
        recorded = load_checkpoint(state_dir, WEIGHTS, net, opt)
        step, seconds_before = int(recorded["step"]), float(recorded["seconds"])
        losses = list(recorded.get("losses", []))
        say(f"policies: {fam.name}: resuming at update {step}")
    total = max(fam.snapshots)
    rng = np.random.default_rng([fam.seed, len(fam.name)])
    if resuming and recorded.get("rng_state"):  # the batches a resumed training draws are those it would have drawn
        rng.bit_generator.state = recorded["rng_state"]
    t0, stopped_by = time.time(), "snapshots"
    saved = sorted(d.name for d in root.glob(f"{fam.name}@*") if (d / f"{WEIGHTS}.json").is_file())

    def meta(policy_id: str | None = None) -> dict:
        return {"policy_id": policy_id, "family": fam.name, "seed": fam.seed, "architecture": fam.architecture,
                "vocabulary": vocabulary, "views": list(cfg.views), "resolution": reader.resolution, "chunk": chunk,
                "action_dim": int(action_dim), "config": cfg.to_json(), "recipe_hash": reader.recipe_hash,
                "data_fraction": fam.data_fraction, "demonstrations": demos.episodes,
                "samples": int(len(demos.chunks)), "seconds": seconds_before + time.time() - t0,
                "losses": losses[-100:], "feature_backbone": backbone, "rng_state": rng.bit_generator.state}

    def snapshot(at: int) -> None:
        policy_id = f"{fam.name}@{at}"
        save_checkpoint(root / policy_id, WEIGHTS, net, None, meta(policy_id), at)
        saved.append(policy_id)
        say(f"policies: saved {policy_id} (train loss {np.mean(losses[-50:]):.4f})")

    bar = tqdm(total=total, initial=step, desc=f"policy {fam.name}", unit="update", disable=not show_progress)
    net.train()
    while step < total:
        elapsed = seconds_before + time.time() - t0
        if elapsed > cfg.seconds:
            stopped_by = "seconds"
            break
        pick = rng.integers(0, len(demos.chunks), size=cfg.batch_size)
        ids = torch.from_numpy(demos.instruction_ids[pick])
        target = torch.from_numpy(demos.chunks[pick])
        for g in opt.param_groups:
            g["lr"] = warmup_cosine(cfg.lr, step, max(1, min(100, total // 10)), step / total)
        if features is not None:
            pred = net.forward_features(features[torch.from_numpy(pick)], ids)
        else:
            pred = net([torch.from_numpy(random_shift(demos.frames[v][pick], cfg.shift_pixels, rng))
                        for v in cfg.views], ids)
        loss = torch.nn.functional.mse_loss(pred, target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        losses.append(round(float(loss.item()), 6))
        bar.update(1)
        if step in fam.snapshots:
            net.eval()
            snapshot(step)
            net.train()
        if step % RESUME_EVERY == 0:
            save_checkpoint(state_dir, WEIGHTS, net, opt, meta(), step)
    bar.close()
    net.eval()
    if stopped_by == "seconds" and f"{fam.name}@{step}" not in saved and step > 0:
        snapshot(step)  # the clock bound: the last state is a policy under the update count it reached
    summary = {"family": fam.name, "architecture": fam.architecture,
               "policies": sorted(set(saved), key=lambda s: int(s.rsplit("@", 1)[1])),
               "updates": step, "stopped_by": stopped_by, "demonstrations": demos.episodes,
               "samples": int(len(demos.chunks)), "train_seconds": round(seconds_before + time.time() - t0, 1),
               "final_train_loss": float(np.mean(losses[-50:])) if losses else None,
               "parameters": int(sum(p.numel() for p in net.parameters() if p.requires_grad)),
               "feature_backbone": backbone, "seconds_this_call": round(time.time() - t_all, 1)}
    save_checkpoint(state_dir, WEIGHTS, net, opt, meta(), step)
    write_json(state_dir / SUMMARY, summary)
    write_json(state_dir / COMPLETE, {"updates": step})
    return summary
