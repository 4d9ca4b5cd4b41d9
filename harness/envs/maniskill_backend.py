"""ManiSkill 3 (SAPIEN) backend: the RoboTwin-like platform of the paper's Table 4, as an optional extra.

Install: ``bash scripts/setup.sh --with maniskill`` (``pip install -e ".[maniskill]"``). ManiSkill's motion
planner (mplib 0.1.1) segfaults under numpy 2, so the extra pins numpy < 2 for the whole environment; Meta-World,
LIBERO and the harness run on numpy 1.26 too (the full test suite passes there, measured), so one environment
holds all three platforms; see README "Platforms".

Facts this file relies on (PLATFORMS.md, checked against mani-skill 3.0.1 / sapien 3.0.3):
- CPU simulation and CPU rendering: ``sim_backend="cpu"``, ``render_backend="cpu"``; SAPIEN renders through
  Vulkan, on this kind of machine Mesa >= 25's lavapipe (``harness.envs.vulkan`` finds or installs it).
- Views: ``base_camera`` (third-person) and ``hand_camera`` (wrist) of the ``panda_wristcam`` robot, captured
  on demand (the env itself observes state only, so stepping does not render).
- Actions: ``pd_joint_delta_pos`` — 7 joint-position deltas (normalised: 1 = 0.1 rad) and the gripper. The
  harness's convention is "last dimension = gripper, positive closes"; ManiSkill's is the opposite (1 open,
  -1 closed), so the backend negates it.
- Replay from ``reset(seed)`` + actions is byte-identical; ManiSkill's own ``set_state`` restores poses and
  velocities but not PhysX's contact caches (measured: 2e-3 off after 5 steps). So a ``SimState`` carries the
  episode's action history and ``set_state`` replays it from the reset (no rendering: hundreds of steps/s).
- Success and the milestones come from ``info`` and the task's object poses (``maniskill_tasks.toml``).
"""

from __future__ import annotations

import functools
import logging
import tomllib
import warnings
from importlib import resources

import numpy as np

from harness.envs.base import EnvBackend, SimState, StepResult, TaskSpec, highest_milestone
from harness.errors import ConfigError, PlatformUnavailable, did_you_mean

VIEWS = ("base_camera", "hand_camera")
ACTION_DIM = 8
CONTROL_MODE = "pd_joint_delta_pos"
DELTA_LIMIT = 0.1  # rad per step at action 1 (ManiSkill's Panda pd_joint_delta_pos config)
NEAR = 0.05  # m, as the other platforms' labellers
DISPLACED = 0.02  # m: a sliding object has been moved


@functools.cache
def load_task_table() -> dict[str, dict]:
    return tomllib.loads(resources.files("harness.envs").joinpath("maniskill_tasks.toml").read_text())


def _import_maniskill():
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import gymnasium as gym
            import mani_skill.envs  # noqa: F401  (registers the tasks)
    except ImportError as e:
        raise PlatformUnavailable(f"maniskill: ManiSkill 3 is not installed in this environment ({e}); enable it "
                                  f"with: {ManiSkillBackend.enable_command}") from e
    logging.getLogger("mani_skill").setLevel(logging.ERROR)
    return gym


class ManiSkillBackend(EnvBackend):
    """ManiSkill 3 tabletop tasks (no asset download) with multi-view CPU rendering and exact replay."""

    name = "maniskill"
    third_person_view = "base_camera"
    requirements = ("mani-skill", "sapien", "mplib", "numpy")
    enable_command = 'bash scripts/setup.sh --with maniskill  (pip install -e ".[maniskill]"; pins numpy < 2)'
    data_defaults = {"tasks": ("PickCube-v1", "StackCube-v1", "PushCube-v1", "PegInsertionSide-v1"),
                     "views": VIEWS}

    def __init__(self, resolution: int = 64, views=VIEWS, fast_render: bool = True) -> None:
        if int(resolution) < 8:
            raise ConfigError(f"maniskill: resolution must be >= 8 pixels, got {resolution}")
        self.resolution = int(resolution)
        self.views = self.check_views(views)
        self._envs: dict[str, object] = {}
        self._planning_envs: dict[str, object] = {}
        self._task: str | None = None
        self._seed: int | None = None
        self._actions: list[np.ndarray] = []
        self._info: dict = {}
        self._start: dict = {}

    # ---- tasks and views -------------------------------------------------------------------------------
    def task_names(self) -> list[str]:
        _import_maniskill()
        return list(load_task_table())

    def task_spec(self, task: str) -> TaskSpec:
        table = load_task_table()
        if task not in table:
            raise did_you_mean(task, table, "maniskill task")
        t = table[task]
        return TaskSpec(name=task, instruction=t["instruction"], max_steps=int(t["max_steps"]), family=t["family"],
                        success_radius=float(t.get("success_radius", 0.0)))

    def view_names(self) -> list[str]:
        return list(VIEWS)

    # ---- simulators ------------------------------------------------------------------------------------
    def _make(self, task: str, control_mode: str, render: bool):
        gym = _import_maniskill()
        from harness.envs.vulkan import ensure_cpu_vulkan

        ensure_cpu_vulkan()  # SAPIEN needs a render device even to load the robot's materials
        # The env observes state only; frames are captured on demand in render(). The planning env's sensors
        # are never captured (smallest size).
        size = self.resolution if render else 8
        kwargs = dict(obs_mode="state_dict", sim_backend="cpu", render_backend="cpu", control_mode=control_mode,
                      robot_uids="panda_wristcam", sensor_configs=dict(width=size, height=size),
                      max_episode_steps=100_000)  # the harness's own max_steps ends episodes
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return gym.make(task, **kwargs)

    def _raw(self, task: str):
        self.task_spec(task)
        if task not in self._envs:
            self._envs[task] = self._make(task, CONTROL_MODE, render=True)
        return self._envs[task]

    def planning_env(self, task: str):
        """A second env of ``task`` in ``pd_joint_pos`` (what ManiSkill's motion-planning solutions drive)."""
        if task not in self._planning_envs:
            self._planning_envs[task] = self._make(task, "pd_joint_pos", render=False)
        return self._planning_envs[task]

    @property
    def raw_env(self):
        if self._task is None:
            raise RuntimeError("maniskill: call reset(task, seed) first")
        return self._envs[self._task]

    @property
    def unwrapped(self):
        return self.raw_env.unwrapped

    # ---- episode -----------------------------------------------------------------------------------------
    def reset(self, task: str, seed: int) -> StepResult:
        env = self._raw(task)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # A rebuilt scene: PhysX keeps contact caches across plain resets, so an episode replayed after
            # another one drifts (measured); reconfiguring makes every reset start from the same PhysX state.
            _, info = env.reset(seed=int(seed), options={"reconfigure": True})
        self._task, self._seed, self._actions = task, int(seed), []
        self._info = info
        self._start = self._quantities()
        self._d0 = self._goal_distance(self._start)
        return self._result()

    def _step_raw(self, action: np.ndarray):
        native = np.array(action, dtype=np.float32)
        native[-1] = -native[-1]  # harness: +1 closes; ManiSkill: +1 opens
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, _, _, _, info = self.raw_env.step(native)
        self._actions.append(np.array(action, dtype=np.float32))
        self._info = info

    def step(self, action: np.ndarray) -> StepResult:
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"maniskill: an action has shape (8,) [7 joint deltas, gripper], got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"maniskill: action has non-finite values: {action}")
        self._step_raw(action)
        return self._result()

    def _quantities(self) -> dict:
        """The task's object points the labeller reads: tcp, object, goal (world frame, metres)."""
        u = self.unwrapped
        t = load_task_table()[self._task]
        q = {"tcp": u.agent.tcp.pose.p[0].cpu().numpy().astype(np.float64)}
        q["obj"] = getattr(u, t["object"]).pose.p[0].cpu().numpy().astype(np.float64)
        goal = t.get("goal")
        if goal:
            q["goal"] = getattr(u, goal).pose.p[0].cpu().numpy().astype(np.float64)
        return q

    def _goal_distance(self, q: dict) -> float:
        """The task's distance to done: object -> goal (3-D for pick-and-place, horizontal for sliding), or the
        peg head's offset from the hole (ManiSkill's own ``peg_head_pos_at_hole``)."""
        t = load_task_table()[self._task]
        if t["family"] == "insert":
            return float(np.linalg.norm(np.asarray(self._info["peg_head_pos_at_hole"]).reshape(-1)[:3]))
        if t["family"] == "slide":
            return float(np.linalg.norm(q["obj"][:2] - q["goal"][:2]))
        return float(np.linalg.norm(q["obj"] - q["goal"] - np.asarray(t.get("goal_offset", [0.0, 0.0, 0.0]))))

    def _label(self, success: bool, q: dict) -> float:
        """Milestones (App. C), per frame from simulator state; 1.0 exactly when ManiSkill reports success.

        ========== ===================== ====================== ======================= ========================
        family     .2 approach           .4 grasped / moved     .6 in transit           .8 aligned
        ========== ===================== ====================== ======================= ========================
        pick_place |tcp - obj| <= NEAR   grasped (is_grasping)  grasped, f >= .3        d <= 2 r (StackCube: on B)
        slide      |tcp - obj| <= NEAR   displaced > DISPLACED  displaced, f >= .3      displaced, d <= 2 r
        insert     |tcp - peg| <= NEAR   grasped                grasped, f >= .3        grasped, head within 1 cm
                                                                                        of the hole axis
        ========== ===================== ====================== ======================= ========================
        ``f = 1 - d / d0`` with ``d`` the goal distance (``_goal_distance``) and ``d0`` its value at reset.
        """
        if success:
            return 1.0
        t = load_task_table()[self._task]
        q0 = self._start
        u = self.unwrapped
        near = float(np.linalg.norm(q["tcp"] - q["obj"])) <= NEAR
        d = self._goal_distance(q)
        f = 1.0 - d / max(self._d0, 1e-6)
        if t["family"] == "slide":
            displaced = float(np.linalg.norm(q["obj"][:2] - q0["obj"][:2])) > DISPLACED
            levels = (near, displaced, displaced and f >= 0.3, displaced and d <= 2.0 * t["success_radius"])
        else:
            grasped = bool(u.agent.is_grasping(getattr(u, t["object"]))[0])
            if t["family"] == "insert":
                head = np.asarray(self._info["peg_head_pos_at_hole"]).reshape(-1)[:3]
                aligned = grasped and float(np.linalg.norm(head[1:])) <= 0.01
            elif "aligned_flag" in t:
                aligned = bool(np.asarray(self._info[t["aligned_flag"]]).reshape(-1)[0])
            else:
                aligned = d <= 2.0 * t["success_radius"]
            levels = (near, grasped, grasped and f >= 0.3, aligned)
        return highest_milestone(levels)

    def _result(self) -> StepResult:
        success = bool(np.asarray(self._info.get("success", False)).reshape(-1)[0])
        u = self.unwrapped
        q = self._quantities()
        state = np.concatenate([u.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64), q["tcp"], q["obj"],
                                q.get("goal", np.zeros(3))])
        return StepResult(state=state, success=success, progress=self._label(success, q),
                          info={"success": success})

    def render(self, views=None) -> dict[str, np.ndarray]:
        views = self.views if views is None else self.check_views(views)
        u = self.unwrapped
        # ManiSkill's own sensor read-out captures every camera with depth; only the asked views' colour is
        # needed (rendering is nearly all of a step's cost on the CPU).
        for obj in u._hidden_objects:
            obj.hide_visual()
        u.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        sensors = u.scene.sensors
        for v in views:
            sensors[v].capture()
        return {v: np.ascontiguousarray(sensors[v].get_obs(rgb=True, depth=False, position=False, segmentation=False)
                                        ["rgb"][0].cpu().numpy()) for v in views}

    def get_state(self) -> SimState:
        physics = self.unwrapped.get_state()[0].cpu().numpy().astype(np.float64)
        return SimState(task=self._task, seed=self._seed, physics=physics,
                        extra={"actions": [a.copy() for a in self._actions]})

    def set_state(self, state: SimState) -> None:
        history = state.extra["actions"]
        same_episode = (state.task, state.seed) == (self._task, self._seed)
        done = len(self._actions)
        if not (same_episode and done <= len(history)
                and all(np.array_equal(a, b) for a, b in zip(self._actions, history[:done]))):
            self.reset(state.task, state.seed)
            done = 0
        for a in history[done:]:
            self._step_raw(a)

    # ---- actions -----------------------------------------------------------------------------------------
    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return -np.ones(ACTION_DIM, dtype=np.float32), np.ones(ACTION_DIM, dtype=np.float32)

    def expert_policy(self):
        from harness.policies.maniskill_expert import ManiSkillMotionPlanningExpert

        return ManiSkillMotionPlanningExpert(self)

    def close(self) -> None:
        for env in list(self._envs.values()) + list(self._planning_envs.values()):
            try:
                env.close()
            except Exception:  # SAPIEN may already have released its scene
                pass
        self._envs.clear()
        self._planning_envs.clear()
        self._task = None
