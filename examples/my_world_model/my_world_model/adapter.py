"""A complete minimal world-model adapter: a constant-velocity pixel model.

It predicts each next frame by continuing the last observed pixel change, ``ô_{t+Δ} = ô_t + (ô_t − ô_{t−Δ})``,
with no change after the first frame (it has seen only o_0), so in practice it behaves like copy-last. Replace
the body of ``step`` with your model's inference; keep the shapes.
"""

from __future__ import annotations

import numpy as np

from harness.world_model import Capabilities, Prediction, RolloutStart, WorldModel


class MyWorldModelAdapter(WorldModel):
    name = "my-world-model"  # must equal the entry-point name

    def capabilities(self) -> Capabilities:
        # views=None: any view the dataset has; set e.g. ("corner",) if your model predicts only some.
        return Capabilities(views=None, progress=True, chunk_lengths=(1, 16))

    def start(self, batch: RolloutStart) -> None:
        self.ids = list(batch.session_ids)  # the batch order every Prediction must echo
        self.last = {v: x.astype(np.int16) for v, x in batch.frames.items()}  # uint8 (B, H, W, 3) per view
        self.prev = {v: x.copy() for v, x in self.last.items()}

    def step(self, actions: np.ndarray) -> Prediction:
        # actions: float32 (B, Δ, A), one chunk per session, in start() order
        frames = {}
        for v in self.last:
            nxt = np.clip(2 * self.last[v] - self.prev[v], 0, 255)
            self.prev[v], self.last[v] = self.last[v], nxt
            frames[v] = nxt.astype(np.uint8)  # uint8 (B, H, W, 3)
        progress = np.zeros(len(self.ids))  # float (B,) in [0, 1]: this model never predicts success
        return Prediction(session_ids=self.ids, frames=frames, progress=progress)
