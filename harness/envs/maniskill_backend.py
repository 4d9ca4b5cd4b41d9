"""ManiSkill 3 (SAPIEN) backend: the RoboTwin-like platform of the paper's Table 4, as an optional extra.

Install: ``bash scripts/setup.sh --with maniskill`` (``pip install -e ".[maniskill]"``). ManiSkill's motion
planner (mplib 0.1.1) segfaults under numpy 2, so the extra pins numpy < 2 for the whole environment; Meta-World,
LIBERO and the harness run on numpy 1.26 too (the full test suite passes there, measured), so one environment
holds all three platforms; see README "Platforms".

Facts this file relies on (docs/platforms.md, checked against mani-skill 3.0.1 / sapien 3.0.3):
- CPU simulation and CPU rendering: ``sim_backend="cpu"``, ``render_backend="cpu"``; SAPIEN renders through
  Vulkan, on this kind of machine Mesa >= 25's lavapipe (``harness.envs.vulkan`` finds or installs it).
- Views: ``base_camera`` (third-person) and ``hand_camera`` (wrist) of the ``panda_wristcam`` robot, captured
  on demand (the env itself observes state only, so stepping does not render). The bimanual
  ``TwoRobotStackCube-v1`` has two robots: ``hand_camera`` is the left one's (ManiSkill's agent 0) and
  ``right_hand_camera`` the right one's (agent 1); only that task has it.
- Actions: ``pd_joint_delta_pos`` — per robot, 7 joint-position deltas (normalised: 1 = 0.1 rad) and the gripper:
  8 dimensions, 16 on the bimanual task (left robot first, as ManiSkill orders its agents). The harness's
  convention is "gripper dimension positive closes" (``gripper_dims``: 7, and 15 on the bimanual task);
  ManiSkill's is the opposite (1 open, -1 closed), so the backend negates it.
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

# MuJoCo's GL stack (Mesa 22's EGL) must be loaded before SAPIEN loads Mesa 25's lavapipe: the other way round a
# later MuJoCo render in the same process fails with "gladLoadGL error" (measured: a ManiSkill frame, then a
# Meta-World one, in one process; found when the test files ran in another order).
from harness.envs import rendering  # noqa: F401
from harness.envs.base import EnvBackend, SimState, StepResult, TaskSpec, highest_milestone
from harness.envs.maniskill_panda import ARM_DIM, world_position
from harness.errors import ConfigError, PlatformUnavailable, did_you_mean

VIEWS = ("base_camera", "hand_camera")
#: views of the bimanual task only: the second robot's wrist camera
BIMANUAL_VIEWS = ("right_hand_camera",)
CONTROL_MODE = "pd_joint_delta_pos"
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
    # ManiSkill's logger is named "mani_skill " (trailing space, mani_skill/utils/logging_utils.py). It warns that
    # panda_wristcam is not among PickCube's and PushCube's supported robots: it is the same Panda with a wrist
    # camera, and their experts succeed with it (benchmarks/results/platform_maniskill.json).
    for name in ("mani_skill", "mani_skill "):
        logging.getLogger(name).setLevel(logging.ERROR)
    return gym


class ManiSkillBackend(EnvBackend):
    """ManiSkill 3 tabletop tasks (no asset download) with multi-view CPU rendering and exact replay."""

    name = "maniskill"

    @classmethod
    def robot_state_columns(cls, proprio_dim: int) -> tuple[int, ...]:
        # ``_result``: [qpos of each robot (9), tcp (3), object (3), goal (3)] (+ the right tcp (3) and the goal
        # region (3) with two robots): the joint positions and the tool centre points are the robots' own
        if proprio_dim == 9 + 9:
            return tuple(range(12))
        if proprio_dim == 2 * 9 + 5 * 3:
            return tuple(range(21)) + (27, 28, 29)
        raise ValueError(f"maniskill: a proprio of {proprio_dim} values; expected 18 (one Panda) or 33 (two)")
    third_person_view = "base_camera"
    requirements = ("mani-skill", "sapien", "mplib", "numpy")
    enable_command = 'bash scripts/setup.sh --with maniskill  (pip install -e ".[maniskill]"; pins numpy < 2)'
    data_defaults = {"tasks": ("PickCube-v1", "StackCube-v1", "PushCube-v1", "PegInsertionSide-v1"),
                     "views": VIEWS}
    restore_replays = True  # set_state replays from the reset: exact, where ManiSkill's own set_state is not

    def __init__(self, resolution: int = 64, views=VIEWS, fast_render: bool = True) -> None:
        # fast_render: the other backends' MuJoCo render settings; SAPIEN's renderer has none to switch (the
        # argument keeps make_env's one signature)
        if int(resolution) < 8:
            raise ConfigError(f"maniskill: resolution must be >= 8 pixels, got {resolution}")
        self.resolution = int(resolution)
        self.views = self.check_views(views)
        self._task_table = load_task_table()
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
        return list(VIEWS + BIMANUAL_VIEWS)

    def robots(self, task: str) -> int:
        """How many robots ``task`` has (``robots`` in maniskill_tasks.toml; 1 unless it says otherwise)."""
        self.task_spec(task)
        return int(self._task_table[task].get("robots", 1))

    def task_view_names(self, task: str) -> list[str]:
        return list(VIEWS + BIMANUAL_VIEWS) if self.robots(task) == 2 else list(VIEWS)

    def _sensor_uid(self, view: str) -> str:
        """ManiSkill's camera name of a harness view: with two robots, their cameras are prefixed by agent."""
        if self.robots(self._task) == 1:
            return view
        return {"hand_camera": "panda_wristcam-0-hand_camera",
                "right_hand_camera": "panda_wristcam-1-hand_camera"}.get(view, view)

    # ---- simulators ------------------------------------------------------------------------------------
    def _make(self, task: str, control_mode: str, render: bool):
        gym = _import_maniskill()
        from harness.envs.vulkan import ensure_cpu_vulkan

        ensure_cpu_vulkan()  # SAPIEN needs a render device even to load the robot's materials
        # The env observes state only; frames are captured on demand in render(). The planning env's sensors
        # are never captured (smallest size).
        size = self.resolution if render else 8
        robots = self.robots(task)
        kwargs = dict(obs_mode="state_dict", sim_backend="cpu", render_backend="cpu", control_mode=control_mode,
                      robot_uids=("panda_wristcam",) * robots if robots > 1 else "panda_wristcam",
                      sensor_configs=dict(width=size, height=size),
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
        self.check_task_views(task, self.views)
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
        grippers = list(self.gripper_dims(len(native)))
        native[grippers] = -native[grippers]  # harness: +1 closes; ManiSkill: +1 opens
        if len(native) > ARM_DIM:  # several robots: ManiSkill takes one action per agent, keyed by its uid
            uids = self.unwrapped.agent.agents_dict  # left robot first
            native = {uid: native[i * ARM_DIM:(i + 1) * ARM_DIM] for i, uid in enumerate(uids)}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, _, _, _, info = self.raw_env.step(native)
        self._actions.append(np.array(action, dtype=np.float32))
        self._info = info

    def step(self, action: np.ndarray) -> StepResult:
        action = np.asarray(action, dtype=np.float32)
        width = ARM_DIM * self.robots(self._task)
        if action.shape != (width,):
            raise ValueError(f"maniskill: an action of {self._task} has shape ({width},) [per robot: 7 joint deltas, "
                             f"gripper], got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"maniskill: action has non-finite values: {action}")
        self._step_raw(action)
        return self._result()

    def agents(self) -> list:
        """The current task's robots (ManiSkill agents), left first."""
        agent = self.unwrapped.agent
        return list(agent.agents) if hasattr(agent, "agents") else [agent]

    def _quantities(self) -> dict:
        """The task's object points the labeller reads: tcp, object, goal (world frame, metres); on the bimanual
        task also the right robot's tcp ``tcp_right`` and the goal region ``region``."""
        u = self.unwrapped
        t = self._task_table[self._task]
        agents = self.agents()
        q = {"tcp": world_position(agents[0].tcp)}
        if len(agents) > 1:
            q["tcp_right"] = world_position(agents[1].tcp)
        q["obj"] = world_position(getattr(u, t["object"]))
        for key in ("goal", "region"):
            if t.get(key):
                q[key] = world_position(getattr(u, t[key]))
        return q

    def _goal_distance(self, q: dict) -> float:
        """The task's distance to done: object -> goal (3-D for pick-and-place, horizontal for sliding), or the
        peg head's offset from the hole (ManiSkill's own ``peg_head_pos_at_hole``)."""
        t = self._task_table[self._task]
        if t["family"] == "bimanual_stack":  # the bottom cube's horizontal distance to the goal region
            return float(np.linalg.norm(q["goal"][:2] - q["region"][:2]))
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
        bimanual   either tcp <= NEAR    top cube grasped       grasped, bottom cube    top cube on the bottom
                   of its cube           (left robot)           in the goal region      one, in the region
        ========== ===================== ====================== ======================= ========================
        ``f = 1 - d / d0`` with ``d`` the goal distance (``_goal_distance``) and ``d0`` its value at reset. The
        bimanual stages are ManiSkill's own (its dense reward's stages and ``info`` flags); success is the stack
        in the region with both grippers released.
        """
        if success:
            return 1.0
        t = self._task_table[self._task]
        if t["family"] == "bimanual_stack":
            info = {k: bool(np.asarray(self._info[k]).reshape(-1)[0])
                    for k in ("is_cubeA_grasped", "cubeB_placed", "is_cubeA_on_cubeB")}
            near = min(float(np.linalg.norm(q["tcp"] - q["obj"])),
                       float(np.linalg.norm(q["tcp_right"] - q["goal"]))) <= NEAR
            grasped = info["is_cubeA_grasped"]
            return highest_milestone((near, grasped, grasped and info["cubeB_placed"],
                                      info["is_cubeA_on_cubeB"] and info["cubeB_placed"]))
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
        q = self._quantities()
        # [qpos of each robot (9 each), tcp, object, goal] (+ the right tcp and goal region with two robots)
        state = np.concatenate([a.robot.get_qpos()[0].cpu().numpy().astype(np.float64) for a in self.agents()]
                               + [q["tcp"], q["obj"], q.get("goal", np.zeros(3))]
                               + [q[k] for k in ("tcp_right", "region") if k in q])
        return StepResult(state=state, success=success, progress=self._label(success, q),
                          info={"success": success})

    def render(self, views=None) -> dict[str, np.ndarray]:
        views = self.views if views is None else self.check_views(views)
        self.check_task_views(self._task, views)
        u = self.unwrapped
        # ManiSkill's own sensor read-out captures every camera with depth; only the asked views' colour is
        # needed (rendering is nearly all of a step's cost on the CPU).
        for obj in u._hidden_objects:
            obj.hide_visual()
        u.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        sensors = u.scene.sensors
        uids = {v: self._sensor_uid(v) for v in views}
        for uid in uids.values():
            sensors[uid].capture()
        return {v: np.ascontiguousarray(sensors[uid].get_obs(rgb=True, depth=False, position=False,
                                                             segmentation=False)["rgb"][0].cpu().numpy())
                for v, uid in uids.items()}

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
    def action_bounds(self, task: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        task = task or self._task
        width = ARM_DIM * (self.robots(task) if task else 1)
        return -np.ones(width, dtype=np.float32), np.ones(width, dtype=np.float32)

    def gripper_dims(self, action_dim: int) -> tuple[int, ...]:
        if action_dim % ARM_DIM:
            raise ValueError(f"maniskill: an action has {ARM_DIM} dimensions per robot, got width {action_dim}")
        return tuple(range(ARM_DIM - 1, action_dim, ARM_DIM))

    def expert_policy(self):
        from harness.policies.maniskill_expert import ManiSkillExpert

        return ManiSkillExpert(self)

    def close(self) -> None:
        for env in list(self._envs.values()) + list(self._planning_envs.values()):
            try:
                env.close()
            except Exception:  # SAPIEN may already have released its scene
                pass
        self._envs.clear()
        self._planning_envs.clear()
        self._task = None
