"""``harness data generate``: episodes in parallel worker processes, written shard by shard, resumable.

A shard is the unit of work: a worker rolls its episodes out and writes the HDF5 file atomically, then its
JSON sidecar (sha256 + episode summaries). A killed generation keeps every finished shard; the next call
verifies them by checksum against the plan and generates only the rest. The manifest is written last.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from importlib import metadata
from multiprocessing import get_context
from pathlib import Path

from harness.config import DataConfig
from harness.data import layout
from harness.data.identity import content_hash
from harness.data.plan import PLAN_VERSION, EpisodePlan, group_by_shard, plan_episodes
from harness.data.shards import finished_shard, write_shard, write_sidecar
from harness.errors import ConfigError

_WORKER_ENV = {}  # per process: (env, resolution, views) -> backend


def _backend(cfg: DataConfig):
    from harness.envs import make_env

    key = (cfg.env, cfg.resolution, cfg.views)
    if key not in _WORKER_ENV:
        _WORKER_ENV.clear()
        _WORKER_ENV[key] = make_env(cfg.env, resolution=cfg.resolution, views=cfg.views)
    return _WORKER_ENV[key]


def _record_planned(env, cfg: DataConfig, plan: EpisodePlan):
    """Roll out one planned episode in ``env`` (its policy, seed and step limit from the plan and config)."""
    from harness.data.episode import record_episode
    from harness.policies import make_policy, parse_policy_spec

    spec = env.task_spec(plan.task)
    max_steps = min(spec.max_steps, cfg.max_steps) if cfg.max_steps else spec.max_steps
    return record_episode(env, make_policy(plan.policy, env), plan.task, plan.seed, cfg.views, max_steps,
                          cfg.success_hold, noise=parse_policy_spec(plan.policy)[1])


def _generate_shard(cfg_json: dict, out: str, shard: str, plans_json: list[dict]) -> dict:
    """Worker entry point (picklable arguments only)."""
    cfg = DataConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg_json.items()})
    env = _backend(cfg)
    episodes = []
    for pj in plans_json:
        plan = EpisodePlan(**pj)
        episodes.append((plan, _record_planned(env, cfg, plan)))
    root = Path(out)
    record = write_shard(root / shard, cfg.env, episodes, cfg.compression_level)
    write_sidecar((root / shard).with_suffix(".json"), record)
    return record


def planned_episode_digests(cfg: DataConfig, episode_ids: list[str]) -> dict[str, dict[str, str]]:
    """Roll the planned episodes ``episode_ids`` of ``cfg`` out in this process, exactly as generation does, and
    return each one's array digests (``harness.data.identity``) without writing anything: what a check of
    machine-independence compares with a dataset's content record (``harness.data.reproduce``)."""
    from harness.data.identity import episode_digests

    plans = {p.episode_id: p for p in plan_episodes(cfg)}
    unknown = [e for e in episode_ids if e not in plans]
    if unknown:
        raise ConfigError(f"episodes {', '.join(unknown)} are not in the plan of this config "
                          f"({len(plans)} episodes, e.g. {next(iter(plans))})")
    env = _backend(cfg)
    out = {}
    for eid in episode_ids:
        rec = _record_planned(env, cfg, plans[eid])
        out[eid] = episode_digests(rec)
    return out


def versions(env: str | None = None) -> dict:
    """The versions a dataset was generated with: the harness's stack and platform ``env``'s own packages."""
    from harness.envs import env_backend_class

    out = {"python": platform.python_version(), "platform": platform.platform()}
    extra = env_backend_class(env).requirements if env else ()
    for pkg in dict.fromkeys(("dworldeval-harness", "metaworld", "mujoco", "numpy", "h5py", "torch") + extra):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    out["MUJOCO_GL"] = os.environ.get("MUJOCO_GL")
    return out


def validate_config(cfg: DataConfig) -> None:
    """Fail before any work on an unknown environment, task or view (a backend makes no simulator until reset), a
    view that one of the tasks lacks, or tasks of different action widths (world models read one width per
    dataset: ManiSkill's bimanual task, 16 dimensions, is a dataset of its own)."""
    from harness.envs import make_env

    with make_env(cfg.env, resolution=cfg.resolution, views=cfg.views) as env:
        for task in cfg.tasks:
            env.check_task_views(task, cfg.views)
        widths: dict[int, list[str]] = {}
        for task in cfg.tasks:
            widths.setdefault(len(env.action_bounds(task)[0]), []).append(task)
        if len(widths) > 1:
            groups = "; ".join(f"{w}: {', '.join(ts)}" for w, ts in sorted(widths.items()))
            raise ConfigError(f"{cfg.env}: a dataset holds one action width, but these tasks differ ({groups}); "
                              "generate them as separate datasets")
        expert = env.expert_policy()
        uncovered = [task for task in cfg.tasks if not expert.supports(env.task_spec(task))]
        if uncovered:
            raise ConfigError(f"{cfg.env}: the scripted expert does not cover task(s) {', '.join(uncovered)} "
                              f"(see `harness envs {cfg.env}` for each task's family); leave them out of --tasks")


def generate_dataset(cfg: DataConfig, out: Path, *, overwrite: bool = False, show_progress: bool = True,
                     splits: tuple[str, ...] | None = None) -> dict:
    """Generate (or finish generating) the dataset ``cfg`` in ``out``; returns the manifest.

    ``splits``: generate only the episodes of these splits (default: all). Shards are per split, so a later call
    for more splits keeps what is there and adds the rest; the manifest lists every finished shard and names the
    complete splits (``splits_generated``)."""
    from tqdm import tqdm

    validate_config(cfg)
    out = Path(out)
    plans = plan_episodes(cfg)
    plan_doc = {"format_version": layout.FORMAT_VERSION, "plan_version": PLAN_VERSION, "config": cfg.to_json(),
                "recipe_hash": cfg.recipe_hash(), "episodes": [p.to_json() for p in plans]}
    plan_path = out / layout.PLAN
    if plan_path.exists() and not overwrite:
        old = json.loads(plan_path.read_text())
        if old.get("recipe_hash") != plan_doc["recipe_hash"]:
            raise ConfigError(
                f"{out} holds a dataset of a different recipe (recipe hash {old.get('recipe_hash')}, "
                f"requested {plan_doc['recipe_hash']}); choose another --out or pass --overwrite")
    if overwrite:
        for name in (layout.SHARD_DIR, layout.MANIFEST, layout.PLAN):
            p = out / name
            shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
    (out / layout.SHARD_DIR).mkdir(parents=True, exist_ok=True)
    plan_path.write_text(json.dumps(plan_doc, indent=1))

    wanted = layout.SPLITS if splits is None else tuple(splits)
    for split in wanted:
        if split not in layout.SPLITS:
            raise ConfigError(f"split {split!r}: expected one of {', '.join(layout.SPLITS)}")
    shards = group_by_shard(plans)
    records, pending = {}, []
    for shard, members in shards.items():
        rec = finished_shard(out, shard, members)
        if rec is not None:
            records[shard] = rec
        elif members[0].split in wanted:
            pending.append(shard)
    t0 = time.perf_counter()
    n_pending = sum(len(shards[s]) for s in pending)
    n_wanted = sum(p.split in wanted for p in plans)
    bar = tqdm(total=n_wanted, initial=n_wanted - n_pending, unit="ep", desc=f"generate {out.name}",
               disable=not show_progress, file=sys.stderr)
    cfg_json = cfg.to_json()
    jobs = [(cfg_json, str(out), s, [p.to_json() for p in shards[s]]) for s in pending]
    if cfg.workers == 1 or len(jobs) <= 1:
        for job in jobs:
            records[job[2]] = _generate_shard(*job)
            bar.update(len(job[3]))
    elif jobs:
        # spawn, not fork: every worker makes its own GL context and MuJoCo model.
        with ProcessPoolExecutor(max_workers=min(cfg.workers, len(jobs)), mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(_generate_shard, *job): job for job in jobs}
            try:
                for fut in as_completed(futures):
                    job = futures[fut]
                    records[job[2]] = fut.result()
                    bar.update(len(job[3]))
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    bar.close()
    complete = tuple(sp for sp in layout.SPLITS if all(s in records for s, m in shards.items() if m[0].split == sp))
    manifest = build_manifest(cfg, plan_doc["recipe_hash"], [records[s] for s in shards if s in records],
                              generation_s=time.perf_counter() - t0,
                              resumed_shards=len(records) - len(pending), splits_generated=complete)
    tmp = out / (layout.MANIFEST + ".partial")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, out / layout.MANIFEST)
    return manifest


def build_manifest(cfg: DataConfig, recipe: str, shard_records: list[dict], generation_s: float,
                   resumed_shards: int, splits_generated: tuple[str, ...] = layout.SPLITS) -> dict:
    episodes = [e for r in shard_records for e in r["episodes"]]
    splits = {s: [e["episode_id"] for e in episodes if e["split"] == s] for s in layout.SPLITS}
    test = [e for e in episodes if e["split"] == "test"]
    rates: dict[str, dict[str, list]] = {}
    for e in episodes:
        rates.setdefault(e["task"], {}).setdefault(e["policy"], []).append(e["success"])
    return {
        "format_version": layout.FORMAT_VERSION,
        "plan_version": PLAN_VERSION,
        # what was asked for (the same on every machine) and what this machine generated (harness.data.identity)
        "recipe_hash": recipe,
        "content_hash": content_hash({e["episode_id"]: e["digests"] for e in episodes}),
        "config": cfg.to_json(),
        "versions": versions(cfg.env),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "generation_seconds_this_call": round(generation_s, 2),
        "resumed_shards": resumed_shards,
        "episodes": len(episodes),
        "steps": int(sum(e["length"] for e in episodes)),
        "bytes": int(sum(r["bytes"] for r in shard_records)),
        "splits": splits,
        "splits_generated": list(splits_generated),
        # Table 1's evaluation sets, by the simulator's verdict (harness.data.episode.episode_success)
        "test_success": [e["episode_id"] for e in test if e["success"]],
        "test_failure": [e["episode_id"] for e in test if not e["success"]],
        "success_rates": {t: {p: {"n": len(v), "success_rate": sum(v) / len(v)} for p, v in sorted(d.items())}
                          for t, d in rates.items()},
        "shards": shard_records,
    }
