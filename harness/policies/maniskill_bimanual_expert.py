"""A two-arm scripted expert for ManiSkill's ``TwoRobotStackCube-v1`` (the bimanual, RoboTwin-like task).

ManiSkill ships no motion-planning solution for it, so this expert is the harness's own, from privileged poses.
The task (ManiSkill's docstring and dense reward): the right robot brings the green cube B into the red/white goal
region, the left robot stacks the blue cube A on top of it, and both let go. Each robot can reach only its own
cube. The stages, as ManiSkill's reward orders them:

- **left arm**: top-down grasp of A (fingers turned to A's faces), lift, wait clear of the table's middle until the
  right arm is back home, then carry A over B, lower it onto B's top face, release, lift away;
- **right arm**: top-down grasp of B, lift, carry to a point 2 cm inside the goal region on the robot's side,
  lower, release, lift, and return to its start joints. The region's centre is at the edge of the Panda's reach
  from the right base (0.85 m): a top-down hand reaches 0.80 m at that height, so the hand is tilted 0.3 rad away
  from the base while carrying and placing (measured: with the tilt every place point is reachable, without it
  the far third of the region is not). ManiSkill's reward suggests pushing B instead; pushing a cube of random
  yaw with the closed fingers drifts sideways (first versions, 40 seeds: 85-92 % along a fixed direction, 65 %
  steering toward the goal); the pick-and-place does not.

Control is closed loop, per step and per arm: the Cartesian error to the phase's target (at most 2 cm and
0.15 rad a step) is mapped to joint deltas by damped least squares on the arm's Jacobian (numerical, from
SAPIEN's Pinocchio model of the articulation) — no inverse kinematics jumps between solution branches, which a
full IK solve per step did (measured: branch flips dropped the cube). The actions are the harness's
``pd_joint_delta_pos`` for both arms, gripper positive closes. Every phase has a step budget, so a perturbed
episode (the suboptimal wrappers) moves on instead of waiting for ever; whether it fails is the simulator's call.
"""

from __future__ import annotations

import numpy as np

from harness.envs.maniskill_panda import ARM_DIM, DELTA_LIMIT, world_position
from harness.policies.base import Observation, Policy

TASK = "TwoRobotStackCube-v1"
CUBE_HALF = 0.02  # m, both cubes
MAX_STEP = 0.02  # m of tcp motion asked per step
MAX_ROT = 0.15  # rad of tcp rotation asked per step
DAMPING = 0.05  # damped least squares: lambda
TILT = 0.3  # rad: the right hand's tilt away from its base while carrying and placing (reach)
PLACE_INSET = 0.02  # m: B is placed this far inside the region's centre, towards the right robot
PHASE_BUDGET = 60  # steps any one phase may take before the expert moves on


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _axis_angle_quat(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]


def _quat_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _rotation_vector(m: np.ndarray) -> np.ndarray:
    """The rotation vector (axis * angle, |angle| <= pi) of a rotation matrix."""
    cos = np.clip((np.trace(m) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    v = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    if angle < 1e-9:
        return 0.5 * v
    if np.pi - angle < 1e-6:  # near a half turn the antisymmetric part vanishes: the axis is a column of m + I
        sym = m + np.eye(3)
        axis = sym[:, int(np.argmax(np.diag(sym)))]
        return axis / np.linalg.norm(axis) * angle
    return v * angle / (2.0 * np.sin(angle))


def _yaw(q) -> float:
    """Heading (rotation about world z) of a frame's x axis."""
    m = _quat_matrix(q)
    return float(np.arctan2(m[1, 0], m[0, 0]))


def top_down(yaw: float) -> np.ndarray:
    """The tcp orientation pointing straight down with heading ``yaw`` (wxyz)."""
    return _quat_mul(_axis_angle_quat([0, 0, 1], yaw), _axis_angle_quat([1, 0, 0], np.pi))


def grasp_yaw(cube_yaw: float, hand_yaw: float) -> float:
    """The cube's yaw modulo a quarter turn (its faces are every 90 degrees) closest to the hand's."""
    return cube_yaw + np.round((hand_yaw - cube_yaw) / (np.pi / 2)) * (np.pi / 2)


class ArmController:
    """Damped-least-squares Cartesian control of one Panda in joint-delta actions."""

    def __init__(self, agent) -> None:
        self.agent = agent
        articulation = agent.robot._objs[0]  # the CPU scene's single SAPIEN articulation
        self.model = articulation.create_pinocchio_model()
        names = [link.get_name() for link in articulation.get_links()]
        self.tcp_index = next(i for i, n in enumerate(names) if n.endswith("panda_hand_tcp"))
        base = agent.robot.pose
        self.base_p = base.p[0].cpu().numpy().astype(np.float64)
        self.base_r = _quat_matrix(base.q[0].cpu().numpy())
        self.home = self.qpos()

    def qpos(self) -> np.ndarray:
        return self.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)

    def _fk(self, q):
        """tcp position and rotation in the world frame."""
        self.model.compute_forward_kinematics(q)
        pose = self.model.get_link_pose(self.tcp_index)  # in the robot's base frame
        return self.base_p + self.base_r @ np.asarray(pose.p, np.float64), self.base_r @ _quat_matrix(pose.q)

    def tcp(self) -> np.ndarray:
        return self._fk(self.qpos())[0]

    def toward(self, target_p, target_q, gripper: float) -> tuple[np.ndarray, float]:
        """One action ``(8,)`` moving the tcp toward the pose; and the remaining position error (m)."""
        q = self.qpos()
        p, rot = self._fk(q)
        error = np.asarray(target_p, np.float64) - p
        distance = float(np.linalg.norm(error))
        dp = error if distance <= MAX_STEP else error / distance * MAX_STEP
        dr = _rotation_vector(_quat_matrix(target_q) @ rot.T)
        angle = float(np.linalg.norm(dr))
        if angle > MAX_ROT:
            dr = dr / angle * MAX_ROT
        jac = np.zeros((6, 7))
        eps = 1e-5
        for j in range(7):
            qj = q.copy()
            qj[j] += eps
            pj, rj = self._fk(qj)
            jac[:3, j] = (pj - p) / eps
            jac[3:, j] = _rotation_vector(rj @ rot.T) / eps
        dq = jac.T @ np.linalg.solve(jac @ jac.T + DAMPING ** 2 * np.eye(6), np.r_[dp, dr])
        action = np.empty(ARM_DIM, np.float32)
        action[:7] = np.clip(dq / DELTA_LIMIT, -1.0, 1.0)
        action[7] = gripper
        return action, distance

    def home_action(self, gripper: float) -> tuple[np.ndarray, float]:
        """One action toward the start joints (joint space: the way back from full reach is no straight line)."""
        q = self.qpos()
        action = np.empty(ARM_DIM, np.float32)
        action[:7] = np.clip((self.home[:7] - q[:7]) / DELTA_LIMIT, -1.0, 1.0)
        action[7] = gripper
        return action, float(np.abs(self.home[:7] - q[:7]).max())


class _Phases:
    """A phase index with a per-phase step counter and budget."""

    def __init__(self) -> None:
        self.index, self.steps = 0, 0

    def advance_if(self, done: bool, min_steps: int = 0) -> None:
        self.steps += 1
        if (done and self.steps > min_steps) or self.steps >= PHASE_BUDGET:
            self.index, self.steps = self.index + 1, 0


OPEN, CLOSE = -1.0, 1.0  # harness convention: positive closes
GRASP_PHASES = 3  # both arms start with: above the cube, down to its centre, close
RIGHT_HOME = 8  # the right arm's last phase (back to its start joints): the left arm waits for it


def _grasp(ph: _Phases, arm: ArmController, grip, cube: np.ndarray) -> np.ndarray:
    """The first ``GRASP_PHASES`` phases of either arm: a top-down grasp of ``cube`` at its centre."""
    if ph.index == 0:  # above the cube
        act, d = arm.toward(cube + [0, 0, 0.08], grip, OPEN); ph.advance_if(d < 0.01)
    elif ph.index == 1:  # down to its centre
        act, d = arm.toward(cube, grip, OPEN); ph.advance_if(d < 0.005)
    else:  # close
        act, _ = arm.toward(cube, grip, CLOSE); ph.advance_if(True, min_steps=8)
    return act


class ManiSkillBimanualStackExpert(Policy):
    name = "expert"

    def __init__(self, backend) -> None:
        self.backend = backend
        self._task = None

    def supports(self, spec) -> bool:
        return spec.name == TASK

    def reset(self, task: str, seed: int) -> None:
        self._task, self._seed = task, int(seed)
        self.left = None  # the arms are built on the first act, once the backend has reset the episode

    def _start(self) -> None:
        u = self.backend.unwrapped
        left, right = self.backend.agents()
        self.left, self.right = ArmController(left), ArmController(right)
        self.left_phase, self.right_phase = _Phases(), _Phases()
        q_left = left.tcp.pose.q[0].cpu().numpy()
        q_right = right.tcp.pose.q[0].cpu().numpy()
        cube_a, cube_b = u.cubeA.pose, u.cubeB.pose
        self.grip_left = top_down(grasp_yaw(_yaw(cube_a.q[0].cpu().numpy()), _yaw(q_left)))
        self.grip_right = top_down(grasp_yaw(_yaw(cube_b.q[0].cpu().numpy()), _yaw(q_right)))
        region = world_position(u.goal_region)
        to_base = self.right.base_p[:2] - region[:2]
        to_base /= np.linalg.norm(to_base)
        self.place = region[:2] + PLACE_INSET * to_base
        away = -to_base  # tilt the hand's pointing direction away from the base: axis = (away_y, -away_x, 0)
        self.carry_right = _quat_mul(_axis_angle_quat([away[1], -away[0], 0.0], TILT), self.grip_right)
        self.wait_left = np.r_[cube_a.p[0, 0].item(), self.left.base_p[1] + 0.55, 0.15]

    def _left(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        ph, arm, grip = self.left_phase, self.left, self.grip_left
        i = ph.index
        if i < GRASP_PHASES:  # grasp A
            act = _grasp(ph, arm, grip, a)
        elif i == 3:  # lift and wait clear of the middle until the right arm is on its way home
            act, d = arm.toward(self.wait_left, grip, CLOSE)
            ph.advance_if(d < 0.01 and self.right_phase.index >= RIGHT_HOME)
            if self.right_phase.index < RIGHT_HOME:
                ph.steps = 0  # waiting for the other arm is not this phase's own time
        elif i == 4:  # over B
            act, d = arm.toward(b + [0, 0, 0.10], grip, CLOSE); ph.advance_if(d < 0.01)
        elif i == 5:  # down onto B's top face
            act, d = arm.toward(b + [0, 0, 2 * CUBE_HALF + 0.002], grip, CLOSE); ph.advance_if(d < 0.004)
        elif i == 6:  # release
            act, _ = arm.toward(b + [0, 0, 2 * CUBE_HALF + 0.002], grip, OPEN); ph.advance_if(True, min_steps=10)
        else:  # lift away
            act, _ = arm.toward(b + [0, 0, 0.15], grip, OPEN)
        return act

    def _right(self, b: np.ndarray) -> np.ndarray:
        ph, arm, grip, carry = self.right_phase, self.right, self.grip_right, self.carry_right
        i = ph.index
        if i < GRASP_PHASES:  # grasp B
            act = _grasp(ph, arm, grip, b)
        elif i == 3:  # lift
            act, d = arm.toward(np.r_[b[:2], 0.08], grip, CLOSE); ph.advance_if(d < 0.01)
        elif i == 4:  # carry over the place point, tilting
            act, d = arm.toward(np.r_[self.place, 0.08], carry, CLOSE); ph.advance_if(d < 0.01)
        elif i == 5:  # lower (B's centre 1 cm above its resting height)
            act, d = arm.toward(np.r_[self.place, CUBE_HALF + 0.01], carry, CLOSE); ph.advance_if(d < 0.005)
        elif i == 6:  # release
            act, _ = arm.toward(np.r_[self.place, CUBE_HALF + 0.01], carry, OPEN); ph.advance_if(True, min_steps=8)
        elif i == 7:  # lift off
            act, d = arm.toward(np.r_[self.place, 0.09], carry, OPEN); ph.advance_if(d < 0.01)
        else:  # RIGHT_HOME: back to the start joints
            act, _ = arm.home_action(OPEN)
        return act

    def act(self, obs: Observation, instruction: str) -> np.ndarray:
        if self._task is None:
            raise RuntimeError("ManiSkillBimanualStackExpert: call reset(task, seed) first")
        if self.left is None:
            self._start()
        u = self.backend.unwrapped
        a, b = world_position(u.cubeA), world_position(u.cubeB)
        return np.concatenate([self._left(a, b), self._right(b)]).astype(np.float32)
