"""``harness run --suite policy-eval|policy-replay|progress``: policies through the simulator and world models.

Two phases, both cut into jobs (``harness.policy_eval.episodes``) that an executor runs (``executors``):

1. **Real.** Every policy in the simulator on the evaluation episodes. The results are stored in a cache keyed by
   the policy's weights and the evaluation settings (``real_store_dir``) and reused by every later run, of any
   of the three suites: the actions replayed, the o_0 frames imagined from and the real success rates all come
   from there.
2. **Imagined.** Every world model × policy: closed loop, or replay of the stored actions.

Run directory: ``run.json`` (what the run is: a resumed run must match), ``episodes.jsonl`` (one record per model,
policy and episode, appended as each job's result arrives: a killed run recomputes no finished job),
``imagined/`` (each imagined rollout's actions and final frame), ``results.json``, ``report/`` (built after the
run by the command, ``harness/cli.py``). Imagined success of a model: its own success output, else its progress
token at the final step, else the success judge on the final imagined third-person frame (the records and tables
name it). The same judge also judges every model's rollouts
(``common_judge_success``), so that the rankings of all models can be compared under one estimator.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import time
from pathlib import Path

import numpy as np

from harness.config import Profile, load_profile
from harness.data.reader import DatasetReader
from harness.errors import ConfigError
from harness.judges import PROGRESS_TOKEN_JUDGE, SUCCESS_THRESHOLD
from harness.suites.policy_eval import common_judge_labels, judge_on_simulated_closed_loop, policy_run
from harness.paths import default_cache, default_run_dir
from harness.policy_eval.episodes import CLOSED_LOOP, REAL, REPLAY, EvalEpisode, cut_jobs, evaluation_episodes
from harness.policy_eval.executors import Executor, make_executor
from harness.policy_eval.worker import WorkerSpec, model_spec
from harness.results import ModelResult, RunResult
from harness.world_model import NO_MEMORY, AdapterOutputError

#: what decided the oracle's (any model with a success output's) imagined success
MODEL_VERDICT_JUDGE = "own success output"
SIMULATOR = "simulator"


# ---- policies --------------------------------------------------------------------------------------------------
def resolve_policies(names: list[str] | None, profile: Profile, reader: DatasetReader, learned_only: bool,
                     show_progress: bool, say, min_policies: int = 2) -> dict[str, str]:
    """Policy id -> checkpoint folder (learned) or spec (state-based, replay only). Default: every trained learned
    policy of the profile and dataset, training the family first when there is none."""
    from harness.policies import parse_policy_spec
    from harness.policies.learned import is_learned_policy_id, policy_root, read_policy_meta, trained_policy_ids
    from harness.policies.training import train_policies

    root = policy_root(profile.name, reader.recipe_hash)
    trained = trained_policy_ids(root)
    if names is None:
        if not trained:
            say(f"no learned policies for profile {profile.name} and dataset recipe {reader.recipe_hash}; training them "
                "first (`harness policies train`)")
            train_policies(profile, reader, show_progress=show_progress, say=say)
            trained = trained_policy_ids(root)
        names = trained
    from harness.policies.openpi import is_remote_policy_id, split_remote_spec

    out = {}
    for name in names:
        if is_remote_policy_id(name):  # a policy served over openpi's protocol: an image policy, like a learned one
            pid, _ = split_remote_spec(name)
            out[pid] = name
            continue
        if is_learned_policy_id(name):
            if name not in trained:
                raise ConfigError(f"--policies {name}: no such trained policy under {root} (trained: "
                                  f"{', '.join(trained) or 'none'}; `harness policies train` trains them)")
            chunk = read_policy_meta(root / name)["chunk"]
            if chunk != profile.eval.chunk:
                raise ConfigError(f"--policies {name}: acts in chunks of {chunk} steps, but [eval] chunk is "
                                  f"{profile.eval.chunk}; train the policies for this chunk with `harness policies "
                                  "train --restart`")
            out[name] = str(root / name)
        else:
            parse_policy_spec(name)  # a state-based spec (expert, noise-1.0, ...), or a clear error
            if learned_only:
                raise ConfigError(f"--policies {name}: a state-based policy cannot act on imagined frames; closed-"
                                  "loop suites take learned policies only (replay it with --suite policy-replay)")
            out[name] = name
    if len(out) < min_policies:
        raise ConfigError(f"--policies: a ranking needs at least {min_policies} policies, got {list(out)}")
    return out


def policy_identity(policy_id: str, source: str) -> dict:
    from harness.policies.learned import is_learned_policy_id, read_policy_meta
    from harness.policies.openpi import connect_policy, is_remote_policy_id

    if is_remote_policy_id(policy_id):  # asked of the server: its metadata (a harness server's: the weights digest)
        policy = connect_policy(source)
        try:
            return policy.identity()
        finally:
            policy.close()
    if not is_learned_policy_id(policy_id):
        return {"id": policy_id, "kind": "state-based"}
    from harness.data.shards import sha256_file

    meta = read_policy_meta(Path(source))
    return {"id": policy_id, "architecture": meta["architecture"], "views": meta["views"],
            "weights_sha256": sha256_file(Path(source) / "policy.safetensors")}


def closed_loop_rows(planned: list, suite_obj, cfg) -> list:
    """The rows a closed-loop suite runs of what ``harness.runner._load_models`` planned: every model, and the
    rows that explain its closed-loop failure when the suite runs them and ``[policies] explaining_rows`` is on:
    its reference rows (exact dynamics, observations through its code) and its no-memory variant. Otherwise
    neither: a reference row in a replay is the simulator again."""
    explain = suite_obj.runs_reference_rows and cfg.explaining_rows
    return [pm for pm in planned
            if explain or (pm.brought_by is None and pm.model.variant != NO_MEMORY)]


def model_identity(pm) -> dict:
    """A world model's identity in a run's fingerprint: its adapter, variant and checkpoint (the directory and the
    digest of its finished-training record, which changes when it is retrained); a reference row's checkpoint is
    that of the model that brings it (its code)."""
    ctx = pm.context if pm.brought_by is None else pm.brought_by.context
    out = {"adapter": pm.model.name, "variant": pm.model.variant}
    if ctx is not None and ctx.checkpoint_dir is not None:
        from harness.training import COMPLETE

        done = Path(ctx.checkpoint_dir) / COMPLETE
        out["checkpoint"] = str(ctx.checkpoint_dir)
        out["trained"] = hashlib.sha256(done.read_bytes()).hexdigest()[:16] if done.is_file() else None
    return out


# ---- the real store --------------------------------------------------------------------------------------------
#: bumped when what a simulator episode records, or how real success is decided, changes: old stores are not reused
STORE_VERSION = 1

def _digest(doc) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def real_store_dir(identity: dict, setting: dict) -> Path:
    """Where one policy's simulator results for one evaluation setting are cached."""
    digest = _digest([STORE_VERSION, identity, setting])
    return default_cache() / "policy-real" / setting["recipe_hash"] / f"{identity['id']}-{digest}"


class RealStore:
    """One policy's simulator episodes: ``episodes.jsonl`` + ``<task>__seed-XXXX.npz`` (actions, o_0 of every
    view, final frame), the npz written before its record line."""

    def __init__(self, directory: Path, identity: dict, setting: dict) -> None:
        self.dir = directory
        directory.mkdir(parents=True, exist_ok=True)
        meta = directory / "store.json"
        if not meta.exists():
            meta.write_text(json.dumps({"policy": identity, "setting": setting}, indent=1) + "\n")
        from harness.runner import EpisodeLog

        self.log = EpisodeLog(directory / "episodes.jsonl")
        self.records = {r["episode"]: r for r in self.log.records}

    def add(self, records: list[dict], arrays: list[dict]) -> None:
        records = [{**r, "model": SIMULATOR, "key": r["episode"]} for r in records]
        for rec, arr in zip(records, arrays):
            write_episode_npz(self.dir, rec["episode"], arr)
        self.log.append(records)
        self.records.update({r["episode"]: r for r in records})

    def arrays(self, episode: str) -> dict[str, np.ndarray]:
        return read_episode_npz(self.dir, episode)


def episode_npz(directory: Path, episode: str) -> Path:
    """``<task>__seed-XXXX.npz`` of an episode key ``<task>/seed-XXXX`` in ``directory``."""
    return directory / (episode.replace("/", "__") + ".npz")


def write_episode_npz(directory: Path, episode: str, arrays: dict[str, np.ndarray]) -> None:
    """One episode's arrays (``start/<view>`` keys are stored as ``start__<view>``), written atomically."""
    directory.mkdir(parents=True, exist_ok=True)
    path = episode_npz(directory, episode)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **{k.replace("/", "__"): v for k, v in arrays.items()})
    tmp.replace(path)


def read_episode_npz(directory: Path, episode: str) -> dict[str, np.ndarray]:
    with np.load(episode_npz(directory, episode)) as z:
        return {k.replace("__", "/"): z[k] for k in z.files}


#: what a record of a policy suite holds; a run directory of an older version is refused on resume (its records
#: lack the common judge's verdict, and its closed-loop policies acted in batches)
RECORDS_VERSION = 2

#: a run directory's folder of imagined episodes: ``imagined/<model>/<policy>/<task>__seed-XXXX.npz`` with the
#: actions each closed-loop (or replayed) rollout took and its final imagined third-person frame, so a rollout that
#: diverges from the simulator's can be audited after the run
IMAGINED = "imagined"


def imagined_dir(run_dir: Path, model: str, policy: str) -> Path:
    return Path(run_dir) / IMAGINED / model / policy


def run_real(ex: Executor, spec: WorkerSpec, policy_sources: dict, identities: dict, setting: dict,
             episodes: list[EvalEpisode], batch_size: int, label: str, show_progress: bool) -> dict[str, RealStore]:
    """Every policy in the simulator on ``episodes``, skipping what its store already holds; the stores."""
    from tqdm import tqdm

    stores = {p: RealStore(real_store_dir(identities[p], setting), identities[p], setting) for p in policy_sources}
    jobs = [j for p in policy_sources
            for j in cut_jobs(REAL, p, [e for e in episodes if e.key not in stores[p].records], batch_size)]
    if jobs:
        bar = tqdm(total=sum(len(j.episodes) for j in jobs), desc=f"{label} · simulator", unit="episode",
                   disable=not show_progress)
        for result in ex.run(spec, jobs):
            stores[result.policy].add(result.records, result.arrays)
            bar.update(len(result.records))
        bar.close()
    return stores


def evaluation_setting(reader: DatasetReader, env_name: str, chunk: int, episodes: list[EvalEpisode]) -> dict:
    """What a policy's simulator results depend on besides the policy (its store's key)."""
    return {"env": env_name, "recipe_hash": reader.recipe_hash, "resolution": reader.resolution,
            "views": list(reader.views), "chunk": chunk, "episodes": [e.key for e in episodes],
            "n_chunks": [e.n_chunks for e in episodes]}


def real_success_table(profile: Profile, reader: DatasetReader, policies: list[str] | None = None,
                       executor: str | Executor = "local", show_progress: bool = True, say=print) -> dict:
    """``harness policies evaluate``: each policy's real success on the evaluation episodes (cached), per task
    and overall with a bootstrap interval."""
    from harness import runner as base
    from harness.suites.scoring import mean_metric

    env_name = reader.config["env"]
    cfg, chunk = profile.policies, profile.eval.chunk
    sources = resolve_policies(policies, profile, reader, False, show_progress, say, min_policies=1)
    episodes = _episodes(reader, env_name, cfg, chunk)
    identities = {p: policy_identity(p, s) for p, s in sources.items()}
    spec = WorkerSpec(env=env_name, resolution=reader.resolution, views=tuple(reader.views),
                      third_person_view=base.third_person_view(reader), chunk=chunk, policies=sources,
                      threads=cfg.threads)
    ex = make_executor(executor) if isinstance(executor, str) else executor
    try:
        stores = run_real(ex, spec, sources, identities, evaluation_setting(reader, env_name, chunk, episodes),
                          episodes, profile.eval.batch_size, "policies", show_progress)
    finally:
        ex.close()
    out = {}
    for p in sources:
        recs = [stores[p].records[e.key] for e in episodes]
        agg = mean_metric("real_success", np.array([float(r["success"]) for r in recs]), {},
                          profile.eval.bootstrap_resamples, profile.eval.seed)
        out[p] = {"real_success": agg.value, "ci_low": agg.ci_low, "ci_high": agg.ci_high, "episodes": len(recs),
                  "success_any_step": float(np.mean([r["success_any"] for r in recs])),
                  "per_task": {t: float(np.mean([r["success"] for r in recs if r["task"] == t]))
                               for t in sorted({r["task"] for r in recs})},
                  "simulator_seconds": round(sum(r["seconds"] for r in recs), 1),
                  "store": str(stores[p].dir)}
    return out


# ---- the run ---------------------------------------------------------------------------------------------------
def run_policy_suite(suite: str, models: list[str] | None = None, policies: list[str] | None = None,
                     profile: str | Profile = "quick", env: str | None = None, out: str | Path | None = None,
                     dataset: str | Path | None = None, executor: str | Executor = "local",
                     address: str | None = None, workers: int | None = None, overwrite: bool = False,
                     show_progress: bool = True, say=print,
                     checkpoints: dict | None = None, require_pretrained: bool = False,
                     device: str = "auto") -> Path:
    """Run a closed-loop suite; return the run directory."""
    from harness import runner as base
    from harness.models import ADAPTERS
    from harness.suites import SUITES

    suite_obj = SUITES.get(suite)()
    for name in models or ():
        ADAPTERS.get(name)
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    cfg = prof.policies
    data_dir = base.ensure_dataset(prof, env, dataset, show_progress, say)
    reader = DatasetReader(data_dir, verify=True)
    env_name = reader.config["env"]
    from harness.envs import env_backend_class

    if not env_backend_class(env_name).simulates:
        raise ConfigError(f"suite {suite}: dataset {reader.root} is recorded robot data ({env_name}) with no "
                          "simulator; policy evaluation runs every policy in the simulator (its real arm) and "
                          "starts the imagined rollouts from simulator episodes")
    third = base.third_person_view(reader)
    chunk = prof.eval.chunk
    identity = base.dataset_identity(reader, prof, say)
    policy_sources = resolve_policies(policies, prof, reader, suite_obj.learned_policies_only, show_progress, say)
    episodes = _episodes(reader, env_name, cfg, chunk)
    if not episodes:
        raise ConfigError(f"{reader.root}: no test episodes to take evaluation seeds from")

    # the world models: as every other suite loads them (checkpoints, shipped references, capability checks)
    # a model must imagine the views the policies see (and the third-person view the success judge reads)
    identities = {p: policy_identity(p, s) for p, s in policy_sources.items()}
    policy_views = _policy_views(policy_sources, identities)
    needed = tuple(dict.fromkeys([*policy_views, third]))
    planned, skipped = base._load_models(models, suite_obj, prof, reader, needed, show_progress, say, checkpoints,
                                         device)
    planned = closed_loop_rows(planned, suite_obj, cfg)
    # One common judge for every model (docs/protocols.md#policy-evaluation): it decides for the models without a
    # success or progress output, and judges every other model's imagined rollouts too, beside their own estimate,
    # so that r and MMRV compare across rows.
    judge = None
    if planned:
        from harness.judges.classifier import ensure_success_judge

        from harness.compute import resolve_device

        judge = ensure_success_judge(prof, reader, third, show_progress=show_progress, say=say,
                                     device=resolve_device(device))
    for pm in planned:
        pm.model.close()

    net_name = _metric_backbone(require_pretrained)
    setting = evaluation_setting(reader, env_name, chunk, episodes)
    run_dir = Path(out) if out is not None else default_run_dir(suite, env or env_name, prof.name)
    # what changes the numbers: the episodes, the policies' weights, each model's checkpoint, how jobs are cut
    fingerprint = json.loads(json.dumps({"suite": suite, "profile": prof.name, "setting": setting,
                                         # 2: records carry the common judge's verdict, policies act batch-invariant
                                         "records_version": RECORDS_VERSION,
                                         "policies": identities, "bootstrap": prof.eval.bootstrap_resamples,
                                         "seed": prof.eval.seed, "sessions_per_job": cfg.sessions_per_job,
                                         base.MODELS_KEY: {pm.key: model_identity(pm) for pm in planned}}))
    base._check_run_dir(run_dir, fingerprint, overwrite, judge.identity() if judge is not None else None)
    log = base.EpisodeLog(run_dir / base.EPISODES)
    spec = WorkerSpec(env=env_name, resolution=reader.resolution, views=tuple(reader.views),
                      third_person_view=third, chunk=chunk, policies=policy_sources,
                      models={pm.key: model_spec(pm) for pm in planned},
                      threads=cfg.threads)
    ex = make_executor(executor, address, workers) if isinstance(executor, str) else executor
    try:
        ex_info, stores, real = _run_phases(ex, spec, suite, suite_obj, prof, planned, policy_sources, identities,
                                            setting, episodes, reader, log, judge, third, skipped, run_dir,
                                            show_progress, say)
    finally:  # a failed job must not leave actors holding the cluster (a later step could never be placed)
        ex.close()

    # ---- results ----------------------------------------------------------------------------------------------
    from harness.suites import SuiteContext

    ctx = SuiteContext(reader=reader, eval=prof.eval, env=env_name, third_person_view=third,
                       views=tuple(policy_views), lpips=None, run_dir=run_dir, show_progress=show_progress)
    result = RunResult(suite=suite, created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                       harness_version=base._version(), git_hash=base.git_hash(), platform=base.platform_info(env_name),
                       profile=prof.name, config={**prof.eval.to_json(), "policies": cfg.to_json(),
                                                  "executor": ex_info},
                       seed=prof.eval.seed, metric_backbone=net_name, metric_provenance={},
                       dataset={"path": str(data_dir), **identity, "env": env_name,
                                "name": env or env_name, "resolution": reader.resolution, "views": list(reader.views),
                                "third_person_view": third},
                       skipped_models=skipped)
    for pm in planned:
        # one record per (policy, episode): the last written (a job recomputed after a kill appends no duplicate,
        # but a file from an older version might hold one)
        recs = list({r["key"]: r for r in log.of(pm.key) if r["policy"] in policy_sources}.values())
        caps = pm.model.capabilities()
        how = MODEL_VERDICT_JUDGE if caps.success else PROGRESS_TOKEN_JUDGE if caps.progress else judge.name
        metrics_ = suite_obj.aggregate(ctx, recs, True)
        if suite_obj.runs_reference_rows and caps.verdict_is_simulated and (
                labels := common_judge_labels(recs)) is not None:
            metrics_.update(judge_on_simulated_closed_loop(recs, labels, prof.eval.bootstrap_resamples, prof.eval.seed))
        _add_timing(metrics_, recs, real, policy_sources)
        result.models[pm.key] = ModelResult(display_name=pm.model.display_name, adapter=pm.model.name,
                                            variant=pm.model.variant, levers=pm.model.levers(),
                                            capabilities=caps.to_json(),
                                            progress_judge=how, metrics=metrics_)
    # each policy's training run (its family: the unit the ranking statistics leave out one at a time)
    result.policies = {p: {**identities[p], "training_run": policy_run(p), "real_store": str(stores[p].dir)}
                       for p in policy_sources}
    result.save(run_dir / base.RESULTS)
    say(f"results: {run_dir / base.RESULTS}")
    return run_dir


def _run_phases(ex, spec, suite, suite_obj, prof, planned, policy_sources, identities, setting, episodes, reader,
                log, judge, third, skipped, run_dir, show_progress, say) -> tuple[dict, dict, dict]:
    """The simulator, then every model x policy; returns what the executor says about itself, the real stores
    and the real records (policy -> episode key -> record)."""
    cfg, chunk = prof.policies, prof.eval.chunk
    say(f"suite {suite}: {len(policy_sources)} policies x {len(episodes)} episodes ({cfg.episodes_per_task} test "
        f"seeds of each of {len({e.task for e in episodes})} tasks, up to {max(e.n_chunks for e in episodes)} "
        f"chunks of {chunk}); models {', '.join(pm.key for pm in planned) or 'none'}; executor {ex.name}; "
        f"run dir {run_dir}")
    for name, why in skipped.items():
        say(f"  skipped {name}: {why}")
    from tqdm import tqdm

    # ---- phase 1: the simulator (cached per policy and setting) --------------------------------------------
    stores = run_real(ex, spec, policy_sources, identities, setting, episodes, prof.eval.batch_size, suite,
                      show_progress)
    real = {p: {e.key: stores[p].records[e.key] for e in episodes} for p in policy_sources}

    # ---- phase 2: the world models ----------------------------------------------------------------------------
    kind = REPLAY if suite_obj.mode == "replay" else CLOSED_LOOP
    for pm in planned:
        jobs = []
        for p in policy_sources:
            for job in cut_jobs(kind, p, episodes, cfg.sessions_per_job, model=pm.key):
                # done when every episode has its record (a run killed mid-append keeps only some of a job's)
                if all((pm.key, f"{p}|{e.key}") in log.done for e in job.episodes):
                    continue
                arrays = [stores[p].arrays(e.key) for e in job.episodes]
                job.start_frames = {v: np.stack([a[f"start/{v}"] for a in arrays]) for v in reader.views}
                job.start_proprio = start_proprio(arrays, job.episodes, spec, reader)
                if kind == REPLAY:
                    K = max(e.n_chunks for e in job.episodes)
                    acts = np.zeros((len(arrays), K) + arrays[0]["actions"].shape[1:], np.float32)
                    for i, a in enumerate(arrays):
                        acts[i, :len(a["actions"])] = a["actions"]
                    job.actions = acts
                jobs.append(job)
        if jobs:
            bar = tqdm(total=sum(len(j.episodes) for j in jobs), desc=f"{suite} · {pm.key}", unit="episode",
                       disable=not show_progress)
            for result in ex.run(spec, jobs):
                records = [r for r in _imagined_records(result, pm, real, judge, third)
                           if (pm.key, r["key"]) not in log.done]
                arrays = {rec["episode"]: arr for rec, arr in zip(result.records, result.arrays)}
                for r in records:  # the npz before its record line, as the real store does
                    write_episode_npz(imagined_dir(run_dir, pm.key, result.policy), r["episode"],
                                      arrays[r["episode"]])
                log.append(records)
                bar.update(len(records))
            bar.close()
    return ex.describe(), stores, real


_START_PROPRIO: dict[tuple, np.ndarray] = {}


def start_proprio(arrays: list[dict], episodes, spec: WorkerSpec, reader: DatasetReader) -> np.ndarray:
    """The state vectors at o_0 (B, P) of ``episodes``: as their real stores kept them, or, for a store written
    before they were kept, read from a reset of the simulator (deterministic per task and seed)."""
    missing = [e for e, a in zip(episodes, arrays) if "start_proprio" not in a
               and (spec.env, e.task, e.seed) not in _START_PROPRIO]
    if missing:
        from harness.envs import make_env

        with make_env(spec.env, resolution=reader.resolution, views=reader.views) as env:
            for e in missing:
                _START_PROPRIO[(spec.env, e.task, e.seed)] = np.asarray(env.reset(e.task, e.seed).state, np.float64)
    return np.stack([a["start_proprio"] if "start_proprio" in a else _START_PROPRIO[(spec.env, e.task, e.seed)]
                     for e, a in zip(episodes, arrays)])


def _episodes(reader, env_name, cfg, chunk) -> list[EvalEpisode]:
    from harness.envs import make_env

    env = make_env(env_name, resolution=reader.resolution, views=reader.views)
    try:
        return evaluation_episodes(reader, env, cfg.episodes_per_task, cfg.max_steps, chunk)
    finally:
        env.close()


def _policy_views(sources: dict[str, str], identities: dict[str, dict]) -> list[str]:
    """The views the image policies see (a served policy's: its mapping's)."""
    from harness.policies.learned import is_learned_policy_id, read_policy_meta

    views = []
    for p, s in sources.items():
        if is_learned_policy_id(p):
            views += [v for v in read_policy_meta(Path(s))["views"] if v not in views]
        elif identities[p].get("kind") == "openpi":
            views += [v for v in identities[p]["mapping"]["image_keys"] if v not in views]
    return views


def _metric_backbone(require_pretrained: bool) -> str:
    """No LPIPS is computed here; the alexnet-mlp policies see the LPIPS trunk's features, so its name is kept."""
    import metrics

    return metrics.backbone_name(require_pretrained=require_pretrained)


def _imagined_records(result, pm, real: dict, judge, third: str) -> list[dict]:
    caps = pm.model.capabilities()
    records = []
    for rec, arr in zip(result.records, result.arrays):
        r = {**rec, "model": pm.key, "policy": result.policy, "key": f"{result.policy}|{rec['episode']}",
             "success": bool(real[result.policy][rec["episode"]]["success"]),
             "real_progress": list(real[result.policy][rec["episode"]]["progress"]),
             "seconds": round(result.seconds / max(1, len(result.records)), 4)}
        if caps.success:
            if "model_success" not in rec:
                raise AdapterOutputError(f"adapter {pm.key!r}: declares Capabilities.success but returned no success "
                                         f"in Prediction.success for episode {rec['episode']}")
            r["imagined_success"], r["success_judge"] = bool(rec["model_success"]), MODEL_VERDICT_JUDGE
        elif caps.progress:
            if not rec.get("progress"):
                raise AdapterOutputError(f"adapter {pm.key!r}: declares a progress output but returned none for "
                                         f"episode {rec['episode']}")
            r["final_progress"] = float(rec["progress"][-1])
            # Sec. 4.2.3: the rollout succeeds when the progress predicted at the final step is 1.0
            r["imagined_success"], r["success_judge"] = bool(np.isclose(rec["progress"][-1], 1.0)), PROGRESS_TOKEN_JUDGE
        records.append(r)
    if records:
        t0 = time.perf_counter()
        frames = {third: np.stack([arr["final_frame"] for arr in result.arrays])}
        p = judge.success_probability(frames, [rec["instruction"] for rec in result.records])
        share = (time.perf_counter() - t0) / len(records)
        for r, prob in zip(records, p):
            # the common judge's verdict on every rollout; where it is the model's estimator too, its time is part
            # of the imagined evaluation's
            r.update(common_judge=judge.name, common_judge_probability=float(prob),
                     common_judge_success=bool(prob >= SUCCESS_THRESHOLD))
            if "imagined_success" not in r:
                r.update(success_probability=float(prob), imagined_success=r["common_judge_success"],
                         success_judge=judge.name, seconds=round(r["seconds"] + share, 4))
    return records


def _add_timing(out: dict, recs: list[dict], real: dict, policies) -> None:
    """Seconds one policy's evaluation takes: imagined (this model) against the simulator's own."""
    from harness.results import MetricValue

    per_policy_imagined = [sum(r["seconds"] for r in recs if r["policy"] == p) for p in policies]
    per_policy_real = [sum(r["seconds"] for r in real[p].values()) for p in policies]
    for name, values in (("imagined_seconds_per_policy", per_policy_imagined),
                         ("simulator_seconds_per_policy", per_policy_real)):
        v = float(np.mean(values)) if values else float("nan")
        out[name] = MetricValue(name, v, v, v, len(values), False, {})
