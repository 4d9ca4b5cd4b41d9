"""Success judges: who says whether an imagined rollout succeeded (``docs/protocols.md#success-judge``).

A world model with a progress output judges itself: its rollout succeeds when the progress it predicts after the
final chunk is 1.0 (paper Sec. 4.2.3; ``harness.suites.scoring.base_record``), and tables name that judge
``PROGRESS_TOKEN_JUDGE``. A model that predicts frames only needs an external judge, a ``SuccessJudge``: it reads
the final imagined frame of the views it names, with the instruction, and gives a probability of success.

The built-in judge is ``harness.judges.classifier.FrameSuccessClassifier``, a small CNN trained by the harness on
the dataset's own frames and the simulator's success flag. Another judge (a VLM, say) subclasses ``SuccessJudge``
and implements ``predict``; inputs are validated before ``predict`` sees them and its output after.

This module imports numpy only: the runner asks for a judge by name without loading torch.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import numpy as np

from harness.errors import HarnessError

#: what the tables and records say for a model whose imagined success is its own progress token (the one name
#: the runner writes and the reports show)
PROGRESS_TOKEN_JUDGE = "progress token"
#: a rollout is judged successful when the judge's probability is at least this
SUCCESS_THRESHOLD = 0.5


class JudgeError(HarnessError):
    """Bad input to a success judge (frames, instructions), or a judge whose output breaks its contract."""


def check_judge_inputs(frames, instructions, views: tuple[str, ...], where: str) -> int:
    """The batch size B of valid judge inputs, else a ``JudgeError`` naming what is wrong and what was expected.

    ``frames``: view -> uint8 ``(B, H, W, 3)``, holding at least ``views``, every view of the same B;
    ``instructions``: B strings.
    """
    if not isinstance(frames, dict):
        raise JudgeError(f"{where}: frames must be a dict of view -> uint8 array (B, H, W, 3), got "
                         f"{type(frames).__name__}")
    missing = [v for v in views if v not in frames]
    if missing:
        raise JudgeError(f"{where}: frames have no {', '.join(map(repr, missing))} view (the judge reads "
                         f"{', '.join(views)}); got views {', '.join(map(repr, frames)) or 'none'}")
    if isinstance(instructions, str) or not isinstance(instructions, (list, tuple)):
        raise JudgeError(f"{where}: instructions must be a list of strings, one per frame, got "
                         f"{type(instructions).__name__}")
    batch = None
    for v in views:
        x = frames[v]
        if not isinstance(x, np.ndarray):
            raise JudgeError(f"{where}: frames[{v!r}] must be a numpy array, got {type(x).__name__}")
        if x.dtype != np.uint8:
            raise JudgeError(f"{where}: frames[{v!r}] has dtype {x.dtype}, expected uint8 RGB in 0..255")
        if x.ndim != 4 or x.shape[-1] != 3:
            raise JudgeError(f"{where}: frames[{v!r}] has shape {x.shape}, expected (B, H, W, 3)")
        if batch is not None and x.shape[0] != batch:
            raise JudgeError(f"{where}: frames[{v!r}] holds {x.shape[0]} frames, the other views {batch}")
        batch = x.shape[0]
    if batch is None:
        raise JudgeError(f"{where}: the judge names no view to read")
    if len(instructions) != batch:
        raise JudgeError(f"{where}: {len(instructions)} instructions for {batch} frames; expected one per frame")
    bad = [i for i, s in enumerate(instructions) if not isinstance(s, str)]
    if bad:
        raise JudgeError(f"{where}: instruction {bad[0]} is {type(instructions[bad[0]]).__name__}, expected a string")
    return int(batch)


class SuccessJudge(abc.ABC):
    """Decides imagined success from frames and instructions.

    Subclasses set ``name`` (shown in tables and records, e.g. ``"classifier (corner)"``) and ``views`` (the
    views it reads), and implement ``predict``. Callers use ``success_probability`` and ``judge_success``.
    """

    #: shown beside every imagined-success number this judge produced
    name: str = ""
    #: the views it reads from ``frames`` (others are ignored)
    views: tuple[str, ...] = ()
    #: the kind of judge, recorded in a run's fingerprint with ``identity``
    kind: ClassVar[str] = ""

    @abc.abstractmethod
    def predict(self, frames: dict[str, np.ndarray], instructions: list[str]) -> np.ndarray:
        """Probabilities of success, float ``(B,)`` in [0, 1]; the inputs are already checked."""

    def success_probability(self, frames: dict[str, np.ndarray], instructions: list[str]) -> np.ndarray:
        """float64 ``(B,)`` in [0, 1]: the probability that each frame shows its instruction accomplished.

        ``frames``: view -> uint8 ``(B, H, W, 3)`` (at least ``views``); ``instructions``: B strings.
        """
        where = f"success judge {self.name or type(self).__name__}"
        batch = check_judge_inputs(frames, instructions, tuple(self.views), where)
        p = np.asarray(self.predict(frames, list(instructions)))
        if p.shape != (batch,):
            raise JudgeError(f"{where}: predict returned shape {p.shape}, expected ({batch},)")
        if not np.issubdtype(p.dtype, np.floating):
            raise JudgeError(f"{where}: predict returned dtype {p.dtype}, expected float probabilities")
        if not np.all(np.isfinite(p)) or p.min(initial=0.0) < 0.0 or p.max(initial=0.0) > 1.0:
            raise JudgeError(f"{where}: predict returned values outside [0, 1] (or NaN): "
                             f"{p.min(initial=np.nan):.3g}..{p.max(initial=np.nan):.3g}")
        return p.astype(np.float64)

    def judge_success(self, frames: dict[str, np.ndarray], instructions: list[str]) -> np.ndarray:
        """bool ``(B,)``: success probability at least ``SUCCESS_THRESHOLD``."""
        return self.success_probability(frames, instructions) >= SUCCESS_THRESHOLD

    def identity(self) -> dict:
        """What makes this judge's verdicts what they are (a run's fingerprint records it, so that one run never
        mixes two judges): its kind and name by default; a trained judge adds its weights' digest."""
        return {"kind": self.kind or type(self).__name__, "name": self.name}
