"""``tokenized-oracle`` and ``tokenized-oracle[residual]``: the simulator's frames through dWorldEval's own image
tokenizer (``adapters/coded_oracle.py``).

They come with every dworldeval row (``WorldModel.reference_models``). ``tokenized-oracle`` decodes each frame's
codes: the best any transformer over these tokens can do (up to the choice among codes), so the share of
dworldeval's error that is the transformer's is visible in every table. ``tokenized-oracle[residual]`` reads the
same codes as a change: D(c_{t+Δ}) − D(c_t) written onto the previous frame inside the cells whose code changed
(dilated by one cell), the previous frame copied exactly elsewhere — the ceiling of a transformer over these
tokens whose frames are decoded as changes. A dworldeval trained on change tokens brings
``tokenized-oracle[change]`` instead: its change tokenizer's ceiling.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from adapters import change_coding
from adapters.coded_oracle import CodedOracle, FrameCodedOracle

if TYPE_CHECKING:
    from adapters.dworldeval.model import DWorldEvalModel

CHANGE = "change"  # the variant of the row through the change tokenizer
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


class ChangeTokenizedOracleAdapter(CodedOracle):
    """``tokenized-oracle[change]``: the simulator's frames through dworldeval's change tokenizer
    (``change_tokenizer.py``), each coded against the row's own previous frame, as a rollout of a transformer
    that predicted exactly these change tokens would be (in a one-chunk probe from real frames, against o_t)."""

    name = "tokenized-oracle"
    code_name = "dworldeval's change tokenizer"

    def __init__(self, change_tokenizer, resolution: int) -> None:
        super().__init__(resolution)
        self.tokenizer = change_tokenizer
        self.variant = CHANGE

    @property
    def display_name(self) -> str:
        return f"{self.name} ({self.code_name})"

    def initial(self, frames: np.ndarray) -> dict:
        return {"frame": frames.copy()}

    def after(self, state: dict, frames: np.ndarray) -> np.ndarray:
        tok, reference = self.tokenizer, state["frame"]
        out = tok.decode(tok.encode(frames, reference), reference)
        state["frame"] = out
        return out
