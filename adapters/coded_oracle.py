"""``CodedOracle``: the simulator's frames passed through a model's own image code, as a reference row.

The oracle executes the imagined actions, and each of its frames is encoded and decoded again by the code a
learned model predicts in (dworldeval's image tokenizer, the baselines' shared VAE). The row scores what that code
alone costs: the best any predictor over it can do, so each table shows how much of a model's error is its
representation's. Its progress is the simulator's.

With ``residual`` the same code is read as a change (``adapters/change_coding.py``): each imagined frame is the
row's own previous frame plus D(E(o_{t+Δ})) − D(E(o_t)) where the subclass's gate is open, and that previous frame
exactly elsewhere; in a one-chunk probe from real frames the previous frame is the real o_t.

Every imagined frame depends only on the oracle's frames, so the row is a function of the oracle's rollout: when
the oracle runs in the same suite the runner derives it from the oracle's rollouts (``derive``) instead of
simulating again. In a closed loop (policy evaluation) it is not: the policy acts on the coded frames, so the row
runs on its own, with exact dynamics and the simulator's success flag; its gap to the oracle is what the
representation alone costs the policy's actions (the observation shift), and its gap to the model is the
model's dynamics.
"""

from __future__ import annotations

import abc

import numpy as np

from adapters import change_coding
from adapters.oracle import OracleAdapter
from harness.suites.base import RolloutOutput
from harness.world_model import Capabilities, Prediction, RolloutStart, WorldModel

RESIDUAL = "residual"


class CodedOracle(WorldModel, abstract=True):
    """A reference row: the oracle's frames through a code. A subclass says how the next imagined frame follows
    from the row's state and the next true frame (``initial`` / ``after``)."""

    derived_from = OracleAdapter.name
    code_name: str  # what the frames pass through, for the displayed name

    def __init__(self, resolution: int, residual: bool = False) -> None:
        self.resolution, self.residual = int(resolution), residual
        self.variant = RESIDUAL if residual else None
        self.oracle = OracleAdapter()
        self._s = None

    @abc.abstractmethod
    def initial(self, frames: np.ndarray) -> dict:
        """The state of sessions that start from the real uint8 frames (b, H, W, 3) of one view."""

    @abc.abstractmethod
    def after(self, state: dict, frames: np.ndarray) -> np.ndarray:
        """The imagined frames uint8 (b, H, W, 3) for the next true ``frames``; advances ``state``."""

    # ---- the row ---------------------------------------------------------------------------------------
    @property
    def display_name(self) -> str:
        how = ", decoded as changes" if self.residual else ""
        return f"{self.name} ({self.code_name}{how})"

    def capabilities(self) -> Capabilities:
        # success: the simulator's flag, as the oracle's; in a closed loop only what the policy sees differs
        return Capabilities(views=None, progress=True, memory=True, language=True, privileged=True, success=True,
                            verdict_is_simulated=True,
                            resolutions=(self.resolution,))

    def start(self, batch: RolloutStart) -> None:
        self.oracle.start(batch)
        self._s = {v: self.initial(f) for v, f in batch.frames.items()}

    def step(self, actions: np.ndarray) -> Prediction:
        pred = self.oracle.step(actions)
        frames = {v: self.after(self._s[v], f) for v, f in pred.frames.items()}
        return Prediction(session_ids=pred.session_ids, frames=frames, progress=pred.progress, success=pred.success)

    def derive(self, outputs: list[RolloutOutput]) -> list[RolloutOutput]:
        """The oracle's rollouts with every imagined frame (not the real o_0 at index 0) as sessions would have
        returned them; the simulator's progress unchanged. Rollouts of one length run as one batch."""
        frames: list[dict] = [{} for _ in outputs]
        by_length: dict[int, list[int]] = {}
        for i, o in enumerate(outputs):
            by_length.setdefault(len(next(iter(o.frames.values()))), []).append(i)
        for group in by_length.values():
            for v in outputs[group[0]].frames:
                true = np.stack([outputs[i].frames[v] for i in group])  # (g, K+1, H, W, 3)
                state = self.initial(true[:, 0])
                seq = [true[:, 0]] + [self.after(state, true[:, k]) for k in range(1, true.shape[1])]
                for j, i in enumerate(group):
                    frames[i][v] = np.stack([f[j] for f in seq])
        return [RolloutOutput(frames=f, progress=None if o.progress is None else o.progress.copy())
                for f, o in zip(frames, outputs)]

    def end(self) -> None:
        self.oracle.end()
        self._s = None

    def close(self) -> None:
        self.oracle.close()


class FrameCodedOracle(CodedOracle, abstract=True):
    """Each frame coded on its own (``code`` / ``decode``); with ``residual`` the decoded change between two
    frames' codes is written onto the row's previous frame where ``gate`` is open."""

    @abc.abstractmethod
    def code(self, frames: np.ndarray):
        """The code of uint8 frames (b, H, W, 3), in whatever form ``gate`` compares."""

    @abc.abstractmethod
    def decode(self, code) -> np.ndarray:
        """uint8 (b, H, W, 3) frames of a ``code``."""

    @abc.abstractmethod
    def gate(self, code_before, decoded_before: np.ndarray, code_after, decoded_after: np.ndarray) -> np.ndarray:
        """bool (b, H, W): where the change from one code to the next is written onto the previous frame."""

    def initial(self, frames: np.ndarray) -> dict:
        if not self.residual:
            return {}
        code = self.code(frames)
        return {"frame": frames.copy(), "code": code, "decoded": self.decode(code)}

    def after(self, state: dict, frames: np.ndarray) -> np.ndarray:
        code = self.code(frames)
        decoded = self.decode(code)
        if not self.residual:
            return decoded
        gate = self.gate(state["code"], state["decoded"], code, decoded)
        out = change_coding.composite(state["frame"], change_coding.decoded_change(decoded, state["decoded"]), gate)
        state.update(frame=out, code=code, decoded=decoded)
        return out
