"""Meta-World v3 (MuJoCo) backend: the embedded default platform.

Facts this file relies on (docs/platforms.md, checked against metaworld 3.1.1):
- ``reset(seed=...)`` ignores its seed; placements come from ``env.np_random`` when ``seeded_rand_vec`` is on
  and ``_freeze_rand_vec`` off, so we reseed with ``env.seed(seed)`` before every reset.
- the scripted experts need the goal in the observation: ``_partially_observable = False`` (and the cached
  observation space, which clips the goal to zeros otherwise, dropped).
- Meta-World's own state save/restore misses the mocap target; ``mj_getState/mj_setState`` with
  ``mjSTATE_INTEGRATION`` is exact. Placements are model parameters set at reset, so a snapshot records the
  ``(task, seed)`` it belongs to.
- the observation's gripper opening (``obs[3]``, and ``obs[21]``, its previous frame) is Meta-World's
  ``np.linalg.norm`` of the finger offset, which goes through BLAS ``ddot``: its summation order and its use of
  FMA depend on the kernel OpenBLAS picks for the CPU, so the recorded proprio differed by one ulp from machine to
  machine. ``deterministic_observations`` computes it without BLAS (docs/design.md#machine-independence).
"""

from __future__ import annotations

import functools
import tomllib
import types
import warnings
from fractions import Fraction
from importlib import resources

import numpy as np

from harness.envs import rendering  # sets MUJOCO_GL before mujoco is imported
from harness.envs.base import EnvBackend, SimState, StepResult, TaskSpec
from harness.envs.metaworld_progress import ProgressLabeller, goal_distance
from harness.errors import ConfigError, did_you_mean

import mujoco  # noqa: E402  (after harness.envs.rendering)

_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
#: cameras that come out rolled by 180 degrees (their xyaxes point the image's up to world down)
_UPRIGHT = {"corner": "rot180"}
#: the views the issue asks for: third-person, wrist-like, optional top view
DEFAULT_VIEWS = ("corner", "gripperPOV")


@functools.cache
def load_task_table() -> dict[str, TaskSpec]:
    raw = tomllib.loads(resources.files("harness.envs").joinpath("metaworld_tasks.toml").read_text())
    return {
        name: TaskSpec(name=name, instruction=t["instruction"], max_steps=int(t["max_steps"]), family=t["family"],
                       success_radius=float(t["success_radius"]))
        for name, t in raw.items()
    }


def make_raw_env(task: str):
    """A goal-observable Meta-World env for ``task``, seeded by ``reset``; no gymnasium render mode."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS, ML1_ARGS_KWARGS

    env = ALL_V3_ENVIRONMENTS[task]()
    kwargs = dict(ML1_ARGS_KWARGS[task]["kwargs"])
    kwargs.pop("task_id", None)
    env._set_task_inner(**kwargs)
    env._partially_observable = False
    env.__dict__.pop("sawyer_observation_space", None)  # cached with the goal clipped to 0
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    env._set_task_called = True
    deterministic_observations(env)
    return env


def _forward_keeping_state(env) -> None:
    """Derived quantities (body and site poses for rendering, contacts) from a forward pass, which must not leave
    anything behind in the integration state, so the state is set once more after it."""
    physics = np.empty(mujoco.mj_stateSize(env.model, _STATE_SPEC), dtype=np.float64)
    mujoco.mj_getState(env.model, env.data, physics, _STATE_SPEC)
    mujoco.mj_forward(env.model, env.data)
    mujoco.mj_setState(env.model, env.data, physics, _STATE_SPEC)


def _fma(a: float, b: float, c: float) -> float:
    """``a * b + c`` rounded once, as a fused multiply-add does (exact rational arithmetic, then one rounding)."""
    return float(Fraction(a) * Fraction(b) + Fraction(c))


def finger_distance(offset) -> float:
    """The length of a 3-vector in one fixed order of operations, independent of the CPU and of BLAS:
    ``sqrt(fma(z, z, fma(y, y, x * x)))``. This is the order (and the FMA) of the kernel that generated the
    datasets the shipped reference checkpoints were trained on, so their proprio is reproduced bit for bit on
    any machine (``tests/test_reproducibility.py``)."""
    x, y, z = (float(v) for v in offset)
    return float(np.sqrt(_fma(z, z, _fma(y, y, x * x))))


def deterministic_observations(env) -> None:
    """Replace the BLAS-dependent entry of ``env``'s observations (the gripper opening) by a value computed in a
    fixed order. Patched on the instance, around Meta-World's own method, so every observation the env makes —
    the ones its policies read, the ones it stores as the previous frame, the ones recorded — carries it."""
    original = env._get_curr_obs_combined_no_goal

    def combined_no_goal(self):
        obs = original()
        offset = self.data.body("rightclaw").xpos - self.data.body("leftclaw").xpos
        # Meta-World normalises the opening by its ~0.1 m maximum and clips to [0, 1]
        obs[3] = np.clip(finger_distance(offset) / 0.1, 0.0, 1.0)
        return obs

    env._get_curr_obs_combined_no_goal = types.MethodType(combined_no_goal, env)


class MetaWorldBackend(EnvBackend):
    """Meta-World tasks with multi-view rendering at ``resolution``² and exact progress labels.

    One simulator (and renderer) per task, created on first use and reused across episodes: a reset fully
    determines the episode, which the determinism tests check on fresh objects.
    """

    name = "metaworld"

    @classmethod
    def robot_state_columns(cls, proprio_dim: int) -> tuple[int, ...]:
        # Meta-World's observation: hand position (3), gripper opening (1), then objects, the previous frame's
        # copy and the goal
        if proprio_dim < 4:
            raise ValueError(f"metaworld: a proprio of {proprio_dim} values; expected Meta-World's observation "
                             "(hand xyz and gripper opening first)")
        return (0, 1, 2, 3)
    third_person_view = "corner"
    requirements = ("metaworld", "mujoco", "gymnasium")
    enable_command = "bash scripts/setup.sh  (Meta-World is a core dependency of the harness)"

    def __init__(self, resolution: int = 64, views=DEFAULT_VIEWS, fast_render: bool = True) -> None:
        if int(resolution) < 8:
            raise ConfigError(f"metaworld: resolution must be >= 8 pixels, got {resolution}")
        self.resolution = int(resolution)
        self.fast_render = fast_render
        self._tasks = load_task_table()
        self._envs: dict[str, object] = {}
        self._renderers: dict[str, rendering.MultiViewRenderer] = {}
        self.views = self.check_views(views)
        self._env = None
        self._task: str | None = None
        self._seed: int | None = None
        self._labeller: ProgressLabeller | None = None

    # ---- tasks and views -------------------------------------------------------------------------------
    def task_names(self) -> list[str]:
        return list(self._tasks)

    def task_spec(self, task: str) -> TaskSpec:
        if task not in self._tasks:
            raise did_you_mean(task, self._tasks, "metaworld task")
        return self._tasks[task]

    def view_names(self) -> list[str]:
        return ["topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV"]

    # ---- episode -----------------------------------------------------------------------------------------
    def _raw(self, task: str):
        self.task_spec(task)
        if task not in self._envs:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self._envs[task] = make_raw_env(task)
        return self._envs[task]

    @property
    def raw_env(self):
        """The current Meta-World env object (for scripted experts and benchmarks)."""
        if self._env is None:
            raise RuntimeError("metaworld: call reset(task, seed) first")
        return self._env

    @property
    def max_steps(self) -> int:
        return self.task_spec(self._task).max_steps

    def reset(self, task: str, seed: int) -> StepResult:
        env = self._raw(task)
        env.seed(int(seed))
        obs, _ = env.reset()
        # Meta-World's resets set some model parameters after their last forward pass (push-v3's goal marker,
        # objects and goals of 8 of the 10 quick tasks), so until the first step the derived positions are those
        # the previous episode of this simulator left: its first frame and the progress labeller's reference
        # depended on the episode before it in the process. A forward pass makes them the current episode's.
        _forward_keeping_state(env)
        self._env, self._task, self._seed = env, task, int(seed)
        # Evaluate the reset state with a no-op action: success flag and quantities the labeller references.
        _, info = env.evaluate_state(obs, np.zeros(4, dtype=np.float32))
        spec = self.task_spec(task)
        self._labeller = ProgressLabeller(env, spec.family, spec.success_radius, obs, info)
        return self._result(obs, info)

    def step(self, action: np.ndarray) -> StepResult:
        env = self.raw_env
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (4,):
            raise ValueError(f"metaworld: an action has shape (4,) [dx, dy, dz, gripper], got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"metaworld: action has non-finite values: {action}")
        if env.curr_path_length >= env.max_path_length:
            raise RuntimeError(f"metaworld: episode exceeded Meta-World's horizon of {env.max_path_length} steps")
        obs, _, _, _, info = env.step(action)
        return self._result(obs, info)

    def _result(self, obs, info) -> StepResult:
        success = bool(info["success"])
        return StepResult(state=np.asarray(obs, dtype=np.float64), success=success,
                          progress=self._labeller.label(obs, info), info=dict(info))

    def render(self, views=None) -> dict[str, np.ndarray]:
        env = self.raw_env
        views = self.views if views is None else self.check_views(views)
        if self._task not in self._renderers:
            self._renderers[self._task] = rendering.MultiViewRenderer(
                env.model, self.resolution, self.resolution, fast=self.fast_render, upright=_UPRIGHT)
        return self._renderers[self._task].render(env.data, views)

    def get_state(self) -> SimState:
        env = self.raw_env
        physics = np.empty(mujoco.mj_stateSize(env.model, _STATE_SPEC), dtype=np.float64)
        mujoco.mj_getState(env.model, env.data, physics, _STATE_SPEC)
        extra = {
            "curr_path_length": int(env.curr_path_length),
            "prev_obs": np.array(env._prev_obs, copy=True),
            "last_stable_obs": None if env._last_stable_obs is None else np.array(env._last_stable_obs, copy=True),
            "did_see_sim_exception": bool(env._did_see_sim_exception),
        }
        return SimState(task=self._task, seed=self._seed, physics=physics, extra=extra)

    def set_state(self, state: SimState) -> None:
        if (state.task, state.seed) != (self._task, self._seed):
            self.reset(state.task, state.seed)
        env = self.raw_env
        expected = mujoco.mj_stateSize(env.model, _STATE_SPEC)
        if state.physics.shape != (expected,):
            raise ValueError(f"metaworld: state of {state.task} has {state.physics.shape} values, expected {expected}")
        mujoco.mj_setState(env.model, env.data, state.physics, _STATE_SPEC)
        _forward_keeping_state(env)
        env.curr_path_length = state.extra["curr_path_length"]
        env._prev_obs = np.array(state.extra["prev_obs"], copy=True)
        lso = state.extra["last_stable_obs"]
        env._last_stable_obs = None if lso is None else np.array(lso, copy=True)
        env._did_see_sim_exception = state.extra["did_see_sim_exception"]

    def goal_distances(self, task: str, seed: int, states: np.ndarray) -> tuple[np.ndarray, float]:
        # the task's own evaluate_state on each restored state: its goal distance (``goal_distance``, the value its
        # success flag thresholds) and the task's success radius; every quick dataset frame's flag equals
        # ``distance <= radius`` (tests/test_judges.py)
        self.reset(task, seed)
        env = self.raw_env
        expected = mujoco.mj_stateSize(env.model, _STATE_SPEC)
        states = np.asarray(states, dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != expected:
            raise ValueError(f"metaworld: states of {task} have shape {states.shape}, expected (N, {expected})")
        out = np.empty(len(states))
        for i, physics in enumerate(states):
            mujoco.mj_setState(env.model, env.data, physics, _STATE_SPEC)
            _forward_keeping_state(env)
            obs = env._get_obs()
            _, info = env.evaluate_state(obs, np.zeros(4, dtype=np.float32))
            out[i] = goal_distance(env, obs, info)
        self.reset(task, seed)  # leave the simulator at a clean reset, not at the last restored state
        return out, float(self.task_spec(task).success_radius)

    # ---- actions -----------------------------------------------------------------------------------------
    def action_bounds(self, task: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        return -np.ones(4, dtype=np.float32), np.ones(4, dtype=np.float32)

    def expert_policy(self):
        from harness.policies.experts import MetaWorldExpert

        return MetaWorldExpert()

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        for env in self._envs.values():
            env.close()
        self._renderers.clear()
        self._envs.clear()
        self._env = None
