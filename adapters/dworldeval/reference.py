"""``tokenized-oracle`` and ``tokenized-oracle[residual]``: the simulator's frames through dWorldEval's own image
tokenizer (``adapters/coded_oracle.py``).

They come with every dworldeval row (``WorldModel.reference_models``). ``tokenized-oracle`` decodes each frame's
codes: the best any transformer over these tokens can do (up to the choice among codes), so the share of
dworldeval's error that is the transformer's is visible in every table. ``tokenized-oracle[residual]`` reads the
same codes as a change: D(c_{t+Δ}) − D(c_t) written onto the previous frame inside the cells whose code changed
(dilated by one cell), the previous frame copied exactly elsewhere — the ceiling of a transformer over these
tokens whose frames are decoded as changes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from adapters import change_coding
from adapters.coded_oracle import FrameCodedOracle

if TYPE_CHECKING:
    from adapters.dworldeval.model import DWorldEvalModel

GATE_MARGIN_CELLS = 1  # the gate opens one cell around every changed code: a moving edge may cross a cell border


class TokenizedOracleAdapter(FrameCodedOracle):
    name = "tokenized-oracle"
    code_name = "dworldeval's image tokenizer"

    def __init__(self, model: "DWorldEvalModel", residual: bool = False) -> None:
        super().__init__(model.resolution, residual)
        self.model = model

    def code(self, frames: np.ndarray) -> np.ndarray:
        """int64 (b, h, w) codebook ids."""
        m = self.model
        return m.encode_frames(frames).reshape(len(frames), *m.image.tokens_shape(m.resolution))

    def decode(self, code: np.ndarray) -> np.ndarray:
        return self.model.decode_frames(code.reshape(len(code), -1), self.model.resolution)

    def gate(self, code_before, decoded_before, code_after, decoded_after) -> np.ndarray:
        return change_coding.code_gate(code_before, code_after, self.model.image.downsample, GATE_MARGIN_CELLS)
