"""Exact progress labels for Meta-World from simulator state (docs/protocols.md#progress-labels, paper App. C).

The paper asks a VLM to grade each frame independently into 0 / .2 / .4 / .6 / .8 / 1.0. Here the same
milestones are read off the simulator, per frame, without looking at earlier frames (so a label can fall back,
exactly as the VLM's would when the robot drops an object). ``1.0`` is given exactly when Meta-World's
``info["success"]`` is set, and never otherwise.

Each task belongs to a family whose milestones are predicates over a few quantities:
``tcp`` (gripper centre), ``obj`` (the task's main object point: puck, handle, button top, peg), its position at
reset ``obj0``, and the task's own goal distance ``d`` (``info["obj_to_target"]``, or the door's x offset) with
its value at reset ``d0``; ``f = 1 - d / d0`` is the fraction of the way done.

========== ============================ ======================= =================== ====================
family     .2 approach / contact        .4 lifted / grasped     .6 in transit       .8 aligned
========== ============================ ======================= =================== ====================
pick_place |tcp-obj| <= NEAR            held and lifted         lifted and f >= .3  d <= 2 r
slide      |tcp-obj| <= NEAR            object displaced        f >= .3             d <= 2 r
articulated |tcp-obj| <= NEAR           |tcp-obj| <= TOUCH or   f >= .4             f >= .75 or d <= 2 r
                                        f >= .1
reach      f >= .2                      f >= .4                 f >= .6             f >= .8 or d <= 2 r
========== ============================ ======================= =================== ====================

``r`` is the task's success radius (``metaworld_tasks.toml``). Each label is the highest milestone whose
predicate holds.
"""

from __future__ import annotations

import numpy as np

from harness.envs.base import highest_milestone

NEAR = 0.05  # m: the gripper is "positioned near the target object" (App. C, 0.2)
TOUCH = 0.03  # m: Meta-World's own near_object radius, taken as contact with a handle/button
LIFT = 0.02  # m: Meta-World's own lift threshold in grasp_success (obj z above its reset z)
DISPLACED = 0.02  # m: a sliding object has been moved by the gripper
FAMILIES = ("pick_place", "slide", "articulated", "reach")


def goal_distance(env, obs: np.ndarray, info: dict) -> float:
    """The task's own distance to success (the quantity its ``evaluate_state`` thresholds)."""
    if type(env).__name__.startswith("SawyerDoorEnv"):
        # door-open reports obj_to_target = 0; its success is |handle x - target x| <= 0.08.
        return float(abs(obs[4] - env._target_pos[0]))
    return float(info["obj_to_target"])


class ProgressLabeller:
    """Labels one episode; built at reset from the reset state's ``obs`` and ``info``."""

    def __init__(self, env, family: str, success_radius: float, obs0: np.ndarray, info0: dict) -> None:
        if family not in FAMILIES:
            raise ValueError(f"unknown progress family {family!r}; expected one of {FAMILIES}")
        self.env, self.family, self.radius = env, family, float(success_radius)
        self.obj0 = self._obj().copy()
        self.d0 = max(goal_distance(env, obs0, info0), 1e-6)

    def _obj(self) -> np.ndarray:
        return np.asarray(self.env._get_pos_objects()[:3], dtype=np.float64)

    def label(self, obs: np.ndarray, info: dict) -> float:
        if bool(info["success"]):
            return 1.0
        env = self.env
        obj = self._obj()
        tcp_to_obj = float(np.linalg.norm(np.asarray(env.tcp_center) - obj))
        d = goal_distance(env, obs, info)
        f = 1.0 - d / self.d0
        aligned = d <= 2.0 * self.radius
        near = tcp_to_obj <= NEAR
        if self.family == "pick_place":
            lifted = obj[2] > self.obj0[2] + LIFT
            levels = (near, lifted and near, lifted and f >= 0.3, aligned)
        elif self.family == "slide":
            displaced = float(np.linalg.norm(obj[:2] - self.obj0[:2])) > DISPLACED
            levels = (near, displaced, displaced and f >= 0.3, displaced and aligned)
        elif self.family == "articulated":
            engaged = tcp_to_obj <= TOUCH or f >= 0.1
            levels = (near, engaged, f >= 0.4, f >= 0.75 or aligned)
        else:  # reach
            levels = (f >= 0.2, f >= 0.4, f >= 0.6, f >= 0.8 or aligned)
        return highest_milestone(levels)
