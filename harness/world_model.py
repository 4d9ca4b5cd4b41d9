"""The world-model adapter interface: every model the harness evaluates implements ``WorldModel``.

A world model runs a **batch of stateful sessions** (imagined rollouts, ``docs/adapters.md``):

    model.start(RolloutStart)          B sessions from the real o_0 (every view the model supports) + instructions
    model.step(actions) -> Prediction  actions float32 (B, Δ, A); returns the frame at t + Δ for every view,
                                       uint8 (B, H, W, 3) each, and progress float (B,) in [0, 1] if it has one
    ... step again: each step conditions on the model's *own* earlier predictions, never on later ground truth
    model.end()                        drop the sessions

Batch order is the order of ``RolloutStart.session_ids``; a ``Prediction`` echoes those ids so the harness
can check it. The harness never trusts an output: ``validate_prediction`` checks every field and names the
adapter, the field and what was expected. ``capabilities()`` declares what the model can do, and a suite
refuses a model that cannot run it before anything runs (``Capabilities.problems``).

Three methods are abstract (``capabilities``, ``start``, ``step``); everything else has a default. A trainable
model sets ``trainable = True`` and implements ``train`` and ``load``; the harness trains it when no finished
checkpoint exists for the dataset and profile (``harness.training``). A model with options declares
``config_class``, a dataclass that a profile's ``[models.<name>]`` table fills (``Profile.model_config``).
"""

from __future__ import annotations

import abc
import dataclasses
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from harness.errors import HarnessError


class AdapterOutputError(HarnessError):
    """An adapter returned something that does not follow the interface."""


class CapabilityError(HarnessError):
    """A model cannot run what it was asked to (a suite, a view, a chunk length)."""


@dataclass(frozen=True)
class Capabilities:
    """What a world model can do; the suites read this before running anything.

    ``views=None`` and ``resolutions=None`` mean "any the dataset has" (the reference adapters).
    """

    views: tuple[str, ...] | None = None
    progress: bool = False  # predicts a progress value in [0, 1] with each frame (Sec. 3.3)
    memory: bool = False  # conditions on keyframes of its own earlier predictions (Sec. 3.2.2)
    no_memory_variant: bool = False  # ``without_memory()`` gives the Table 2 "w/o memory" ablation
    language: bool = False  # conditions on the instruction
    chunk_lengths: tuple[int, int] = (1, 1024)  # smallest and largest Δ it accepts
    resolutions: tuple[int, ...] | None = None
    privileged: bool = False  # reads ``RolloutStart.context`` (simulator task/seed): reference adapters only
    # returns its own success verdict with each frame (``Prediction.success``; the oracle: the simulator's flag),
    # which then decides its imagined success instead of the progress token or the success judge
    success: bool = False
    # that verdict is the simulator's flag of the very rollout it returned (the oracle and the reference rows built
    # on it): such a rollout's truth is known, so the common judge is measured on its frames in the closed loop too
    verdict_is_simulated: bool = False
    # whether it starts from weights pretrained elsewhere (a video or vision-language prior); False: trained from
    # scratch on the dataset (the report says so beside its rows); None: the adapter does not say
    pretrained: bool | None = None

    def problems(self, views, chunk: int, resolution: int, need_progress: bool = False,
                 need_no_memory: bool = False) -> list[str]:
        """Why this model cannot run a suite with these settings ([] when it can)."""
        out = []
        if self.views is not None:
            missing = [v for v in views if v not in self.views]
            if missing:
                out.append(f"predicts views {list(self.views)}, the suite needs {missing}")
        lo, hi = self.chunk_lengths
        if not lo <= chunk <= hi:
            out.append(f"accepts chunk lengths {lo}..{hi}, the suite uses Δ = {chunk}")
        if self.resolutions is not None and resolution not in self.resolutions:
            out.append(f"runs at {list(self.resolutions)} px, the dataset is {resolution} px")
        if need_progress and not self.progress:
            out.append("has no progress output")
        if need_no_memory and not self.no_memory_variant:
            out.append("offers no no-memory variant")
        return out

    def to_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class EpisodeContext:
    """Privileged facts about the episode a session imagines; only ``privileged`` adapters may read them."""

    episode_id: str
    env: str
    task: str
    seed: int
    # the episode's actions before the session's first frame (empty when the session starts at o_0): a
    # simulator reaches the start frame by replaying them from its reset, exactly
    prefix_actions: np.ndarray | None = None


@dataclass
class RolloutStart:
    """The start of B sessions.

    ``frames``: ``{view: uint8 (B, H, W, 3)}`` — the real first frame o_0 of every view the suite uses.
    ``instructions``: one per session; ``chunk``: Δ, the actions every ``step`` brings; ``context``: the
    privileged facts of each session's episode (read by ``privileged`` adapters only); ``proprio``: float
    ``(B, P)``, the recorded state vector at o_0 as the dataset stores it (what the robot itself reports, not
    privileged; a model reads the robot's own columns of it, ``EnvBackend.robot_state_columns``), or None where
    the caller has none.
    """

    session_ids: list[str]
    frames: dict[str, np.ndarray]
    instructions: list[str]
    chunk: int
    context: list[EpisodeContext] = field(default_factory=list)
    proprio: np.ndarray | None = None

    @property
    def batch_size(self) -> int:
        return len(self.session_ids)


@dataclass
class Prediction:
    """A model's answer to one ``step``: the frames at t + Δ (uint8 (B, H, W, 3) per view) and, where the model
    has one, progress float (B,) in [0, 1]; ``session_ids`` in the order of ``RolloutStart.session_ids``."""

    session_ids: list[str]
    frames: dict[str, np.ndarray]
    progress: np.ndarray | None = None
    #: bool (B,): the model's own verdict that the task is done after this step (``Capabilities.success``)
    success: np.ndarray | None = None


@dataclass(frozen=True)
class LoadContext:
    """What the harness knows when it builds a model for a run."""

    profile: Any  # harness.config.Profile
    dataset_dir: Path | None = None
    recipe_hash: str | None = None
    resolution: int | None = None
    views: tuple[str, ...] = ()
    action_dim: int | None = None
    checkpoint_dir: Path | None = None  # trainable models: where ``train`` wrote the checkpoint
    device: str = "cpu"


#: the variant of a model without its memory (``WorldModel.without_memory``: the Table 2 and Fig. 6 ablation)
NO_MEMORY = "no-memory"


class WorldModel(abc.ABC):
    """Base class of every adapter. Set ``name`` (= registry key); implement the three abstract methods."""

    #: registry key, folder name and display name, e.g. ``"copy-last"``
    name: ClassVar[str] = ""
    #: whether the harness must train it (``train``) before it can be loaded (``load``)
    trainable: ClassVar[bool] = False
    #: whether its rollouts are a function of the dataset and the request alone (the simulator: the oracle), so
    #: they are cached across runs (``harness/rollout_cache.py``)
    cacheable_rollouts: ClassVar[bool] = False
    #: which variant of the model this object is (``"no-memory"`` for the Table 2 ablation)
    variant: str | None = None
    #: its options: a dataclass whose every field has a default, filled from a profile's ``[models.<name>]``
    #: table (keys and types checked when the profile is read; ``ctx.profile.model_config(name)`` gives it);
    #: None: the model takes no options, and a ``[models.<name>]`` table with any key is an error
    config_class: ClassVar[type | None] = None

    def __init_subclass__(cls, abstract: bool = False, **kwargs):
        # LeRobot's guard: refuse at class creation an adapter that forgot its registry key
        # (``class Base(WorldModel, abstract=True)`` declares an intermediate base).
        super().__init_subclass__(**kwargs)
        if abstract:
            return
        if not isinstance(cls.name, str) or not cls.name:
            raise TypeError(f"{cls.__module__}.{cls.__qualname__}: a WorldModel must set the class attribute "
                            "`name` (its registry key, e.g. name = 'my-model')")
        if cls.trainable and ("train" not in _overridden(cls) or "load" not in _overridden(cls)):
            raise TypeError(f"{cls.__qualname__}: trainable = True needs the classmethods train() and load()")
        cfg = cls.config_class
        if cfg is not None and not (isinstance(cfg, type) and dataclasses.is_dataclass(cfg) and all(
                f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
                for f in dataclasses.fields(cfg))):
            raise TypeError(f"{cls.__qualname__}: config_class must be None (no options) or a dataclass whose "
                            f"every field has a default (a [models.{cls.name}] table sets some of them), got {cfg!r}")

    # ---- the interface ---------------------------------------------------------------------------------
    @abc.abstractmethod
    def capabilities(self) -> Capabilities:
        """What this model can do (views, progress, memory, language, chunk lengths, resolution)."""

    @abc.abstractmethod
    def start(self, batch: RolloutStart) -> None:
        """Begin ``batch.batch_size`` sessions from their first frames; replaces any earlier sessions."""

    @abc.abstractmethod
    def step(self, actions: np.ndarray) -> Prediction:
        """Advance every session by one chunk. ``actions``: float32 ``(B, Δ, A)`` in session order."""

    def end(self) -> None:
        """Drop the current sessions (free memory)."""

    def close(self) -> None:
        """Release what the model holds beyond its sessions (simulators, devices); the harness calls it once the
        model has run every batch of a suite."""

    # ---- optional --------------------------------------------------------------------------------------
    def without_memory(self) -> "WorldModel":
        """The same model with its keyframe memory off (K = 0, Table 2's "w/o memory" row)."""
        raise NotImplementedError(f"{self.name}: no no-memory variant; implement without_memory() and set "
                                  "Capabilities.no_memory_variant = True to offer one")

    @classmethod
    def plan_stages(cls, profile, data) -> list:
        """Its training stages for ``harness plan`` (``harness.plan.StagePlan`` each, from ``profile``'s shapes
        and ``data``, a ``harness.plan.PlanData``); none by default (a model that does not train here)."""
        return []

    def reference_models(self) -> list["WorldModel"]:
        """Reference rows that come with this model and run beside it in every suite (none by default; dworldeval
        brings ``tokenized-oracle``, the simulator's frames through its own image tokenizer). They are never
        bolded, as the oracle and copy-last rows."""
        return []

    #: the result key of another model whose imagined rollouts determine this one's (None: none). A reference row
    #: that is a function of, say, the oracle's frames is then computed from the oracle's rollouts in the same
    #: pass (``derive``), not by a second simulation, whenever both run; on its own it runs as any model.
    derived_from: str | None = None

    def derive(self, outputs: list) -> list:
        """This model's rollouts (``harness.suites.base.RolloutOutput``) from ``derived_from``'s for the same
        requests, in order. Only models that set ``derived_from`` implement it."""
        raise NotImplementedError(f"{self.name}: derived_from is not set; nothing to derive from")

    def levers(self) -> dict:
        """The settings where this model departs from its paper's recipe, ``{key: value}`` (none by default).
        A model with levers names them in its ``display_name``; ``results.json`` keeps them."""
        return {}

    @property
    def display_name(self) -> str:
        if self.variant is None:
            return self.name
        return f"{self.name} (w/o memory)" if self.variant == NO_MEMORY else f"{self.name} ({self.variant})"

    @property
    def result_key(self) -> str:
        """The key of this model (variant) in results.json and episodes.jsonl."""
        return self.name if self.variant is None else f"{self.name}[{self.variant}]"

    @classmethod
    def load(cls, ctx: LoadContext) -> "WorldModel":
        """Build the model for a run. Trainable models read ``ctx.checkpoint_dir``."""
        return cls()

    @classmethod
    def train(cls, ctx: LoadContext, resume: bool = True, show_progress: bool = True) -> dict:
        """Train into ``ctx.checkpoint_dir`` (safetensors + JSON config), resuming from what is there; return a
        summary (losses, seconds) that the harness stores beside the checkpoint."""
        raise NotImplementedError(f"{cls.name}: not trainable (set trainable = True and implement train/load)")


def _overridden(cls) -> set[str]:
    return {k for klass in cls.__mro__ if klass is not WorldModel and klass is not object
            for k in klass.__dict__}


# ---- output validation -----------------------------------------------------------------------------------
def validate_prediction(adapter: str, pred: Any, session_ids: list[str], views, resolution: int,
                        need_progress: bool) -> Prediction:
    """Check an adapter's ``step`` output; raise ``AdapterOutputError`` naming the adapter, field and expectation."""
    where = f"adapter {adapter!r}: step() output"
    if not isinstance(pred, Prediction):
        raise AdapterOutputError(f"{where} is {type(pred).__name__}, expected harness.world_model.Prediction")
    B = len(session_ids)
    if list(pred.session_ids) != list(session_ids):
        raise AdapterOutputError(f"{where}: session_ids {list(pred.session_ids)[:4]}... do not match the batch "
                                 f"order {session_ids[:4]}... (B = {B}); return sessions in start() order")
    if not isinstance(pred.frames, dict):
        raise AdapterOutputError(f"{where}: frames is {type(pred.frames).__name__}, expected dict view -> array")
    for v in views:
        if v not in pred.frames:
            raise AdapterOutputError(f"{where}: frames has no view {v!r} (has {sorted(pred.frames)})")
        x = pred.frames[v]
        expected = (B, resolution, resolution, 3)
        if not isinstance(x, np.ndarray):
            raise AdapterOutputError(f"{where}: frames[{v!r}] is {type(x).__name__}, expected numpy uint8 "
                                     f"array {expected}")
        if x.dtype != np.uint8:
            raise AdapterOutputError(f"{where}: frames[{v!r}] has dtype {x.dtype}, expected uint8 (0..255)")
        if x.shape != expected:
            raise AdapterOutputError(f"{where}: frames[{v!r}] has shape {x.shape}, expected {expected} "
                                     "(batch, height, width, RGB)")
    if need_progress:
        p = pred.progress
        if p is None:
            raise AdapterOutputError(f"{where}: progress is None, but the adapter declares a progress output")
        p = np.asarray(p)
        if p.shape != (B,):
            raise AdapterOutputError(f"{where}: progress has shape {p.shape}, expected ({B},)")
        if not np.issubdtype(p.dtype, np.floating) and not np.issubdtype(p.dtype, np.integer):
            raise AdapterOutputError(f"{where}: progress has dtype {p.dtype}, expected float")
        if np.isnan(p.astype(np.float64)).any():
            raise AdapterOutputError(f"{where}: progress contains NaN")
        if (p < 0).any() or (p > 1).any():
            raise AdapterOutputError(f"{where}: progress {p.min():.3g}..{p.max():.3g} outside [0, 1]")
        pred = Prediction(session_ids=list(pred.session_ids), frames=pred.frames,
                          progress=p.astype(np.float64), success=pred.success)
    if pred.success is not None:
        s = np.asarray(pred.success)
        if s.shape != (B,) or not (s.dtype == bool or np.issubdtype(s.dtype, np.integer)):
            raise AdapterOutputError(f"{where}: success has shape {s.shape} and dtype {s.dtype}, expected bool ({B},)")
        pred = Prediction(session_ids=pred.session_ids, frames=pred.frames, progress=pred.progress,
                          success=s.astype(bool))
    return pred
