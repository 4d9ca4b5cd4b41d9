"""The ``copy-last`` reference adapter: no dynamics at all.

Every step returns the last frame it has, which in an imagined rollout is always o_0 (its own previous
prediction). It ignores actions, so the action-shuffle suite must show no degradation for it (App. B), and
its ΔLPIPS is that of a model that predicts no motion: ``norm(0) = 0`` against every real change (Sec. 4.2.1).
"""

from __future__ import annotations

import numpy as np

from harness.world_model import Capabilities, Prediction, RolloutStart, WorldModel


class CopyLastAdapter(WorldModel):
    name = "copy-last"

    def __init__(self) -> None:
        self._frames: dict[str, np.ndarray] = {}
        self._ids: list[str] = []

    def capabilities(self) -> Capabilities:
        return Capabilities(views=None, progress=False, memory=False, language=False)

    def start(self, batch: RolloutStart) -> None:
        self._ids = list(batch.session_ids)
        self._frames = {v: np.array(x, dtype=np.uint8, copy=True) for v, x in batch.frames.items()}

    def step(self, actions: np.ndarray) -> Prediction:
        return Prediction(session_ids=list(self._ids), frames={v: x.copy() for v, x in self._frames.items()})

    def end(self) -> None:
        self._frames, self._ids = {}, []
