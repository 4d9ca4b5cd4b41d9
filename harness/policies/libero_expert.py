"""A scripted pick-and-place expert for LIBERO from privileged object poses (LIBERO ships no experts).

It covers every task whose BDDL goal is one ``(In obj region)`` or ``(On obj target)`` predicate (progress
family ``pick_place``): all of LIBERO-Object and LIBERO-Spatial and the pick-and-place tasks of LIBERO-Goal.
The plan is read off the goal object's collision geometry (``harness.envs.libero_progress.GoalGeometry``):

- **grasp**: the object's horizontal footprint by principal axes. An object narrower than the open gripper
  across its minor axis is grasped at its centre, fingers closing along that axis, a little below its top; a
  wider one (a bowl) is grasped at the rim nearest the gripper, fingers straddling the wall.
- **phases**: approach above the grasp, descend, close, lift, carry so that the *object* (not the hand) is above
  the target, lower until the object is just above the target's top, release, retreat. The gripper keeps
  pointing down (a tilt correction) and turns about the vertical only to align its fingers.

Actions are OSC_POSE deltas: translation ``clip(gain * error)`` (an action of 1 is 5 cm in robosuite's
default controller), rotation as an axis-angle in the world frame (1 is 0.5 rad), gripper -1 open / +1 close.
Phase changes also happen on a stall (the arm cannot get closer, e.g. the table stops it), so the expert never
hangs; whether it succeeded is the simulator's ``check_success``.
"""

from __future__ import annotations

import numpy as np

from harness.errors import ConfigError
from harness.policies.base import Observation, Policy

POS_GAIN = 12.0  # action per metre of error (1.0 = 5 cm target offset)
YAW_GAIN = 1.5
TILT_GAIN = 2.0
MAX_OPENING = 0.07  # m: widest footprint grasped across (Panda opens ~8 cm; margin for the fingers' pads)
GRASP_DEPTH = 0.025  # m below the object's top where the fingers close
RIM_INSET = 0.012  # m inward from a wide object's outer edge for a rim grasp
HOVER = 0.10  # m above the grasp point before descending
CARRY = 0.15  # m above the higher of object start and target top while carrying
STALL_WINDOW = 6  # steps: the descent has stalled (table or object below) when it sank < 2 mm in this many
RELEASE_CLEARANCE = 0.03  # m between the object's lowest point and the target's top at release

APPROACH, DESCEND, CLOSE, LIFT, CARRY_TO, LOWER, RELEASE, RETREAT = range(8)


def _wrap_half_turn(angle: float) -> float:
    """An angle between two *undirected* axes, in (-pi/2, pi/2]."""
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)


def plan_grasp(points: np.ndarray, grip_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """``(grasp point (3,), finger closing axis (2,), kind)`` for an object given by its geometry points."""
    xy = points[:, :2]
    mean = xy.mean(0)
    cov = np.cov((xy - mean).T) + 1e-12 * np.eye(2)
    _, vecs = np.linalg.eigh(cov)
    minor, major = vecs[:, 0], vecs[:, 1]
    proj_minor, proj_major = (xy - mean) @ minor, (xy - mean) @ major
    centre_xy = mean + minor * 0.5 * (proj_minor.max() + proj_minor.min()) + major * 0.5 * (proj_major.max() + proj_major.min())
    top, bottom = float(points[:, 2].max()), float(points[:, 2].min())
    width = float(proj_minor.max() - proj_minor.min())
    if width <= MAX_OPENING:
        z = max(top - GRASP_DEPTH, 0.5 * (top + bottom))
        return np.array([centre_xy[0], centre_xy[1], z]), minor, "centre"
    # Rim grasp on the side nearest the gripper: fingers close radially, across the wall.
    direction = grip_xy - centre_xy
    direction = direction / max(np.linalg.norm(direction), 1e-9)
    radius = float(np.max((xy - centre_xy) @ direction))
    rim = centre_xy + direction * (radius - RIM_INSET)
    return np.array([rim[0], rim[1], top - 0.5 * GRASP_DEPTH]), direction, "rim"


class LiberoPickPlaceExpert(Policy):
    """Scripted pick-and-place over a ``LiberoBackend`` (reads its live simulator: privileged)."""

    name = "expert"
    families = ("pick_place",)

    def __init__(self, backend) -> None:
        self.backend = backend
        self._geometry = None

    def supports(self, spec) -> bool:
        return spec.family in self.families

    def reset(self, task: str, seed: int) -> None:
        spec = self.backend.task_spec(task)
        if not self.supports(spec):
            raise ConfigError(f"libero expert: task {task} has goal family {spec.family!r}; the scripted expert "
                              f"covers {', '.join(self.families)} tasks only (single In/On goal)")
        self._task = task
        self._geometry = None  # bound at the first act(), after the backend's reset
        self.phase, self.phase_step, self.t = APPROACH, 0, 0
        self._heights: list[float] = []

    # -- helpers ----------------------------------------------------------------------------------------
    def _bind(self) -> None:
        self._geometry = self.backend.goal_geometry()
        g = self._geometry
        pts = g.object_points()
        self.grasp, self.axis, self.grasp_kind = plan_grasp(pts, g.grip_site()[:2])
        self.start_top = float(pts[:, 2].max())

    def _advance(self) -> None:
        self.phase += 1
        self.phase_step = 0
        self._heights = []

    def _action(self, target: np.ndarray, grip: float, align: bool) -> np.ndarray:
        g = self._geometry
        a = np.zeros(7, dtype=np.float64)
        a[:3] = np.clip(POS_GAIN * (target - g.grip_site()), -1.0, 1.0)
        down_err = np.cross(self._site_z(), np.array([0.0, 0.0, -1.0]))
        a[3:5] = np.clip(TILT_GAIN * down_err[:2], -1.0, 1.0)
        if align:
            a[5] = np.clip(YAW_GAIN * self._yaw_error(), -1.0, 1.0)
        a[6] = grip
        return a

    def _site_z(self) -> np.ndarray:
        d = self._geometry.data
        return np.array(d.site_xmat[self._geometry._grip_site].reshape(3, 3)[:, 2])

    def _yaw_error(self) -> float:
        c = self._geometry.closing_axis()[:2]
        cur = np.arctan2(c[1], c[0])
        want = np.arctan2(self.axis[1], self.axis[0])
        return _wrap_half_turn(want - cur)

    # -- policy -----------------------------------------------------------------------------------------
    def act(self, obs: Observation, instruction: str) -> np.ndarray:
        if self._geometry is None:
            if getattr(self, "_task", None) is None:
                raise RuntimeError("LiberoPickPlaceExpert: call reset(task, seed) first")
            self._bind()
        g = self._geometry
        grip = g.grip_site()
        self.phase_step += 1
        self.t += 1
        carry_z = max(self.start_top, g.target_top()) + CARRY
        if self.phase == APPROACH:
            # Objects start a few millimetres above their support and settle in the first steps: the grasp
            # is re-planned until the descent starts.
            self.grasp, self.axis, self.grasp_kind = plan_grasp(g.object_points(), grip[:2])
            target = self.grasp + np.array([0.0, 0.0, HOVER])
            if (np.linalg.norm(target - grip) < 0.015 and abs(self._yaw_error()) < 0.08) or self.phase_step > 80:
                self._advance()
            return self._action(target, -1.0, align=True).astype(np.float32)
        if self.phase == DESCEND:
            err = self.grasp - grip
            self._heights.append(float(grip[2]))
            stalled = len(self._heights) > STALL_WINDOW and self._heights[-STALL_WINDOW - 1] - grip[2] < 0.002
            if np.linalg.norm(err) < 0.008 or (np.linalg.norm(err[:2]) < 0.012 and stalled) or self.phase_step > 80:
                self._advance()
            return self._action(self.grasp, -1.0, align=True).astype(np.float32)
        if self.phase == CLOSE:
            if self.phase_step > 12:
                self._advance()
            return self._action(self.grasp, 1.0, align=False).astype(np.float32)
        if self.phase == LIFT:
            target = np.array([grip[0], grip[1], carry_z])
            if abs(carry_z - grip[2]) < 0.02 or self.phase_step > 60:
                self._advance()
            return self._action(target, 1.0, align=False).astype(np.float32)
        pts = g.object_points()
        centre = 0.5 * (pts.min(0) + pts.max(0))
        goal_xy = g.target_position()[:2] - (centre[:2] - grip[:2])  # where the hand goes so the object is above
        if self.phase == CARRY_TO:
            target = np.array([goal_xy[0], goal_xy[1], carry_z])
            if np.linalg.norm(target - grip) < 0.015 or self.phase_step > 120:
                self._advance()
            return self._action(target, 1.0, align=False).astype(np.float32)
        if self.phase == LOWER:
            z = grip[2] + (g.target_top() + RELEASE_CLEARANCE - float(pts[:, 2].min()))
            target = np.array([goal_xy[0], goal_xy[1], z])
            if np.linalg.norm(target - grip) < 0.01 or self.phase_step > 40:
                self._advance()
            return self._action(target, 1.0, align=False).astype(np.float32)
        if self.phase == RELEASE:
            if self.phase_step > 10:
                self._advance()
            return self._action(grip, -1.0, align=False).astype(np.float32)
        target = np.array([grip[0], grip[1], carry_z])
        return self._action(target, -1.0, align=False).astype(np.float32)
