"""ManiSkill's scripted experts: its own motion-planning solutions (``mani_skill.examples.motionplanning``) for
the single-arm tasks, and the harness's two-arm expert for the bimanual task, chosen per task (``ManiSkillExpert``).

A solution plans with mplib on privileged state and drives its env itself, in ``pd_joint_pos`` (absolute joint
targets). Here it runs on the backend's planning env — a second simulator of the same task reset with the same
seed, so the same scene — and its commanded targets are recorded. The expert then tracks that joint path in the
harness's ``pd_joint_delta_pos`` action space, closed loop: each action is the delta from the robot's current
joints to the next planned target (clipped to the controller's 0.1 rad), and the planned gripper command
(negated into the harness convention, +1 closes). When the plan is used up it holds still. Wrapped by the
suboptimal policies, the same tracking corrects part of their noise, as Meta-World's experts do.
"""

from __future__ import annotations

import warnings

import numpy as np

from harness.envs.maniskill_panda import DELTA_LIMIT
from harness.errors import ConfigError
from harness.policies.base import Observation, Policy
from harness.policies.maniskill_bimanual_expert import ManiSkillBimanualStackExpert


def _solutions() -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from mani_skill.examples.motionplanning.panda.run import MP_SOLUTIONS
    return MP_SOLUTIONS


class ManiSkillMotionPlanningExpert(Policy):
    name = "expert"

    def __init__(self, backend) -> None:
        self.backend = backend
        self._plan: list[np.ndarray] | None = None

    def supports(self, spec) -> bool:
        return spec.name in _solutions()

    def reset(self, task: str, seed: int) -> None:
        if task not in _solutions():
            raise ConfigError(f"maniskill expert: no motion-planning solution for {task}; ManiSkill has them for "
                              f"{', '.join(sorted(_solutions()))}")
        self._task, self._seed = task, int(seed)
        self._plan, self._k = None, 0

    def plan(self) -> list[np.ndarray]:
        """The solution's commanded ``pd_joint_pos`` targets (8: 7 joints + gripper, ManiSkill's sign)."""
        env = self.backend.planning_env(self._task)
        recorded: list[np.ndarray] = []
        step = env.step

        def recording_step(action):
            recorded.append(np.asarray(action, dtype=np.float64).reshape(-1).copy())
            return step(action)

        env.step = recording_step
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                # Rebuild the scene first (PhysX keeps contact caches across resets), so that the plan is a
                # function of (task, seed) alone, whichever episodes this worker planned before.
                env.reset(seed=self._seed, options={"reconfigure": True})
                _solutions()[self._task](env, seed=self._seed)
        finally:
            del env.step  # back to the class's method
        if not recorded:
            raise RuntimeError(f"maniskill expert: the {self._task} solution commanded no action (seed {self._seed})")
        return recorded

    def act(self, obs: Observation, instruction: str) -> np.ndarray:
        if getattr(self, "_task", None) is None:
            raise RuntimeError("ManiSkillMotionPlanningExpert: call reset(task, seed) first")
        if self._plan is None:
            self._plan = self.plan()
        target = self._plan[min(self._k, len(self._plan) - 1)]
        self._k += 1
        qpos = np.asarray(obs.state[:7], dtype=np.float64)  # the backend's state starts with the robot's qpos
        action = np.empty(8, dtype=np.float32)
        if self._k > len(self._plan):  # plan used up: hold
            action[:7] = 0.0
        else:
            action[:7] = np.clip((target[:7] - qpos) / DELTA_LIMIT, -1.0, 1.0)
        action[7] = -np.clip(target[7], -1.0, 1.0)  # ManiSkill +1 open -> harness +1 close
        return action


class ManiSkillExpert(Policy):
    """The expert of each ManiSkill task: the motion-planning solution where ManiSkill has one, else the
    harness's bimanual expert (``TwoRobotStackCube-v1``)."""

    name = "expert"

    def __init__(self, backend) -> None:
        self.backend = backend
        self.experts = (ManiSkillMotionPlanningExpert(backend), ManiSkillBimanualStackExpert(backend))
        self.current: Policy | None = None

    def supports(self, spec) -> bool:
        return any(e.supports(spec) for e in self.experts)

    def reset(self, task: str, seed: int) -> None:
        spec = self.backend.task_spec(task)
        self.current = next((e for e in self.experts if e.supports(spec)), None)
        if self.current is None:
            raise ConfigError(f"maniskill expert: no scripted expert covers {task}")
        self.current.reset(task, seed)

    def act(self, obs: Observation, instruction: str) -> np.ndarray:
        if self.current is None:
            raise RuntimeError("ManiSkillExpert: call reset(task, seed) first")
        return self.current.act(obs, instruction)
