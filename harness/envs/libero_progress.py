"""Exact progress labels for LIBERO from simulator state (docs/protocols.md#progress-labels, paper App. C).

Same milestones and the same per-frame reading as Meta-World's ``pick_place`` family
(``harness.envs.metaworld_progress``), over the task's BDDL goal ``(In obj region)`` / ``(On obj target)``:

    .2 approach   the grip site is within NEAR of the object's surface (its nearest geometry point)
    .4 grasped    the object is lifted (its lowest point LIFT above where it started) and the gripper is near
    .6 transit    lifted, and f = 1 - d / d0 >= .3, with d the horizontal distance object -> target
    .8 aligned    d <= 2 r (r: the region's smaller half-size; LIBERO's own 3 cm for ``On`` an object)
    1.0           exactly when LIBERO's ``check_success`` holds, never otherwise

Tasks whose goal is not one such predicate (open a drawer, turn on the stove, two objects at once: family
``other``) get 1.0 at success and 0.0 otherwise; no scripted expert covers them yet.

``GoalGeometry`` is the privileged view both the labeller and the scripted expert read: the goal object's
collision-geometry points in world coordinates (mesh vertices, or box corners of primitive geoms), the
target's position and radius.
"""

from __future__ import annotations

import numpy as np

from harness.envs.base import highest_milestone

NEAR = 0.05  # m, as Meta-World's labeller: the gripper is "positioned near the target object"
LIFT = 0.02  # m
ON_RADIUS = 0.03  # m: LIBERO's check_ontop horizontal tolerance
FAMILIES = ("pick_place", "other")
_MAX_POINTS_PER_GEOM = 400


def parse_goal(bddl_file: str) -> list[list[str]]:
    from libero.libero.envs import bddl_utils

    return [[str(t) for t in g] for g in bddl_utils.robosuite_parse_problem(bddl_file)["goal_state"]]


def family_of(goal: list[list[str]]) -> str:
    if len(goal) == 1 and len(goal[0]) == 3 and goal[0][0].lower() in ("in", "on"):
        return "pick_place"
    return "other"


def goal_family(bddl_file: str) -> str:
    return family_of(parse_goal(bddl_file))


class BodyPoints:
    """The collision geometry of a body and its children as points: mesh vertices, or the box corners of
    primitive geoms, kept in each geom's frame and moved with it."""

    def __init__(self, model, data, body: int, what: str) -> None:
        self.model, self.data, self.body = model, data, int(body)
        self._geoms = []
        m = model
        for g in range(m.ngeom):
            if not self._in_subtree(int(m.geom_bodyid[g])) or (m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0):
                continue
            if m.geom_type[g] == 7:  # mjGEOM_MESH
                start, n = int(m.mesh_vertadr[m.geom_dataid[g]]), int(m.mesh_vertnum[m.geom_dataid[g]])
                pts = np.asarray(m.mesh_vert[start:start + n], dtype=np.float64)
                if len(pts) > _MAX_POINTS_PER_GEOM:
                    pts = pts[np.linspace(0, len(pts) - 1, _MAX_POINTS_PER_GEOM).astype(int)]
            else:
                c, h = m.geom_aabb[g][:3], m.geom_aabb[g][3:]
                signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
                pts = c + signs * h
            self._geoms.append((g, pts))
        if not self._geoms:
            raise ValueError(f"libero: {what} has no collision geometry")

    def _in_subtree(self, body: int) -> bool:
        while body > 0:
            if body == self.body:
                return True
            body = int(self.model.body_parentid[body])
        return False

    def points(self) -> np.ndarray:
        """``(N, 3)`` world coordinates now."""
        d = self.data
        return np.concatenate([pts @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g] for g, pts in self._geoms])


class GoalGeometry:
    """The goal object and target of a pick-and-place task, read from the live simulator."""

    def __init__(self, inner_env) -> None:
        goal = [[str(t) for t in g] for g in inner_env.parsed_problem["goal_state"]]
        if family_of(goal) != "pick_place":
            raise ValueError(f"libero: goal {goal} is not a single In/On predicate")
        self.predicate, self.object, self.target = goal[0][0].lower(), goal[0][1], goal[0][2]
        m = inner_env.sim.model._model
        self.model, self.data = m, inner_env.sim.data._data
        self._object = BodyPoints(m, self.data, inner_env.obj_body_id[self.object], f"object {self.object}")
        self._grip_site = m.site("gripper0_grip_site").id
        self._target_points = None
        if self.target in inner_env.object_sites_dict:
            site = m.site(self.target).id
            self._target = ("site", site)
            self.radius = float(min(m.site_size[site][:2]))
        else:
            body = inner_env.obj_body_id[self.target]
            self._target = ("body", body)
            self._target_points = BodyPoints(m, self.data, body, f"target {self.target}")
            self.radius = ON_RADIUS

    def object_points(self) -> np.ndarray:
        return self._object.points()

    def grip_site(self) -> np.ndarray:
        return np.array(self.data.site_xpos[self._grip_site])

    def closing_axis(self) -> np.ndarray:
        """The direction the Panda fingers close along (the grip site's x axis), world frame."""
        return np.array(self.data.site_xmat[self._grip_site].reshape(3, 3)[:, 0])

    def target_position(self) -> np.ndarray:
        kind, i = self._target
        return np.array(self.data.site_xpos[i] if kind == "site" else self.data.xpos[i])

    def target_top(self) -> float:
        """Height of the target's highest collision point (``On`` an object), or of the region's site (``In``)."""
        if self._target_points is None:
            return float(self.target_position()[2])
        return float(self._target_points.points()[:, 2].max())


class LiberoProgressLabeller:
    """Labels one episode; built at reset."""

    def __init__(self, inner_env) -> None:
        self.env = inner_env
        goal = [[str(t) for t in g] for g in inner_env.parsed_problem["goal_state"]]
        self.family = family_of(goal)
        self.geometry = GoalGeometry(inner_env) if self.family == "pick_place" else None
        m = inner_env.sim.model._model
        self._grip_site = m.site("gripper0_grip_site").id
        if self.geometry is not None:
            pts = self.geometry.object_points()
            self.bottom0 = float(pts[:, 2].min())
            self.d0 = max(self._distance(pts), 1e-6)

    def _distance(self, pts: np.ndarray) -> float:
        centre = 0.5 * (pts.min(0) + pts.max(0))
        return float(np.linalg.norm(centre[:2] - self.geometry.target_position()[:2]))

    def observe(self, success: bool) -> tuple[np.ndarray, float]:
        """``(state vector, label)`` of the current frame, reading the object's geometry once."""
        pts = None if self.geometry is None else self.geometry.object_points()
        return self.state_vector(pts), self.label(success, pts)

    def state_vector(self, pts: np.ndarray | None) -> np.ndarray:
        """Proprio + privileged goal state: grip site (3), eef quat (4), finger joints (2)[, object centre (3),
        target (3)] — what datasets store as ``proprio``. ``pts``: the object's geometry points now."""
        inner = self.env
        d = inner.sim.data._data
        robot = inner.robots[0]
        parts = [d.site_xpos[self._grip_site], inner.sim.data.get_body_xquat(robot.robot_model.eef_name),
                 d.qpos[robot._ref_gripper_joint_pos_indexes]]
        if self.geometry is not None:
            parts += [0.5 * (pts.min(0) + pts.max(0)), self.geometry.target_position()]
        return np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])

    def label(self, success: bool, pts: np.ndarray | None) -> float:
        if success:
            return 1.0
        if self.geometry is None:
            return 0.0
        near = float(np.min(np.linalg.norm(pts - self.geometry.grip_site(), axis=1))) <= NEAR
        lifted = float(pts[:, 2].min()) > self.bottom0 + LIFT
        d = self._distance(pts)
        f = 1.0 - d / self.d0
        levels = (near, lifted and near, lifted and f >= 0.3, d <= 2.0 * self.geometry.radius)
        return highest_milestone(levels)
