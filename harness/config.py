"""Profiles (``smoke`` | ``quick`` | ``paper``): configuration, not forks (``docs/profiles.md``).

A profile is a TOML file in ``harness/profiles/``; each table maps onto a frozen dataclass whose fields are
type-checked, so a wrong value fails with the file, the key and what was expected.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from harness.errors import ConfigError, close_matches, did_you_mean

PROFILE_NAMES = ("smoke", "quick", "paper")


@dataclass(frozen=True)
class DataConfig:
    """How a dataset is generated. Field order is the manifest's order."""

    env: str
    tasks: tuple[str, ...]
    episodes_per_task: int
    resolution: int
    views: tuple[str, ...]
    failure_share: float  # share of episodes from suboptimal policies (the simulator decides failure)
    failure_policies: tuple[str, ...]
    max_steps: int  # cap on episode length; 0 = each task's own horizon
    success_hold: int  # steps recorded after the success flag first rises
    val_fraction: float
    test_fraction: float  # share of each task's expert episodes dealt to the test split
    # share of each task's failure-policy episodes dealt to the test split: larger than test_fraction because
    # only some of them fail (the simulator decides), and Table 1's Failure column needs enough that do
    failure_test_fraction: float
    shard_size: int  # episodes per HDF5 file: the unit of parallel work and of resumption
    seed: int
    workers: int
    compression_level: int  # gzip level of the lossless frames (0-9)

    def __post_init__(self) -> None:
        checks = [
            (self.episodes_per_task >= 1, "episodes_per_task", ">= 1"),
            (self.resolution >= 8, "resolution", ">= 8"),
            (0.0 <= self.failure_share <= 1.0, "failure_share", "in [0, 1]"),
            (self.failure_share == 0 or len(self.failure_policies) > 0, "failure_policies",
             "at least one policy when failure_share > 0"),
            (self.max_steps >= 0, "max_steps", ">= 0"),
            (self.success_hold >= 0, "success_hold", ">= 0"),
            (0.0 <= self.val_fraction < 1.0, "val_fraction", "in [0, 1)"),
            (0.0 <= self.test_fraction < 1.0, "test_fraction", "in [0, 1)"),
            (self.val_fraction + self.test_fraction < 1.0, "val_fraction + test_fraction", "< 1"),
            (0.0 <= self.failure_test_fraction < 1.0, "failure_test_fraction", "in [0, 1)"),
            (self.val_fraction + self.failure_test_fraction < 1.0, "val_fraction + failure_test_fraction", "< 1"),
            (self.shard_size >= 1, "shard_size", ">= 1"),
            (self.workers >= 1, "workers", ">= 1"),
            (0 <= self.compression_level <= 9, "compression_level", "in 0..9"),
            (len(self.tasks) >= 1, "tasks", "at least one task"),
            (len(self.views) >= 1, "views", "at least one view"),
        ]
        for ok, key, expected in checks:
            if not ok:
                raise ConfigError(f"data config: {key} must be {expected}, got {getattr(self, key, None)!r}")
        from harness.policies import parse_policy_spec

        for spec in self.failure_policies:
            parse_policy_spec(spec)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def recipe_hash(self) -> str:
        """The dataset's machine-independent identity: everything that changes the data (the worker count does
        not), with the plan and data-format versions (``harness.data.identity``)."""
        from harness.data.identity import recipe_hash
        from harness.data.layout import FORMAT_VERSION
        from harness.data.plan import PLAN_VERSION  # the same config under another plan is other data

        return recipe_hash(self.to_json(), PLAN_VERSION, FORMAT_VERSION)


@dataclass(frozen=True)
class EvalConfig:
    """How the suites run (``docs/protocols.md``, ``docs/profiles.md#the-eval-table``)."""

    chunk: int  # Δ: actions per world-model step (the paper's chunk length, 2..8)
    batch_size: int  # sessions per adapter call
    max_episodes: int  # cap per test subset (D_succ, D_fail), first by episode id; 0 = all
    round_trip_horizons: tuple[int, ...]  # H of Sec. 4.2.2 (paper: 5, 10, 15, 20)
    round_trip_episodes: int  # test episodes long enough for H·Δ forward steps, first by id; 0 = all
    corruption_p: tuple[float, ...]  # App. B: swap probability of each chunk
    bootstrap_resamples: int  # 95% intervals over episodes (over policies for r and MMRV)
    # rollouts per model saved for the report's strips and videos; at least one D_succ and one D_fail episode
    # (from different tasks where there are), so 1 gives 2
    rollout_strips: int
    seed: int  # derangements, corruption draws and bootstrap resampling
    # the sensitivity suite's one-chunk windows (test windows where the ground truth moves); has a default so
    # a profile written before the suite existed still reads
    sensitivity_windows: int = 64
    # the judge-imagined suite's episodes: this many of every task in each split, successful and failed in turn (0:
    # all); a cap that keeps every task, where ``max_episodes`` (first by id) would keep the first few tasks
    judge_episodes_per_task: int = 0

    def __post_init__(self) -> None:
        checks = [
            (self.chunk >= 1, "chunk", ">= 1"),
            (self.batch_size >= 1, "batch_size", ">= 1"),
            (self.max_episodes >= 0, "max_episodes", ">= 0"),
            (len(self.round_trip_horizons) >= 1 and all(h >= 1 for h in self.round_trip_horizons),
             "round_trip_horizons", "a non-empty list of integers >= 1"),
            (self.round_trip_episodes >= 0, "round_trip_episodes", ">= 0"),
            (len(self.corruption_p) >= 1 and all(0.0 <= p <= 1.0 for p in self.corruption_p),
             "corruption_p", "a non-empty list of probabilities in [0, 1]"),
            (self.bootstrap_resamples >= 1, "bootstrap_resamples", ">= 1"),
            (self.rollout_strips >= 0, "rollout_strips", ">= 0"),
            (self.sensitivity_windows >= 2, "sensitivity_windows", ">= 2 (the other-chunk condition needs two)"),
            (self.judge_episodes_per_task >= 0, "judge_episodes_per_task", ">= 0 (0: every episode)"),
        ]
        for ok, key, expected in checks:
            if not ok:
                raise ConfigError(f"eval config: {key} must be {expected}, got {getattr(self, key, None)!r}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


#: what a success judge can learn from frames (``JudgeConfig.target``)
JUDGE_TARGETS = ("success", "goal-distance")


@dataclass(frozen=True)
class JudgeConfig:
    """The success judge (``harness.judges.classifier``): a frame classifier of the third-person view that decides
    imagined success for world models without a progress output (``docs/protocols.md#success-judge``). Every
    field has a default, so a profile without a ``[judge]`` table still reads."""

    # what the network learns from each frame: "success", the simulator's flag (a classifier); or
    # "goal-distance", the predicate judge: log(d / r) of the distance d the task's success predicate thresholds
    # at radius r (EnvBackend.goal_distances), regressed, success read as d <= r (Meta-World only)
    target: str = "success"
    channels: tuple[int, ...] = (16, 32, 64, 64)  # conv stages, each halving the frame (then pooled to 4x4)
    embedding_dim: int = 32  # the learned instruction embedding that modulates every stage (FiLM)
    hidden: int = 128  # width of the classifier head
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    steps: int = 2000  # update cap
    seconds: float = 150.0  # wall-clock cap of training (the schedule decays on time when it binds)
    # share of each batch drawn from the episodes' final frames (class-balanced among them): an imagined
    # rollout is judged on its final frame, so those frames weigh more than their count in the data
    final_frame_share: float = 0.25
    shift_pixels: int = 2  # random translation of training frames, up to this many pixels
    # simulator rollouts of each of the profile's learned policies on this many train-split seeds a task, added to
    # the training frames at every chunk boundary (harness/judges/policy_frames.py: the policies' own near misses
    # and shortcuts, which the dataset's experts and scripted failures lack); 0: the dataset's frames only
    policy_episodes: int = 0
    checkpoint_every: int = 200  # updates between resumable checkpoints
    seed: int = 0
    # torch CPU threads while the judge trains or judges (0: torch's default). Its convolutions are small: on a
    # 2-core machine that another job also uses, 2 threads took 870 ms an update at 64² against 50 ms for 1
    threads: int = 0

    def __post_init__(self) -> None:
        checks = [
            (self.target in JUDGE_TARGETS, "target", f"one of {', '.join(map(repr, JUDGE_TARGETS))}"),
            (len(self.channels) >= 1 and all(c >= 1 for c in self.channels), "channels",
             "a non-empty list of integers >= 1"),
            (self.embedding_dim >= 1, "embedding_dim", ">= 1"),
            (self.hidden >= 1, "hidden", ">= 1"),
            (self.batch_size >= 2, "batch_size", ">= 2 (a batch holds both classes)"),
            (self.lr > 0, "lr", "> 0"),
            (self.weight_decay >= 0, "weight_decay", ">= 0"),
            (self.steps >= 1, "steps", ">= 1"),
            (self.seconds > 0, "seconds", "> 0"),
            (0.0 <= self.final_frame_share <= 1.0, "final_frame_share", "in [0, 1]"),
            (self.shift_pixels >= 0, "shift_pixels", ">= 0"),
            (self.policy_episodes >= 0, "policy_episodes", ">= 0 (0: the dataset's frames only)"),
            (self.checkpoint_every >= 1, "checkpoint_every", ">= 1"),
            (self.threads >= 0, "threads", ">= 0 (0: torch's default)"),
        ]
        for ok, key, expected in checks:
            if not ok:
                raise ConfigError(f"judge config: {key} must be {expected}, got {getattr(self, key, None)!r}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class PolicyConfig:
    """The learned image-based policies that the policy-evaluation suites rank (``harness.policies.learned``,
    ``harness policies train``), and how each one is evaluated (``docs/protocols.md#policy-evaluation``). Every
    field has a default, so a profile without a ``[policies]`` table still reads.

    Two architectures make the family: ``bc-cnn`` (a FiLM CNN trained end to end by behaviour cloning on action
    chunks) saved at each of ``cnn_snapshots`` updates, and trained again on ``small_data_fraction`` of the
    demonstrations; ``alexnet-mlp`` (an MLP on frozen ImageNet AlexNet features, the LPIPS trunk) saved at each
    of ``mlp_snapshots``. Each snapshot is a policy id (``bc-cnn@1000``)."""

    views: tuple[str, ...] = ("corner",)  # the views a policy sees (a world model must imagine them)
    cnn_channels: tuple[int, ...] = (32, 64, 128, 128)
    embedding_dim: int = 32  # the learned instruction embedding (FiLM on every stage)
    hidden: int = 256
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    shift_pixels: int = 4  # random translation of training frames (the augmentation of visual BC)
    cnn_snapshots: tuple[int, ...] = (150, 600, 2400)
    small_data_fraction: float = 0.2  # bc-cnn-small: this share of each task's demonstrations, final snapshot
    # more expert demonstrations than the dataset's train split holds: the scripted expert on this many fresh
    # seeds a task (from ``demonstration_seed``, far from the dataset's seeds), recorded for the policies only
    extra_demonstrations_per_task: int = 0
    demonstration_seed: int = 100000
    mlp_snapshots: tuple[int, ...] = (300, 3000)
    # independent training runs beyond the three families above, for rankings over independent units: bc-cnn and
    # alexnet-mlp trained again from these seeds (families ``bc-cnn-seed<s>``, ``alexnet-mlp-seed<s>``), each saved
    # at ``seed_snapshots`` updates (a family of alexnet-mlp at the last of them)
    cnn_seeds: tuple[int, ...] = ()
    mlp_seeds: tuple[int, ...] = ()
    seed_snapshots: tuple[int, ...] = (300, 1200)
    seconds: float = 600.0  # wall-clock cap of each training (the last snapshot is saved when it binds)
    seed: int = 0
    threads: int = 1  # torch CPU threads while a policy trains or acts (0: torch's default)
    # training runs (families) trained at once, each in its own process with ``threads`` threads: bitwise the
    # policies of one after another (unless the ``seconds`` cap binds), in about 1 / workers of the time on as
    # many idle cores
    workers: int = 1
    # evaluation: the first ``episodes_per_task`` test seeds of every task of the dataset, each run for the task's
    # horizon capped at ``max_steps`` (in whole chunks), real and imagined alike
    episodes_per_task: int = 3
    max_steps: int = 120
    # imagined rollouts a job runs as one batch of sessions (a world model's throughput grows with the batch; the
    # jobs are what an executor spreads over its workers)
    sessions_per_job: int = 15
    # the rows that explain a closed-loop failure, beside each model (policy-eval only): its reference rows run in
    # the closed loop (tokenized-oracle, vae-oracle: exact dynamics, the policy sees the simulator through the
    # model's code) and its no-memory variant (Fig. 6's w/o history); each costs about one more model's rollouts
    explaining_rows: bool = True

    def __post_init__(self) -> None:
        checks = [
            (len(self.views) >= 1, "views", "a non-empty list of view names"),
            (len(self.cnn_channels) >= 1 and all(c >= 1 for c in self.cnn_channels), "cnn_channels",
             "a non-empty list of integers >= 1"),
            (self.embedding_dim >= 1, "embedding_dim", ">= 1"),
            (self.hidden >= 1, "hidden", ">= 1"),
            (self.batch_size >= 1, "batch_size", ">= 1"),
            (self.lr > 0, "lr", "> 0"),
            (self.weight_decay >= 0, "weight_decay", ">= 0"),
            (self.shift_pixels >= 0, "shift_pixels", ">= 0"),
            (len(self.cnn_snapshots) >= 1 and all(s >= 1 for s in self.cnn_snapshots)
             and list(self.cnn_snapshots) == sorted(set(self.cnn_snapshots)), "cnn_snapshots",
             "a non-empty increasing list of update counts >= 1"),
            (0.0 <= self.small_data_fraction < 1.0, "small_data_fraction", "in [0, 1) (0: no bc-cnn-small)"),
            (list(self.mlp_snapshots) == sorted(set(self.mlp_snapshots)) and all(s >= 1 for s in self.mlp_snapshots),
             "mlp_snapshots", "an increasing list of update counts >= 1 (empty: no alexnet-mlp)"),
            (all(isinstance(x, int) and x >= 0 and x != self.seed for x in (*self.cnn_seeds, *self.mlp_seeds))
             and len(set(self.cnn_seeds)) == len(self.cnn_seeds) and len(set(self.mlp_seeds)) == len(self.mlp_seeds),
             "cnn_seeds/mlp_seeds", f"distinct seeds >= 0, other than the family seed {self.seed}"),
            (len(self.seed_snapshots) >= 1 and all(s >= 1 for s in self.seed_snapshots)
             and list(self.seed_snapshots) == sorted(set(self.seed_snapshots)), "seed_snapshots",
             "a non-empty increasing list of update counts >= 1"),
            (self.seconds > 0, "seconds", "> 0"),
            (self.extra_demonstrations_per_task >= 0, "extra_demonstrations_per_task", ">= 0"),
            (self.demonstration_seed >= 0, "demonstration_seed", ">= 0"),
            (self.threads >= 0, "threads", ">= 0 (0: torch's default)"),
            (type(self.workers) is int and self.workers >= 1, "workers", "an integer >= 1"),
            (self.episodes_per_task >= 1, "episodes_per_task", ">= 1"),
            (self.max_steps >= 1, "max_steps", ">= 1"),
            (self.sessions_per_job >= 1, "sessions_per_job", ">= 1"),
            (isinstance(self.explaining_rows, bool), "explaining_rows", "true or false"),
        ]
        for ok, key, expected in checks:
            if not ok:
                raise ConfigError(f"policies config: {key} must be {expected}, got {getattr(self, key, None)!r}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Profile:
    name: str
    data: DataConfig
    eval: EvalConfig
    #: ``[models.<name>]`` tables, each as its world model's own config class (``WorldModel.config_class``),
    #: checked when the profile is read; ``model_config`` gives a model's options
    models: dict = dataclasses.field(default_factory=dict)
    #: ``[platforms.<name>]`` tables: ``[data]`` values used when this profile generates data on platform
    #: ``name`` (its tasks, views, episode count...), checked against DataConfig's keys and types. A table
    #: with an ``env`` key is a dataset of its own on that platform (``maniskill-bimanual``: the bimanual task,
    #: whose 16-dim actions cannot share a dataset with the single-arm tasks): a row group of its own in Table 4.
    platforms: dict = dataclasses.field(default_factory=dict)
    #: ``[judge]``: the success judge of models without a progress output (its defaults without the table)
    judge: JudgeConfig = dataclasses.field(default_factory=JudgeConfig)
    #: ``[policies]``: the learned policies the policy-evaluation suites rank, and how they are evaluated
    policies: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)

    def model_config(self, name: str):
        """World model ``name``'s options in this profile: its ``[models.<name>]`` table as the adapter's
        ``config_class`` (that class's defaults when the profile has no table), or None for a model that takes
        none (``config_class = None``)."""
        if name in self.models:
            return self.models[name]
        from harness.models import ADAPTERS

        config_class = ADAPTERS.get(name).config_class
        return None if config_class is None else config_class()

    def platform_datasets(self, envs) -> list[str]:
        """The names a run over platforms ``envs`` covers, in order: each platform, then this profile's own
        datasets on it (``[platforms.<name>]`` tables with ``env``)."""
        out = []
        for env in envs:
            out.append(env)
            out += [name for name, t in self.platforms.items() if t.get("env") == env and name != env]
        return out


def _coerce(cls, table: dict, where: str, defaults: bool = False):
    """Build dataclass ``cls`` from a TOML table, checking keys and types; with ``defaults`` a missing key takes
    the field's default, else it is an error. A value the class itself refuses is reported under ``where``."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    for key in table:
        if key not in fields:
            raise ConfigError(f"{where}: unknown key {key!r}.{close_matches(key, fields)} "
                              f"Known keys: {', '.join(fields)}")
    values = {}
    for name, f in fields.items():
        if name in table:
            values[name] = _check_type(table[name], hints[name], f"{where}: {name}")
        elif not (defaults and _has_default(f)):
            raise ConfigError(f"{where}: missing key {name!r} ({_type_name(hints[name])})")
    try:
        return cls(**values)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None


def _has_default(f: dataclasses.Field) -> bool:
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


def config_from_table(config_class, table: dict, where: str):
    """A world model's options (``WorldModel.config_class``: a dataclass whose every field has a default) from a
    table (``[models.<name>]``, or the config a checkpoint recorded): keys and types are checked as the
    profile's own tables are, a missing key keeps its default."""
    return _coerce(config_class, table, where, defaults=True)


def _type_name(hint) -> str:
    return getattr(hint, "__name__", None) or str(hint)


def _check_type(value, hint, where: str):
    origin = typing.get_origin(hint)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        (item,) = {a for a in typing.get_args(hint) if a is not Ellipsis}
        return tuple(_check_type(v, item, where) for v in value)
    if hint is bool and isinstance(value, bool):
        return value
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if hint is str and isinstance(value, str):
        return value
    raise ConfigError(f"{where} must be {_type_name(hint)}, got {value!r}")


def _platform_table(name: str, table: dict) -> tuple[str, dict]:
    """A ``[platforms.<name>]`` table as (its platform, its [data] keys): ``env`` if given, else ``name``."""
    return table.get("env", name), {k: v for k, v in table.items() if k != "env"}


def load_profile(name: str, path: Path | None = None) -> Profile:
    """Load a built-in profile by name, or a user's TOML file with the same tables from ``path``."""
    if path is None:
        if name not in PROFILE_NAMES:
            raise did_you_mean(name, PROFILE_NAMES, "profile")
        source = resources.files("harness.profiles").joinpath(f"{name}.toml")
        text, where = source.read_text(), f"profile {name!r} ({source})"
    else:
        text, where = Path(path).read_text(), str(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}: not valid TOML ({e})") from None
    for table in ("data", "eval"):
        if table not in raw:
            raise ConfigError(f"{where}: missing table [{table}]")
    unknown = set(raw) - {"data", "eval", "judge", "policies"} - set(_EXTRA_TABLES)
    if unknown:
        raise ConfigError(f"{where}: unknown table(s) {sorted(unknown)}; known: data, eval, judge, policies, "
                          f"{', '.join(_EXTRA_TABLES)}")
    for table, what in (("judge", "the success judge's options"), ("policies", "the learned policies' options")):
        if not isinstance(raw.get(table, {}), dict):
            raise ConfigError(f"{where}: [{table}] must be a table of {what}, got {raw[table]!r}")
    data = _coerce(DataConfig, raw["data"], f"{where} [data]")
    platforms = {}
    for key, table in dict(raw.get("platforms", {})).items():
        if not isinstance(table, dict) or not isinstance(table.get("env", key), str):
            raise ConfigError(f"{where} [platforms.{key}]: expected a table of [data] keys (env, if given, names "
                              "the platform of a dataset of its own)")
        env, keys = _platform_table(key, table)
        _coerce(DataConfig, {**data.to_json(), **keys, "env": env}, f"{where} [platforms.{key}]")  # check keys
        platforms[str(key)] = dict(table)
    models = {str(key): _model_config(str(key), table, f"{where} [models.{key}]")
              for key, table in dict(raw.get("models", {})).items()}
    return Profile(name=name, data=data, eval=_coerce(EvalConfig, raw["eval"], f"{where} [eval]", defaults=True),
                   models=models, platforms=platforms,
                   judge=_coerce(JudgeConfig, raw.get("judge", {}), f"{where} [judge]", defaults=True),
                   policies=_coerce(PolicyConfig, raw.get("policies", {}), f"{where} [policies]", defaults=True))


#: ``[models.<name>]``: a registered world model's options; ``[platforms.<name>]``: data on another platform
_EXTRA_TABLES = ("models", "platforms")


def _model_config(name: str, table, where: str):
    """A ``[models.<name>]`` table as world model ``name``'s ``config_class``: a name no registered model has, or
    a key its config class does not have, is an error here, before anything runs or trains."""
    from harness.models import ADAPTERS

    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table of the model's options, got {table!r}")
    names = ADAPTERS.names()
    if name not in names:
        raise ConfigError(f"{where}: unknown world model {name!r}.{close_matches(name, names)} Registered: "
                          f"{', '.join(sorted(names))} (a model of another package is registered once that "
                          "package is installed: `harness models` lists them)")
    config_class = ADAPTERS.get(name).config_class
    if config_class is None:
        if table:
            raise ConfigError(f"{where}: world model {name!r} takes no options (its config_class is None), got "
                              f"key(s) {', '.join(map(repr, table))}; remove the table")
        return None
    return config_from_table(config_class, table, where)


def override(cfg, **changes):
    """A copy of a config dataclass with the non-None ``changes`` applied (type-checked again)."""
    hints = typing.get_type_hints(type(cfg))
    clean = {k: _check_type(v, hints[k], f"--{k.replace('_', '-')}") for k, v in changes.items() if v is not None}
    return dataclasses.replace(cfg, **clean)


def data_config_for(profile: Profile, env: str | None = None, **changes) -> DataConfig:
    """The data config of a run or a generation on platform ``env`` (default: the profile's own), or of one of
    the profile's own datasets on a platform (``env`` names a ``[platforms.<name>]`` table with an ``env`` key).

    A profile's ``[data]`` table names one platform's tasks and views; on another platform its
    ``[platforms.<env>]`` table (or, without one, that backend's ``data_defaults``) replaces them first. Then
    the non-None ``changes`` (CLI flags) apply, and group names among the tasks (a LIBERO suite) are expanded,
    so that naming a suite and listing its tasks give the same config hash.
    """
    from harness.envs import env_backend_class

    base = profile.data
    name = env or base.env
    env, table = _platform_table(name, profile.platforms.get(name, {}))
    backend = env_backend_class(env)
    if name == base.env:
        cfg = base
    else:
        table = table if name in profile.platforms else dict(backend.data_defaults)
        cfg = _coerce(DataConfig, {**base.to_json(), **table, "env": env},
                      f"profile {profile.name!r} [platforms.{name}]")
    cfg = override(cfg, **changes)
    with backend(resolution=cfg.resolution, views=cfg.views) as b:
        tasks = tuple(b.expand_task_names(cfg.tasks))
    return dataclasses.replace(cfg, tasks=tasks) if tasks != cfg.tasks else cfg
