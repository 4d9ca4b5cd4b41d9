"""What a suite is: which imagined rollouts to run, how to score each one, how to aggregate the scores.

The runner (``harness.runner``) owns everything else — batching, adapters, validation, resumption, files — so
a suite is three pure-ish methods over plain records:

    requests(ctx)                  -> [RolloutRequest]   which rollouts (episode, action chunks, condition)
    score(ctx, requests, outputs)  -> [record dict]      per-rollout metric values (one JSON line each)
    aggregate(ctx, records, has_imagined_success) -> {key: MetricValue}   the results.json entries, bootstrap CI
                                                                          and n on each

Every rollout starts from the real frames of its episode at ``RolloutRequest.start`` (o_0 unless a suite says
otherwise; all views) and is open-loop on the request's chunks; ``RolloutOutput.frames[v][k]`` is
ô_{start+kΔ} with ``frames[v][0]`` the real start frame (``docs/protocols.md``).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from harness.config import EvalConfig
from harness.data.reader import DatasetReader, Episode, EpisodeRef
from harness.results import MetricValue
from harness.suites.strips import pick_strips


@dataclass
class RolloutRequest:
    """One imagined rollout. ``chunks``: float32 ``(K, Δ, A)``; ``labels`` go into its record verbatim.

    ``start``: the frame index the session starts from (the real frames o_start of every view; 0 for the
    whole-episode suites). ``group``: requests of one group are imagined in the same batch, so that ``score``
    can compare their outputs with each other (the sensitivity suite's own-vs-other response).
    """

    key: str  # unique within the suite, e.g. "aligned/reach-v3-0003"
    ref: EpisodeRef
    chunks: np.ndarray
    labels: dict[str, Any] = field(default_factory=dict)
    start: int = 0
    group: str | None = None

    @property
    def n_chunks(self) -> int:
        return int(self.chunks.shape[0])


@dataclass
class RolloutOutput:
    """What a model imagined for one request: ``frames[v]`` uint8 ``(K+1, H, W, 3)`` (index 0 is the real o_0),
    ``progress`` float ``(K,)`` after each chunk, or None for a model without a progress output."""

    frames: dict[str, np.ndarray]
    progress: np.ndarray | None


@dataclass
class SuiteContext:
    """Everything a suite may read."""

    reader: DatasetReader
    eval: EvalConfig
    env: str
    third_person_view: str
    views: tuple[str, ...]  # the views this suite scores (a subset of the dataset's)
    lpips: Any  # metrics.LpipsNet
    run_dir: Path
    show_progress: bool = True


def ground_truth_chunks(ep: Episode, chunk: int) -> np.ndarray:
    """The episode's actions as ``K = T // Δ`` full chunks, float32 ``(K, Δ, A)`` (a trailing partial chunk is
    dropped: a world model always receives whole chunks)."""
    K = ep.ref.length // chunk
    return ep.actions[:K * chunk].reshape(K, chunk, -1).astype(np.float32)


def ground_truth_frames(ep: Episode, view: str, n_chunks: int, chunk: int) -> np.ndarray:
    """Real frames at the chunk boundaries ``o_0, o_Δ, …, o_KΔ``: uint8 ``(K+1, H, W, 3)``."""
    return ep.frames[view][: n_chunks * chunk + 1: chunk]


def capped(refs: list[EpisodeRef], cap: int) -> list[EpisodeRef]:
    """The first ``cap`` episodes by id (all when ``cap`` is 0): a fixed, reproducible subset."""
    refs = sorted(refs, key=lambda r: r.episode_id)
    return refs if cap == 0 else refs[:cap]


class Suite(abc.ABC):
    """One protocol. ``name`` is the registry key and the ``--suite`` value; ``report_tables`` names the
    function that turns its results.json into report tables. A third-party suite registers through the
    entry-point group ``harness.suites`` (``examples/my_suite/``) and needs nothing else in the harness."""

    name: ClassVar[str] = ""
    #: the paper tables this suite regenerates (``harness suites`` lists them)
    paper_tables: ClassVar[tuple[str, ...]] = ()
    #: ``"module:function"``: its report tables, a function ``RunResult -> list[reports.table.Table]`` with the
    #: main table first (imported only when a report is built, so listing suites imports no report code)
    report_tables: ClassVar[str] = ""
    #: ``"module:function"``: its tables over several platforms' runs, ``list[RunResult] -> list[Table]``; a
    #: suite that has one (Table 4) runs over every platform present when no ``--env`` is given
    platform_tables: ClassVar[str] = ""
    #: ``("module:function", caption)`` pairs: report figures, ``(RunResult, out_dir) -> Path | None`` each
    report_figures: ClassVar[tuple[tuple[str, str], ...]] = ()
    #: the adapter must predict progress (only for metrics that need it; see ``optional_progress``)
    need_progress: ClassVar[bool] = False
    #: whether models with a no-memory variant also run it (Table 2's ablation rows)
    runs_no_memory_variant: ClassVar[bool] = False
    #: whether its rollout strips show a simulator's rollout beside the model's (none on recorded data)
    strips_need_simulator: ClassVar[bool] = False
    #: whether it scores imagined success for every model: then the runner has the success judge
    #: (``harness.judges``) decide it for models without a progress output, on their final imagined frame of the
    #: third-person view, and sets ``imagined_success``, ``success_probability`` and ``success_judge`` on their
    #: records after ``score`` (training the judge first when it has no checkpoint). Other suites never need one.
    uses_imagined_success: ClassVar[bool] = False
    #: with ``uses_imagined_success``: the judge decides for every model, those with a progress output too (a suite
    #: that measures the judge itself)
    judges_every_model: ClassVar[bool] = False
    #: it reads the train split too (the runner then generates every split, not only the test split)
    reads_train_split: ClassVar[bool] = False

    def __init_subclass__(cls, abstract: bool = False, **kwargs):
        # as WorldModel: a suite that forgot its registry key or its tables is refused where it is defined
        # (``class Base(Suite, abstract=True)`` declares an intermediate base)
        super().__init_subclass__(**kwargs)
        if abstract:
            return
        where = f"{cls.__module__}.{cls.__qualname__}"
        if not isinstance(cls.name, str) or not cls.name:
            raise TypeError(f"{where}: a Suite must set the class attribute `name` (its registry key, e.g. "
                            "name = 'my-suite')")
        for attr in ("report_tables", "platform_tables"):  # the first is required, the second optional ("")
            target = getattr(cls, attr)
            named = isinstance(target, str) and ":" in target
            if not (named or attr == "platform_tables" and target == ""):
                raise TypeError(f"{where}: `{attr}` must name a function as 'module:function' (e.g. "
                                f"'my_package.tables:my_tables'), got {target!r}")

    def views(self, dataset_views: tuple[str, ...], third_person: str) -> tuple[str, ...]:
        """The views the suite scores; the default is the shared third-person view only (Table 1)."""
        return (third_person,)

    def prepare(self, ctx: SuiteContext, requests: list[RolloutRequest]) -> None:
        """Compute and cache any ground truth the dataset does not hold (e.g. physical round trips)."""

    @abc.abstractmethod
    def requests(self, ctx: SuiteContext) -> list[RolloutRequest]:
        """The rollouts to imagine, in a fixed order."""

    @abc.abstractmethod
    def score(self, ctx: SuiteContext, requests: list[RolloutRequest], outputs: list[RolloutOutput],
              episodes: dict[str, Episode]) -> list[dict]:
        """One JSON-serialisable record of per-rollout values per request (same order)."""

    @abc.abstractmethod
    def aggregate(self, ctx: SuiteContext, records: list[dict], has_imagined_success: bool
                  ) -> dict[str, MetricValue]:
        """results.json entries from the records of one model. ``has_imagined_success``: its records carry
        ``imagined_success``, from its progress token or, where the suite ``uses_imagined_success``, from the
        success judge."""

    def strip_requests(self, requests: list[RolloutRequest], count: int) -> list[str]:
        """Keys of the rollouts saved for the report's strips and videos: D_succ and D_fail episodes in turn,
        from different tasks (``strips.pick_strips``)."""
        return pick_strips(requests, count)

    def strip_ground_truth(self, ctx: SuiteContext, request: RolloutRequest, episode: Episode) -> np.ndarray:
        """The real frames a strip shows above the prediction: uint8 ``(K+1, H, W, 3)`` of the third-person view
        (default: the episode's own frames at the chunk boundaries, as far as the episode goes)."""
        K = min(request.n_chunks, episode.ref.length // ctx.eval.chunk)
        return ground_truth_frames(episode, ctx.third_person_view, K, ctx.eval.chunk)
