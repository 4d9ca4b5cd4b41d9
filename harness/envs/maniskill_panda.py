"""The ManiSkill Panda's action layout and poses, shared by the backend (``maniskill_backend``) and its scripted
experts (``harness.policies.maniskill_expert``, ``maniskill_bimanual_expert``).

A module of its own, importing neither SAPIEN nor the backend, so that the backend (which builds its expert) and
the experts (which read these) do not import each other.
"""

from __future__ import annotations

import numpy as np

ARM_DIM = 8  # one robot's action: 7 joint deltas + gripper
DELTA_LIMIT = 0.1  # rad per step at action 1 (ManiSkill's Panda pd_joint_delta_pos config)


def world_position(entity) -> np.ndarray:
    """World position (metres, float64) of a ManiSkill actor or link of the single (CPU) scene."""
    return entity.pose.p[0].cpu().numpy().astype(np.float64)
