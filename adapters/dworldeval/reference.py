"""``tokenized-oracle``: the simulator's frames passed through dWorldEval's own image tokenizer.

A reference row that comes with every dworldeval row (``WorldModel.reference_models``): the oracle executes
the same actions, and each of its frames is encoded to codebook ids and decoded again by the image tokenizer
of the checkpoint being scored. What it scores is the error the tokenizer alone causes — the best any
transformer over these tokens can do (up to the choice among codes) — so the share of dworldeval's error that
is the transformer's is visible in every table. Its progress is the simulator's.

Each frame is tokenized on its own, so the row is a function of the oracle's rollout: when the oracle runs in the
same suite, the runner derives this row from the oracle's rollouts (``derive``) instead of simulating again.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from adapters.oracle import OracleAdapter
from harness.suites.base import RolloutOutput
from harness.world_model import Capabilities, Prediction, RolloutStart, WorldModel

if TYPE_CHECKING:
    from adapters.dworldeval.model import DWorldEvalModel


class TokenizedOracleAdapter(WorldModel):
    name = "tokenized-oracle"
    derived_from = OracleAdapter.name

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

    def _tokenized(self, frames: np.ndarray) -> np.ndarray:
        m = self.model
        return m.decode_frames(m.encode_frames(frames), m.resolution)

    def step(self, actions: np.ndarray) -> Prediction:
        pred = self.oracle.step(actions)
        frames = {v: self._tokenized(f) for v, f in pred.frames.items()}
        return Prediction(session_ids=pred.session_ids, frames=frames, progress=pred.progress)

    def derive(self, outputs: list[RolloutOutput]) -> list[RolloutOutput]:
        """The oracle's rollouts with every imagined frame (not the real o_0 at index 0) through the tokenizer,
        as ``step`` would have returned them; the simulator's progress unchanged."""
        out = []
        for o in outputs:
            frames = {v: np.concatenate([f[:1], self._tokenized(f[1:])]) if len(f) > 1 else f.copy()
                      for v, f in o.frames.items()}
            out.append(RolloutOutput(frames=frames, progress=None if o.progress is None else o.progress.copy()))
        return out

    def end(self) -> None:
        self.oracle.end()

    def close(self) -> None:
        self.oracle.close()
