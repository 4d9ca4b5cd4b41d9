"""``harness run``: one suite over several world models, resumable, into a run directory.

Run directory (names are constants below)::

    run.json          what the run is (suite, profile, eval config, dataset recipe hash, metric backbone and trunk): a resumed run
                      must match it, so results from different settings are never mixed
    episodes.jsonl    one record per (model, rollout), appended and fsynced batch by batch: a killed run loses at
                      most the batch in flight and recomputes nothing finished
    rollouts/<model>/<rollout>.npz    ground truth and imagined frames of a few rollouts (report strips)
    videos/<rollout>.webm             per strip rollout, the ground truth beside every model's (``harness.videos``)
    ground_truth/     what a suite computed from the simulator (e.g. physical round trips), cached
    results.json      the aggregates (``harness.results``), rewritten after every model
    report/           tables, plots and report.html, built by the command (``harness/cli.py``) after the run with
                      ``reports.build_report``: the harness package never imports ``reports``
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from harness.config import Profile, data_config_for, load_profile
from harness.data.plan import plan_episodes
from harness.data.reader import DatasetReader
from harness.errors import ConfigError
from harness.judges import PROGRESS_TOKEN_JUDGE, SUCCESS_THRESHOLD, SuccessJudge
from harness.models import ADAPTERS
from harness.paths import checkpoint_dir, default_dataset_dir, default_run_dir
from harness.reference_checkpoints import content_check, is_shipped, use_shipped
from harness.results import IMAGINE_SECONDS, PLATFORMS, ModelResult, RunResult
from harness.policy_eval.episodes import OPEN_LOOP, Job
from harness.policy_eval.executors import LocalExecutor, make_executor
from harness.policy_eval.worker import WorkerSpec, model_spec
from harness.rollout import batches_by_length
from harness.suites import SUITES, Suite, SuiteContext
from harness.training import ensure_trained, is_trained
from harness.suites.base import RolloutOutput
from harness.suites.scoring import imagine_seconds
from harness.world_model import CapabilityError, LoadContext, WorldModel

RUN_CONFIG = "run.json"
EPISODES = "episodes.jsonl"
#: [eval] keys that one suite alone reads
SUITE_EVAL_KEYS = {"sensitivity_windows": "sensitivity", "judge_episodes_per_task": "judge-imagined"}
RESULTS = "results.json"
ROLLOUTS = "rollouts"


# ---- episodes.jsonl ------------------------------------------------------------------------------------------
class EpisodeLog:
    """Append-only per-rollout records; a torn last line (a run killed mid-write) is dropped on open."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.records: list[dict] = []
        if path.exists():
            lines = path.read_text().splitlines()
            good = []
            for i, line in enumerate(lines):
                try:
                    self.records.append(json.loads(line))
                    good.append(line)
                except json.JSONDecodeError:
                    if i != len(lines) - 1:
                        raise ConfigError(f"{path}: line {i + 1} is not valid JSON (only a torn last line is "
                                          "repaired); fix or delete the file") from None
            if len(good) != len(lines):
                path.write_text("".join(g + "\n" for g in good))
        self.done = {(r["model"], r["key"]) for r in self.records}

    def append(self, records: list[dict]) -> None:
        with open(self.path, "a") as f:
            for r in records:
                f.write(json.dumps(r, allow_nan=False) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.records.extend(records)
        self.done.update((r["model"], r["key"]) for r in records)

    def of(self, model_key: str) -> list[dict]:
        return [r for r in self.records if r["model"] == model_key]


# ---- provenance ---------------------------------------------------------------------------------------------
def git_hash() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=10)
        return (out.stdout.strip() or None) if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def platform_info(env: str) -> dict:
    import torch
    from importlib import metadata

    return {"env": env, "machine": platform.machine(), "system": platform.system(), "cpus": os.cpu_count(),
            "device": "cuda" if torch.cuda.is_available() else "cpu", "python": platform.python_version(),
            "torch": torch.__version__, "lpips": metadata.version("lpips")}


# ---- the run ------------------------------------------------------------------------------------------------
@dataclass
class PlannedModel:
    model: WorldModel
    key: str
    #: what the model was loaded from (None for the reference rows another model brings along): a worker in
    #: another process builds it again from this (``harness.policy_eval``)
    context: LoadContext | None = None
    #: the row whose model brings this reference row along (``WorldModel.reference_models``); a worker rebuilds
    #: that model and takes the reference from it
    brought_by: "PlannedModel | None" = None


def ensure_dataset(profile: Profile, env: str | None, dataset: str | Path | None, show_progress: bool,
                   say=print, splits: tuple[str, ...] | None = None) -> Path:
    """The dataset directory for the run: ``dataset`` if given, else the profile's, generated when missing.

    ``splits``: the splits the caller reads (default: all). Only those are generated when the dataset is missing;
    a dataset that lacks some of them gets them added (what it has is kept)."""
    if dataset is not None:
        return Path(dataset)
    from harness.data import layout
    from harness.data.generate import generate_dataset

    cfg = data_config_for(profile, env=env)
    out = default_dataset_dir(cfg)
    needed = tuple(layout.SPLITS if splits is None else splits)
    have: tuple[str, ...] = ()
    if (out / layout.MANIFEST).exists():
        have = tuple(json.loads((out / layout.MANIFEST).read_text()).get("splits_generated", layout.SPLITS))
    missing = [s for s in needed if s not in have]
    if missing:
        todo = tuple(s for s in layout.SPLITS if s in have or s in needed)
        plans = [p for p in plan_episodes(cfg) if p.split in missing]
        say(f"{'no' if not have else 'an incomplete'} {cfg.env} dataset for profile {profile.name} at {out}; "
            f"generating its {', '.join(missing)} split{'s' if len(missing) > 1 else ''} first ({len(plans)} "
            f"episodes of {len(cfg.tasks)} tasks, {cfg.workers} workers)")
        generate_dataset(cfg, out, show_progress=show_progress, splits=todo)
    return out


def splits_to_generate(suite: Suite, models: list[str] | None, profile: Profile, env: str | None,
                       checkpoints: dict | None) -> tuple[str, ...] | None:
    """The splits a run of ``suite`` must generate: only the test split when nothing has to be trained first
    (every trainable model it runs has a finished or shipped checkpoint for this recipe, or is left out because
    it has none, and so has the success judge when the suite needs one); else all (None)."""
    from harness.judges.classifier import judge_model_key

    if suite.reads_train_split:
        return None
    recipe = data_config_for(profile, env=env).recipe_hash()

    def available(model: str) -> bool:
        return is_trained(checkpoint_dir(model, profile.name, recipe)) or is_shipped(model, profile.name, recipe)

    named = [m for m in (models or ()) if ADAPTERS.get(m).trainable and m not in (checkpoints or {})]
    if any(not available(m) for m in named):  # a model named in --models without a checkpoint is trained
        return None
    # the judge is trained when missing
    if suite.uses_imagined_success and not available(judge_model_key(profile.judge)):
        return None
    return ("test",)


def dataset_identity(reader: DatasetReader, profile: Profile, say=print) -> dict:
    """The dataset's recipe and content hashes (``harness.data.identity``) and, where the repository ships
    checkpoints for its recipe, how its content compares with the dataset they were trained on (said once)."""
    identity = {"recipe_hash": reader.recipe_hash, "content_hash": reader.content_hash,
                "test_content_hash": reader.content_hash_of("test"), "splits_generated": list(reader.splits_generated)}
    check = content_check(reader, profile.name)
    if check is not None:
        identity.update(shipped_content_hashes=check["shipped_content_hashes"], content_vs_shipped=check["summary"],
                        content_vs_shipped_differ={c: {g: v["differ"] for g, v in r["groups"].items()}
                                                   for c, r in check["records"].items()})
        say(f"dataset recipe {reader.recipe_hash}, content {reader.content_hash}: {check['summary']}")
    return identity


def load_context(profile: Profile, reader: DatasetReader, checkpoint: Path | None = None,
                 device: str = "auto") -> LoadContext:
    """What a model is built from for this profile and dataset, on ``device`` (``harness.compute.resolve_device``:
    every adapter trains and imagines there)."""
    from harness.compute import resolve_device

    return LoadContext(profile=profile, dataset_dir=reader.root, recipe_hash=reader.recipe_hash,
                       resolution=reader.resolution, views=reader.views,
                       action_dim=int(reader.load_episode(reader.episodes()[0], views=()).actions.shape[1]),
                       checkpoint_dir=checkpoint, device=resolve_device(device))


def _load_models(names: list[str] | None, suite: Suite, profile: Profile, reader: DatasetReader, views,
                 show_progress: bool, say, checkpoints: dict[str, Path] | None = None, device: str = "auto"
                 ) -> tuple[list[PlannedModel], dict[str, str]]:
    from harness.envs import env_backend_class

    explicit = names is not None
    checkpoints = dict(checkpoints or {})
    simulates = env_backend_class(reader.config["env"]).simulates
    names = list(ADAPTERS.names()) if names is None else names
    for name in checkpoints:
        if name not in names:
            raise ConfigError(f"--checkpoint {name}=...: {name!r} is not among the models of this run "
                              f"({', '.join(names)}); add it to --models")
        if not ADAPTERS.get(name).trainable:
            raise ConfigError(f"--checkpoint {name}=...: {name!r} is not a trainable model; it has no checkpoint")
    ev, planned, skipped, problems = profile.eval, [], {}, []
    base = load_context(profile, reader, device=device)
    for name in names:
        cls = ADAPTERS.get(name)
        if name in checkpoints:  # a checkpoint the user names is scored as it is, never trained here
            given = Path(checkpoints[name])
            if not given.is_dir():
                raise ConfigError(f"--checkpoint {name}={given}: no such directory")
            say(f"{name}: checkpoint {given} (given with --checkpoint)")
            ctx = dataclasses.replace(base, checkpoint_dir=given)
        elif cls.trainable:
            ctx = dataclasses.replace(base, checkpoint_dir=checkpoint_dir(name, profile.name, reader.recipe_hash))
            if not is_trained(ctx.checkpoint_dir):  # a fresh machine: the repository's own checkpoint, if any
                use_shipped(name, profile.name, reader.recipe_hash, ctx.checkpoint_dir, say)
            if not explicit and not is_trained(ctx.checkpoint_dir):
                # the default model set includes trained models only; naming one in --models trains it
                skipped[name] = (f"no checkpoint for profile {profile.name} and dataset recipe {reader.recipe_hash}: "
                                 f"name it in --models (or run `harness train --model {name}`) to train it")
                continue
            ctx = ensure_trained(cls, ctx, show_progress=show_progress, say=say)
        else:
            ctx = base
        model = cls.load(ctx)
        caps = model.capabilities()
        why = caps.problems(views, ev.chunk, reader.resolution, need_progress=suite.need_progress)
        if caps.privileged and not simulates:  # the oracle replays the simulator of the dataset's platform
            why.append(f"needs the simulator, and dataset {reader.root} is recorded robot data "
                       f"({reader.config['env']}) with none")
        if why and explicit:
            problems.append(f"{name}: " + "; ".join(why))  # refused before anything runs
            continue
        if why:
            skipped[name] = "; ".join(why)
            continue
        own = PlannedModel(model, model.result_key, ctx)
        planned.append(own)
        for reference in model.reference_models():  # e.g. tokenized-oracle beside dworldeval
            if any(pm.key == reference.result_key for pm in planned):
                continue  # one row per reference: the baselines of one dataset share their VAE and its vae-oracle
            rcaps = reference.capabilities()
            if (simulates or not rcaps.privileged) and not rcaps.problems(views, ev.chunk, reader.resolution,
                                                                           need_progress=suite.need_progress):
                planned.append(PlannedModel(reference, reference.result_key, brought_by=own))
        if suite.runs_no_memory_variant and caps.no_memory_variant:
            ablation = model.without_memory()
            planned.append(PlannedModel(ablation, ablation.result_key, ctx))
    if problems:
        raise CapabilityError(f"suite {suite.name!r} cannot run: " + " | ".join(problems))
    return planned, skipped


#: run.json's record of the success judge: written when a model first needs it (a run of models with a progress
#: output trains no judge), then every later call that judges must use the same one
JUDGE_KEY = "success_judge"
#: run.json's models (policy suites: registry key -> adapter, variant, checkpoint): a later call may add models
MODELS_KEY = "models"


def _check_run_dir(run_dir: Path, fingerprint: dict, overwrite: bool, judge: dict | None = None) -> None:
    """Create the run directory's ``run.json``, or check that the one there describes the same run.

    ``judge``: the identity of the success judge this call uses (None when no model of it needs one). The first
    call that judges records it; a later call with another judge is refused, so one run never mixes two.
    """
    path = run_dir / RUN_CONFIG
    if overwrite and run_dir.exists():
        import shutil

        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if path.exists():
        old = json.loads(path.read_text())
        diff = sorted(k for k in set(old) | set(fingerprint)
                      if k not in (JUDGE_KEY, MODELS_KEY) and old.get(k) != fingerprint.get(k))
        was, now = [old.get(k) for k in diff], [fingerprint.get(k) for k in diff]
        # a run may gain models: the ones it already has must be the same (checkpoint, variant)
        old_models, new_models = old.get(MODELS_KEY, {}), fingerprint.get(MODELS_KEY, {})
        changed = sorted(m for m in set(old_models) & set(new_models) if old_models[m] != new_models[m])
        if changed:
            diff.append(f"models ({', '.join(changed)})")
            was.append({m: old_models[m] for m in changed})
            now.append({m: new_models[m] for m in changed})
        if diff:
            raise ConfigError(f"{run_dir} holds a run with different {', '.join(diff)} "
                              f"(was {was}, now {now}); use another --out, or --overwrite to discard it")
        if set(new_models) - set(old_models):
            old = {**old, MODELS_KEY: {**old_models, **new_models}}
            path.write_text(json.dumps(old, indent=1) + "\n")
        if judge is not None and JUDGE_KEY in old and old[JUDGE_KEY] != judge:
            raise ConfigError(f"{run_dir} holds imagined successes judged by {old[JUDGE_KEY]}, not by this call's "
                              f"judge {judge} (retrained?); use another --out, or --overwrite to discard the run")
        if judge is not None and JUDGE_KEY not in old:
            path.write_text(json.dumps({**old, JUDGE_KEY: judge}, indent=1) + "\n")
    else:
        path.write_text(json.dumps({**fingerprint, **({JUDGE_KEY: judge} if judge is not None else {})},
                                   indent=1) + "\n")


def third_person_view(reader: DatasetReader) -> str:
    """The dataset's third-person view: its platform's (``EnvBackend.third_person_view``), else its first view."""
    from harness.envs import env_backend_class

    env_name = reader.config["env"]
    third = env_backend_class(env_name).third_person_view or reader.views[0]
    if third not in reader.views:
        raise ConfigError(f"dataset {reader.root} has no {third!r} view (the {env_name} third-person view); it has "
                          f"{', '.join(reader.views)}")
    return third


def judge_records(judge: SuccessJudge, requests, records: list[dict], outputs, episodes, view: str) -> None:
    """Set ``imagined_success``, ``success_probability`` and ``success_judge`` on each record from ``judge``'s
    verdict on the rollout's final imagined frame of ``view`` (requests, records and outputs in the same order),
    given the episode's instruction."""
    if not records:
        return
    final = {view: np.stack([o.frames[view][-1] for o in outputs])}
    instructions = [episodes[r.ref.episode_id].instruction for r in requests]
    probability = judge.success_probability(final, instructions)
    for rec, p in zip(records, probability):
        rec["success_probability"] = float(p)
        rec["imagined_success"] = bool(p >= SUCCESS_THRESHOLD)
        rec["success_judge"] = judge.name


def _judged_keys(suite: Suite, planned: list[PlannedModel]) -> set[str]:
    """The models whose imagined success the success judge decides: none unless the suite scores imagined
    success, then those without a progress output (the others judge themselves by their progress token)."""
    if not suite.uses_imagined_success:
        return set()
    return {pm.key for pm in planned if suite.judges_every_model or not pm.model.capabilities().progress}


def _save_strip(run_dir: Path, key: str, req, output, gt: np.ndarray, view: str, chunk: int) -> None:
    model_dir = run_dir / ROLLOUTS / key
    model_dir.mkdir(parents=True, exist_ok=True)
    pred = output.frames[view]
    n = min(len(gt), len(pred))
    name = req.key.replace("/", "__") + ".npz"
    tmp = model_dir / (name + ".tmp.npz")
    np.savez_compressed(tmp, gt=gt[:n], pred=pred[:n], chunk=np.array(chunk))
    tmp.replace(model_dir / name)


def run_suite(suite: str, models: list[str] | None = None, profile: str | Profile = "quick", env: str | None = None,
              out: str | Path | None = None, dataset: str | Path | None = None, require_pretrained: bool = False,
              overwrite: bool = False, show_progress: bool = True, say=print,
              checkpoints: dict[str, str | Path] | None = None, device: str = "auto", executor="local",
              address: str | None = None, workers: int | None = None) -> Path:
    """Run ``suite`` for ``models`` (default: every registered adapter that can run it); return the run dir.

    ``executor``: where the rollouts run ("local": this process; "ray": Ray actors, ``address`` and ``workers``
    as for policy evaluation, ``harness/policy_eval/executors.py``); the results do not depend on it.

    ``checkpoints``: model name -> checkpoint directory to score instead of the profile's own (``harness run
    --checkpoint NAME=DIR``; an ablation's checkpoint, say); such a model is loaded as it is, never trained.
    """
    import metrics

    suite_obj: Suite = SUITES.get(suite)()
    for name in models or ():
        ADAPTERS.get(name)  # a typo fails now, not after minutes of data generation
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    splits = splits_to_generate(suite_obj, models, prof, env, checkpoints) if dataset is None else None
    data_dir = ensure_dataset(prof, env, dataset, show_progress, say, splits=splits)
    reader = DatasetReader(data_dir, verify=True)
    env_name = reader.config["env"]
    # a dataset the profile names is from the right platform by construction; a given one is checked
    if env is not None and dataset is not None and data_config_for(prof, env=env).env != env_name:
        raise ConfigError(f"--env {env!r} but the dataset {data_dir} is from {env_name!r}")
    label = env or env_name  # the platform, or the profile's dataset of that name on it (Table 4's row group)
    third = third_person_view(reader)
    views = suite_obj.views(reader.views, third)
    from harness.compute import resolve_device

    net = metrics.lpips_net(require_pretrained=require_pretrained, device=resolve_device(device))
    identity = dataset_identity(reader, prof, say)
    planned, skipped = _load_models(models, suite_obj, prof, reader, views, show_progress, say, checkpoints,
                                    device)
    judged = _judged_keys(suite_obj, planned)
    judge = None
    if judged:  # models without a progress output: the success judge decides their imagined success
        from harness.judges.classifier import ensure_success_judge

        judge = ensure_success_judge(prof, reader, third, show_progress=show_progress, say=say,
                                     device=resolve_device(device))
        say(f"imagined success of {', '.join(sorted(judged))}: judged by {judge.name} on the final imagined frame")

    run_dir = Path(out) if out is not None else default_run_dir(suite, label, prof.name)
    # what changes the numbers (not the batch size or how many strips are saved), JSON-normalised; a key that
    # only one suite reads is left out of the others' (so their runs from before the key existed still resume)
    # and, at its default, out of that suite's own where the key came after the suite (the judge-imagined cap)
    ignored = {"batch_size", "rollout_strips"} | {k for k, owner in SUITE_EVAL_KEYS.items() if owner != suite}
    if prof.eval.judge_episodes_per_task == 0:
        ignored.add("judge_episodes_per_task")
    scoring = {k: v for k, v in prof.eval.to_json().items() if k not in ignored}
    fingerprint = json.loads(json.dumps({"suite": suite, "profile": prof.name, "eval": scoring,
                                         **({"checkpoints": {k: str(v) for k, v in sorted(checkpoints.items())}}
                                            if checkpoints else {}),
                                         # a resumed run never mixes two datasets' content (of the split the
                                         # suites read, whatever other splits are generated meanwhile)
                                         "recipe_hash": reader.recipe_hash,
                                         "test_content_hash": identity["test_content_hash"],
                                         "metric_backbone": net.name,
                                         # which trunk file: a resume never mixes two
                                         "metric_trunk": {k: net.provenance.get(k) for k in ("source", "sha256")}}))
    _check_run_dir(run_dir, fingerprint, overwrite, judge.identity() if judge is not None else None)
    log = EpisodeLog(run_dir / EPISODES)
    for key in sorted(judged):  # records a run scored before the judge existed cannot be judged now
        unjudged = [r["key"] for r in log.of(key) if "success_judge" not in r]
        if unjudged:
            raise ConfigError(f"{run_dir}: {len(unjudged)} records of {key} were scored without a success judge "
                              f"(e.g. {unjudged[0]}); use another --out, or --overwrite to score them again")
    ctx = SuiteContext(reader=reader, eval=prof.eval, env=env_name, third_person_view=third, views=views,
                       lpips=net, run_dir=run_dir, show_progress=show_progress)
    requests = suite_obj.requests(ctx)
    say(f"suite {suite}: {len(requests)} rollouts x {len(planned)} models ({', '.join(p.key for p in planned)})"
        f"; dataset {data_dir}; metric {net.name}; run dir {run_dir}")
    for name, why in skipped.items():
        say(f"  skipped {name}: {why}")
    suite_obj.prepare(ctx, requests)
    from harness.envs import env_backend_class

    # a suite whose strips show the simulator's own rollout has none on recorded data
    strips = 0 if suite_obj.strips_need_simulator and not env_backend_class(env_name).simulates \
        else prof.eval.rollout_strips
    strip_keys = set(suite_obj.strip_requests(requests, strips))
    strip_refs = {r.key: r.ref for r in requests if r.key in strip_keys}

    result = RunResult(suite=suite, created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                       harness_version=_version(), git_hash=git_hash(), platform=platform_info(env_name),
                       profile=prof.name, config=prof.eval.to_json(), seed=prof.eval.seed,
                       metric_backbone=net.name, metric_provenance=net.provenance,
                       dataset={"path": str(data_dir), **identity, "env": env_name,
                                "name": label,
                                "resolution": reader.resolution, "views": list(reader.views),
                                "third_person_view": third},
                       skipped_models=skipped)
    from tqdm import tqdm

    def score_and_log(key: str, batch, outputs, episodes, seconds_each: float) -> None:
        records = suite_obj.score(ctx, batch, outputs, episodes)
        if key in judged:
            judge_records(judge, batch, records, outputs, episodes, third)
        for req, o, rec in zip(batch, outputs, records):
            rec["model"] = key
            # what this rollout's imagination cost: its share of its batch's seconds on the worker (a cached one:
            # reading it back), so results.json can say what each row of a run cost (imagine_seconds)
            rec["seconds"] = round(seconds_each, 4)
            if req.key in strip_keys:
                gt = suite_obj.strip_ground_truth(ctx, req, episodes[req.ref.episode_id])
                _save_strip(run_dir, key, req, o, gt, third, prof.eval.chunk)
        log.append(records)  # after the strips: a record implies its files exist

    # rows that are a function of another row's rollouts (tokenized-oracle of the oracle's) ride on its pass; what
    # they still miss afterwards (a run resumed between the two) they imagine themselves in their own turn
    riders = {key: [pm for pm in planned if pm.model.derived_from == key] for key in {pm.key for pm in planned}}
    def _aggregate(pm) -> None:
        caps = pm.model.capabilities()
        # what decided this model's imagined success (results.json keeps the field's first name, progress_judge)
        success_judge = judge.name if pm.key in judged else PROGRESS_TOKEN_JUDGE if caps.progress else None
        records = sorted(log.of(pm.key), key=lambda r: order.get(r["key"], len(order)))
        result.models[pm.key] = ModelResult(
            display_name=pm.model.display_name, adapter=pm.model.name, variant=pm.model.variant,
            levers=pm.model.levers(),
            capabilities=caps.to_json(), progress_judge=success_judge,
            metrics={**suite_obj.aggregate(ctx, records, success_judge is not None),
                     IMAGINE_SECONDS: imagine_seconds(records)})
        result.rollouts = _strip_entries(run_dir, result.models, third, strip_refs)
        result.save(run_dir / RESULTS)

    # every batch of every model is a job run by the executor (local: a worker in this process, lent the models
    # loaded above; ray: actors that build them again from the same load contexts), scored here as each arrives
    spec = WorkerSpec(env=env_name, resolution=reader.resolution, views=tuple(reader.views),
                      third_person_view=third, chunk=prof.eval.chunk, policies={},
                      models={pm.key: model_spec(pm) for pm in planned}, dataset=str(reader.root),
                      # this process's thread count everywhere: CPU kernels round differently with another one,
                      # and a model's greedy decoding can follow (a Ray actor would otherwise use its CPU share)
                      threads=torch.get_num_threads())
    ex = make_executor(executor, address, workers) if isinstance(executor, str) else executor
    if isinstance(ex, LocalExecutor):
        ex.lend({pm.key: pm.model for pm in planned})
    # the records' order for the aggregates: a fresh run's batch order, whatever order the results arrive in
    order = {r.key: i for i, r in enumerate(r for b in batches_by_length(requests, prof.eval.batch_size) for r in b)}
    score_views = tuple(dict.fromkeys([*views, third]))
    try:
        for pm in planned:
            todo = [r for r in requests if (pm.key, r.key) not in log.done
                    or any((rider.key, r.key) not in log.done for rider in riders[pm.key])]
            if todo:
                bar = tqdm(total=len(todo), desc=f"{suite} · {pm.key}", unit="rollout", disable=not show_progress,
                           file=sys.stderr)
                jobs = {j.key: j for j in (Job(OPEN_LOOP, "", (), model=pm.key, requests=tuple(b), views=tuple(views))
                                           for b in batches_by_length(todo, prof.eval.batch_size))}
                for done in ex.run(spec, list(jobs.values())):
                    batch = list(jobs[done.key].requests)
                    got = {rec["request"]: arr for rec, arr in zip(done.records, done.arrays)}
                    outputs = [RolloutOutput(frames={v: got[r.key][f"frames/{v}"] for v in views},
                                             progress=got[r.key].get("progress")) for r in batch]
                    episodes = {r.ref.episode_id: reader.load_episode(r.ref, views=score_views) for r in batch}
                    own = [i for i, r in enumerate(batch) if (pm.key, r.key) not in log.done]
                    if own:
                        score_and_log(pm.key, [batch[i] for i in own], [outputs[i] for i in own], episodes,
                                      done.seconds / len(batch))
                    # a batch imagined again only for its riders (a run resumed between the two) is theirs to pay
                    pass_share = 0.0 if own else done.seconds / len(batch)
                    for rider in riders[pm.key]:
                        missing = [i for i, r in enumerate(batch) if (rider.key, r.key) not in log.done]
                        if missing:
                            t0 = time.perf_counter()  # a rider's cost: deriving its rollouts from the pass's
                            derived = rider.model.derive([outputs[i] for i in missing])
                            score_and_log(rider.key, [batch[i] for i in missing], derived, episodes,
                                          pass_share + (time.perf_counter() - t0) / len(missing))
                    bar.update(len(batch))
                bar.close()
            _aggregate(pm)
    finally:
        ex.close()
    for pm in planned:
        pm.model.close()
    _write_videos(run_dir, result, say)
    result.save(run_dir / RESULTS)
    say(f"results: {run_dir / RESULTS}")
    return run_dir


def run_over_platforms(suite: str, envs: list[str], profile: str | Profile = "quick", out: str | Path | None = None,
                       say=print, **kwargs) -> Path:
    """``suite`` on each platform of ``envs`` into ``<out>/<env>/``, listed in ``<out>/platforms.json``
    (``PLATFORMS``); returns ``out`` (``reports.build_report`` of it: the report over all of them).

    Only a suite with tables over platforms (``Suite.platform_tables``: fidelity, the paper's Table 4, one row
    group per platform) compares them; each platform's run is an ordinary run directory, resumed and reported
    on its own.
    """
    if not SUITES.get(suite).platform_tables:
        comparing = [n for n in SUITES.names() if SUITES.get(n).platform_tables]
        raise ConfigError(f"suite {suite}: has no table over platforms (suites that compare platforms: "
                          f"{', '.join(comparing) or 'none'}); run it with one --env at a time")
    if len(set(envs)) != len(envs) or not envs:
        raise ConfigError(f"--env: expected distinct platform names, got {envs}")
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    run_dir = Path(out) if out is not None else default_run_dir(suite, "platforms", prof.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    doc = {"suite": suite, "platforms": list(envs)}
    marker = run_dir / PLATFORMS
    if marker.exists() and json.loads(marker.read_text()) != doc and not kwargs.get("overwrite"):
        raise ConfigError(f"{run_dir} holds a run over platforms {json.loads(marker.read_text())['platforms']}, "
                          f"not {list(envs)}; choose another --out or pass --overwrite")
    marker.write_text(json.dumps(doc, indent=1) + "\n")
    for env in envs:
        say(f"platform {env}: suite {suite} into {run_dir / env}")
        run_suite(suite, profile=prof, env=env, out=run_dir / env, say=say, **kwargs)
    return run_dir


def _strip_entries(run_dir: Path, models, view: str, refs: dict | None = None) -> list[dict]:
    """The rollouts entries of results.json; ``refs`` (request key -> EpisodeRef), this run's strip requests,
    adds each strip's task and verdict (D_succ / D_fail), which the report's strips and videos show. With refs,
    files of other rollouts (left by an earlier run of this directory with another ``rollout_strips``) are not
    listed."""
    from harness.suites.strips import verdict

    refs = refs or {}
    out = []
    for key in models:
        d = run_dir / ROLLOUTS / key
        for f in sorted(d.glob("*.npz")) if d.exists() else []:
            if f.name.endswith(".tmp.npz"):
                continue
            rollout = f.stem.replace("__", "/")  # suite keys are "<condition>/<episode_id>"
            if refs and rollout not in refs:
                continue
            entry = {"model": key, "rollout": rollout, "episode_id": rollout.split("/", 1)[-1], "view": view,
                     "file": f"{ROLLOUTS}/{key}/{f.name}"}
            if rollout in refs:  # the request's own episode (a sensitivity key also names the window's t)
                entry |= {"episode_id": refs[rollout].episode_id, "task": refs[rollout].task,
                          "verdict": verdict(refs[rollout])}
            out.append(entry)
    return out


def _write_videos(run_dir: Path, result: RunResult, say) -> None:
    """The strip rollouts as videos (ground truth beside every model), recorded in their rollouts entries.

    Written once every model is done (a video shows all of them); a failure to encode costs the videos only,
    never the numbers: it is reported and the run goes on.
    """
    from harness.errors import RolloutFileError
    from harness.videos import VideoError, write_rollout_videos

    if not result.rollouts:
        return
    try:
        videos = write_rollout_videos(run_dir, result)
    except (RolloutFileError, VideoError) as e:
        say(f"warning: no rollout videos: {e}")
        return
    except ImportError as e:  # opencv is a dependency; a broken install should not cost the run's numbers
        say(f"warning: no rollout videos: opencv cannot be imported ({e}); "
            "`pip install opencv-python-headless` and run the same command again")
        return
    for entry in result.rollouts:
        rel = videos.get(str(entry.get("rollout", entry.get("episode_id", ""))))
        if rel:
            entry["video"] = rel


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("dworldeval-harness")
    except metadata.PackageNotFoundError:
        return "unknown"
