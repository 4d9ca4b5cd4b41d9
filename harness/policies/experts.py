"""Scripted experts that Meta-World ships (``metaworld.policies``): privileged-state controllers."""

from __future__ import annotations

import warnings

import numpy as np

from harness.errors import did_you_mean
from harness.policies.base import Observation, Policy


class MetaWorldExpert(Policy):
    """``metaworld.policies.ENV_POLICY_MAP[task]``; actions clipped to the action space ([-1, 1]^4).

    The clip is what the simulator applies anyway; storing clipped actions keeps datasets inside the bounds
    that world models and action tokenizers are told about.
    """

    name = "expert"

    def __init__(self) -> None:
        self._policy = None

    def reset(self, task: str, seed: int) -> None:
        from metaworld.policies import ENV_POLICY_MAP

        if task not in ENV_POLICY_MAP:
            raise did_you_mean(task, ENV_POLICY_MAP, "metaworld expert task")
        self._policy = ENV_POLICY_MAP[task]()

    def act(self, obs: Observation, instruction: str) -> np.ndarray:
        if self._policy is None:
            raise RuntimeError("MetaWorldExpert: call reset(task, seed) first")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "Constant(s) may be too high": the clip below handles it
            action = self._policy.get_action(obs.state)
        return np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
