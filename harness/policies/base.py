"""The policy interface: observation dict + instruction -> action ``(A,)`` or action chunk ``(Δ, A)``.

Data generation uses the scripted experts and their suboptimal variants; later issues plug learned,
image-based policies into the same interface for closed-loop evaluation in a world model.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Observation:
    """What a policy sees at step ``t``.

    ``state``: float64 ``(S,)`` proprio + object state (privileged; scripted experts read it).
    ``images``: ``{view: uint8 (H, W, 3)}`` — empty when the caller renders nothing for the policy.
    """

    state: np.ndarray
    images: dict[str, np.ndarray] = field(default_factory=dict)
    step: int = 0


class Policy(abc.ABC):
    """A robot policy. ``act`` returns one action ``(A,)`` or a chunk ``(Δ, A)`` that is executed in full."""

    #: the id written into episode records (e.g. ``"expert"``, ``"noise-0.5"``)
    name: str = ""

    def supports(self, spec) -> bool:
        """Whether this policy can act on the task ``spec`` (a ``TaskSpec``); data generation checks it first."""
        return True

    def reset(self, task: str, seed: int) -> None:
        """Start a new episode; stochastic policies reseed here so an episode is a function of its seed."""

    @abc.abstractmethod
    def act(self, obs: Observation, instruction: str) -> np.ndarray:
        """The next action ``(A,)`` or action chunk ``(Δ, A)``, float32."""
