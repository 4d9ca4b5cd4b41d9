"""``tokenized-oracle``: the simulator's frames passed through dWorldEval's own image tokenizer.

A reference row that comes with every dworldeval row (``WorldModel.reference_models``): the oracle executes
the same actions, and each of its frames is encoded to codebook ids and decoded again by the image tokenizer
of the checkpoint being scored. What it scores is the error the tokenizer alone causes — the best any
transformer over these tokens can do (up to the choice among codes) — so the share of dworldeval's error that
is the transformer's is visible in every table. Its progress is the simulator's.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from adapters.oracle import OracleAdapter
from harness.world_model import Capabilities, Prediction, RolloutStart, WorldModel

if TYPE_CHECKING:
    from adapters.dworldeval.model import DWorldEvalModel


class TokenizedOracleAdapter(WorldModel):
    name = "tokenized-oracle"

    def __init__(self, model: "DWorldEvalModel") -> None:
        self.model = model
        self.oracle = OracleAdapter()

    @property
    def display_name(self) -> str:
        return "tokenized-oracle (dworldeval's image tokenizer)"

    def capabilities(self) -> Capabilities:
        return Capabilities(views=None, progress=True, memory=True, language=True, privileged=True,
                            resolutions=(self.model.resolution,))

    def start(self, batch: RolloutStart) -> None:
        self.oracle.start(batch)

    def step(self, actions: np.ndarray) -> Prediction:
        pred = self.oracle.step(actions)
        m = self.model
        frames = {v: m.decode_frames(m.encode_frames(f), m.resolution) for v, f in pred.frames.items()}
        return Prediction(session_ids=pred.session_ids, frames=frames, progress=pred.progress)

    def end(self) -> None:
        self.oracle.end()

    def close(self) -> None:
        self.oracle.close()
