"""Suboptimal variants of a base policy, for failure episodes (paper Sec. 4.1: failure-augmented data).

Each wrapper is seeded from the episode seed and its own name, so an episode is a function of
``(task, seed, policy name)``. Whether an episode fails is decided by the simulator, never by the wrapper.

Action convention shared by the platforms (Meta-World ``[dx, dy, dz, g]``, LIBERO ``[dx, dy, dz, ax, ay, az, g]``,
ManiSkill ``[7 joint deltas, g]`` per arm): the dimensions ``env.gripper_dims(A)`` are gripper commands, positive
closes (the last one on a single arm; one per arm on ManiSkill's bimanual task); the others are motion deltas.
The bounds are the episode's task's (``env.action_bounds(task)``), read at reset.
"""

from __future__ import annotations

import zlib

import numpy as np

from harness.policies.base import Observation, Policy


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode())])


class _Wrapper(Policy):
    def __init__(self, base: Policy, env) -> None:
        self.base, self.env = base, env
        self.rng = np.random.default_rng(0)

    def supports(self, spec) -> bool:
        return self.base.supports(spec)

    def reset(self, task: str, seed: int) -> None:
        self.base.reset(task, seed)
        low, high = self.env.action_bounds(task)
        self.low, self.high = np.asarray(low, np.float32), np.asarray(high, np.float32)
        self.grippers = list(self.env.gripper_dims(len(self.low)))
        self.rng = _rng(seed, self.name)
        self.t = 0

    def act(self, obs: Observation, instruction: str) -> np.ndarray:
        action = np.asarray(self.base.act(obs, instruction), dtype=np.float32)
        out = np.clip(self.perturb(action), self.low, self.high).astype(np.float32)
        self.t += 1
        return out

    def perturb(self, action: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class GaussianNoise(_Wrapper):
    """``a + N(0, σ² I)`` on every dimension, clipped to the bounds."""

    def __init__(self, base: Policy, env, sigma: float) -> None:
        super().__init__(base, env)
        self.sigma = float(sigma)
        self.name = f"noise-{self.sigma:g}"

    def perturb(self, action):
        return action + self.rng.normal(0.0, self.sigma, size=action.shape)


class RandomActions(_Wrapper):
    """With probability ``p`` per step, a uniform random action instead of the base policy's."""

    def __init__(self, base: Policy, env, p: float) -> None:
        super().__init__(base, env)
        self.p = float(p)
        self.name = f"random-{self.p:g}"

    def perturb(self, action):
        if self.rng.random() < self.p:
            return self.rng.uniform(self.low, self.high).astype(np.float32)
        return action


class Stall(_Wrapper):
    """Follows the base policy, then stops moving (zero motion, grippers held) from a random step on.

    The onset is drawn uniformly in ``[onset_low, onset_high)`` steps: early enough to fall before the v3
    experts finish (40-90 steps on most tasks), so most stalls are real failures.
    """

    name = "stall"

    def __init__(self, base: Policy, env, onset_low: int = 10, onset_high: int = 45) -> None:
        super().__init__(base, env)
        self.onset_range = (int(onset_low), int(onset_high))

    def reset(self, task, seed):
        super().reset(task, seed)
        self.onset = int(self.rng.integers(*self.onset_range))
        self.held = None

    def perturb(self, action):
        if self.t < self.onset:
            self.held = action
            return action
        out = np.zeros_like(action)  # no motion ...
        g = self.grippers  # ... and the grippers as they were
        out[g] = self.held[g] if self.held is not None else action[g]
        return out


class EarlyRelease(_Wrapper):
    """Follows the base policy but opens each gripper for good a few steps after it first closes.

    The delay is drawn in ``[delay_low, delay_high)`` steps after a gripper's first closing command, i.e. while
    its object is being lifted or carried (one delay for every gripper of a multi-arm task). On tasks without a
    grasp the episode is the expert's (the simulator then judges it a success, as it should).
    """

    name = "early-release"

    def __init__(self, base: Policy, env, delay_low: int = 3, delay_high: int = 20) -> None:
        super().__init__(base, env)
        self.delay_range = (int(delay_low), int(delay_high))

    def reset(self, task, seed):
        super().reset(task, seed)
        self.delay = int(self.rng.integers(*self.delay_range))
        self.closed_at = {g: None for g in self.grippers}

    def perturb(self, action):
        action = action.copy()
        for g, at in self.closed_at.items():
            if at is None and action[g] > 0:
                self.closed_at[g] = at = self.t
            if at is not None and self.t >= at + self.delay:
                action[g] = self.low[g]
        return action
