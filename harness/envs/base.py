"""The environment backend interface.

Every simulator platform (Meta-World, LIBERO on robosuite, ManiSkill on SAPIEN) implements ``EnvBackend``.
Nothing outside a backend branches on the platform: data generation, suites and models only see this API.

Conventions (``docs/platforms.md#common-conventions``):
- frames are uint8 RGB ``(H, W, 3)``, upright, keyed by view name;
- an action is a float vector ``(A,)`` inside ``action_bounds()``; a chunk is ``(Δ, A)``;
- ``progress`` is one of ``MILESTONES``, computed exactly from simulator state; it is 1.0 exactly when the
  simulator reports success.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harness.errors import ConfigError, did_you_mean

# App. C of the paper: 0 idle, .2 approach/contact, .4 lifted/grasped, .6 in transit, .8 aligned, 1 success.
MILESTONES: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)


def highest_milestone(levels) -> float:
    """The label of a frame that is not a success: the highest of .2 / .4 / .6 / .8 whose predicate holds
    (``levels``: four booleans in that order), else 0. Read per frame, so a label can fall back (App. C)."""
    label = 0.0
    for value, holds in zip(MILESTONES[1:5], levels):
        if holds:
            label = value
    return label


@dataclass(frozen=True)
class TaskSpec:
    """A task of a platform: its name, language instruction and horizon."""

    name: str
    instruction: str
    max_steps: int
    family: str  # which milestone scheme labels it (see the backend's progress module)
    success_radius: float = 0.0  # goal distance at which the simulator reports success (for "aligned")


@dataclass
class StepResult:
    """What one environment step returns.

    ``state``: the proprioceptive/object state vector the scripted experts read, float64 ``(S,)``.
    ``success``: the simulator's own success flag after the step.
    ``progress``: the exact milestone label after the step (one of ``MILESTONES``).
    """

    state: np.ndarray
    success: bool
    progress: float
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SimState:
    """An exact snapshot of a running episode; ``set_state`` restores it bit-exactly.

    ``task``/``seed`` name the reset the snapshot belongs to (model parameters such as object placements are
    set at reset, not stored in the physics state); ``physics`` is the platform's full integration state.
    """

    task: str
    seed: int
    physics: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict)


class EnvBackend(abc.ABC):
    """A simulator platform with tasks, multi-view rendering, exact state and progress labels."""

    #: registry key, e.g. ``"metaworld"``
    name: str = ""
    #: the shared global view that Table 1 scores and that history keyframes use (Sec. 3.2.2)
    third_person_view: str = ""
    #: distributions whose versions ``harness doctor`` reports for this platform
    requirements: tuple[str, ...] = ()
    #: the exact command that makes this platform usable (``harness doctor`` prints it when it is not)
    enable_command: str = ""
    #: data-config values (tasks, views, episodes_per_task) used when a profile written for another platform
    #: generates data on this one (``harness data generate --env NAME``)
    data_defaults: dict = {}
    #: whether ``set_state`` replays the episode's actions from its reset (ManiSkill: PhysX's contact caches
    #: cannot be restored) instead of writing the state; a caller that interleaves sessions (the oracle) then
    #: keeps one simulator per session, or every restore costs a replay
    restore_replays: bool = False
    #: whether the platform has a simulator: False for recorded data (``harness/envs/recorded.py``), where the
    #: oracle and policy evaluation's real arm are refused by name
    simulates: bool = True

    @classmethod
    def robot_state_columns(cls, proprio_dim: int) -> tuple[int, ...]:
        """The columns of a recorded ``proprio`` vector (``proprio_dim`` wide) that are the robot's own pose
        (end effector, joints, gripper), without the object and goal entries a platform appends for its scripted
        experts: what a model may condition on as "the arm's pose" (Ctrl-World's pose-conditioned frames).
        Default: every column (recorded robot data: the policy-facing state is the robot's)."""
        return tuple(range(proprio_dim))

    # ---- tasks and views -------------------------------------------------------------------------------
    @abc.abstractmethod
    def task_names(self) -> list[str]:
        """All task names this backend offers."""

    def expand_task_names(self, names) -> list[str]:
        """Task names with any group name (e.g. a benchmark suite) replaced by its tasks; default: as given."""
        return list(names)

    @abc.abstractmethod
    def task_spec(self, task: str) -> TaskSpec:
        """The spec of ``task``; raises ``UnknownNameError`` with suggestions for an unknown name."""

    @abc.abstractmethod
    def view_names(self) -> list[str]:
        """All camera views this backend can render."""

    def task_view_names(self, task: str) -> list[str]:
        """The views ``task`` can render; default: every view of the platform. A platform whose tasks differ in
        cameras (ManiSkill's bimanual task has a second wrist camera) overrides this."""
        return self.view_names()

    def check_task_views(self, task: str, views) -> None:
        """``ConfigError`` naming the views of ``views`` that ``task`` lacks, and the views it has."""
        missing = [v for v in views if v not in self.task_view_names(task)]
        if missing:
            raise ConfigError(f"{self.name}: task {task} has no view(s) {', '.join(missing)} (its views: "
                              f"{', '.join(self.task_view_names(task))})")

    def check_views(self, views) -> tuple[str, ...]:
        """``views`` as a tuple; ``ConfigError`` when empty, ``UnknownNameError`` (with suggestions) for an
        unknown view."""
        views = tuple(views)
        if not views:
            raise ConfigError(f"{self.name}: at least one view is needed")
        known = self.view_names()
        for v in views:
            if v not in known:
                raise did_you_mean(v, known, f"{self.name} view")
        return views

    # ---- episode -----------------------------------------------------------------------------------------
    @abc.abstractmethod
    def reset(self, task: str, seed: int) -> StepResult:
        """Deterministic reset: the same ``(task, seed)`` gives the same initial state on any env object."""

    @abc.abstractmethod
    def step(self, action: np.ndarray) -> StepResult:
        """Apply one action ``(A,)``."""

    @abc.abstractmethod
    def render(self, views: list[str] | tuple[str, ...]) -> dict[str, np.ndarray]:
        """Render the current state: ``{view: uint8 (H, W, 3)}``, upright."""

    @abc.abstractmethod
    def get_state(self) -> SimState:
        """Exact snapshot of the current episode."""

    @abc.abstractmethod
    def set_state(self, state: SimState) -> None:
        """Restore a snapshot exactly (resetting to its ``(task, seed)`` first if needed)."""

    def goal_distances(self, task: str, seed: int, states: np.ndarray) -> tuple[np.ndarray, float]:
        """The quantity the task's success predicate thresholds, at each of ``states`` (recorded integration
        states ``(N, S)`` of one episode reset with ``(task, seed)``), and the threshold: the simulator reports
        success exactly where ``distance <= threshold``. The predicate judge (``[judge] target = "goal-distance"``)
        learns to read this distance from frames. Default: refused by name (a platform whose success is a
        compound predicate has no single distance)."""
        raise ConfigError(f"{self.name}: its tasks' success is not one distance under a threshold, so the predicate "
                          "judge cannot be trained on it; use [judge] target = \"success\" (the frame classifier)")

    # ---- actions -----------------------------------------------------------------------------------------
    @abc.abstractmethod
    def action_bounds(self, task: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of ``task``'s action space, float32 ``(A,)`` each. Tasks of one platform share it
        unless the platform says otherwise (ManiSkill's bimanual task: two arms, ``A = 16``); ``None``: the
        current episode's task, else the platform's single-arm space. A dataset holds one action width."""

    def gripper_dims(self, action_dim: int) -> tuple[int, ...]:
        """Which dimensions of an action of width ``action_dim`` are gripper commands (positive closes); every
        other dimension is a motion delta. Default: the last one (one arm). Multi-arm platforms override it."""
        return (int(action_dim) - 1,)

    def inverse_action(self, action: np.ndarray) -> np.ndarray:
        """The action that undoes ``action`` as far as the controller allows: every motion delta negated, the
        gripper commands (``gripper_dims``) kept — ``inverse_chunk`` mirrors them in time. A backend whose
        actions are not deltas overrides this."""
        action = np.asarray(action, dtype=np.float32)
        out = -action
        grippers = list(self.gripper_dims(action.shape[-1]))
        out[grippers] = action[grippers]
        return out.astype(np.float32)

    def inverse_chunk(self, chunk: np.ndarray) -> np.ndarray:
        """Inverse of a chunk ``(Δ, A)`` (Sec. 4.2.2): reverse time order and invert each action.

        Reversing the order mirrors the gripper command sequence in time, as the round-trip protocol asks.
        """
        chunk = np.asarray(chunk)
        if chunk.ndim != 2:
            raise ValueError(f"inverse_chunk expects a chunk of shape (steps, action_dim), got {chunk.shape}")
        return np.stack([self.inverse_action(a) for a in chunk[::-1]])

    def noop_chunk(self, length: int, previous: np.ndarray) -> np.ndarray:
        """``length`` actions that stand still: every motion delta 0, the gripper commands held at the values of
        ``previous`` (the action in force before the chunk), float32 ``(length, A)``. A backend whose actions
        are not deltas overrides this."""
        previous = np.asarray(previous, dtype=np.float32)
        if previous.ndim != 1:
            raise ValueError(f"noop_chunk: previous must be one action (A,), got shape {previous.shape}")
        out = np.zeros((int(length), previous.shape[0]), dtype=np.float32)
        grippers = list(self.gripper_dims(previous.shape[0]))
        out[:, grippers] = previous[grippers]
        return out

    def expert_policy(self):
        """A scripted expert (``harness.policies.Policy``) for this platform's tasks."""
        raise NotImplementedError(f"{self.name}: this backend ships no scripted expert; implement expert_policy()")

    def close(self) -> None:
        """Release renderers and simulator resources."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
