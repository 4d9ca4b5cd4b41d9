"""The episodes of a policy evaluation and the jobs they are cut into.

An evaluation episode is a simulator start ``(task, seed)``: the first ``episodes_per_task`` test seeds of every
task of the dataset (``PolicyConfig``), run for the task's horizon capped at ``max_steps``, in whole chunks —
the same starts for every policy and every world model, so success rates are compared on the same initial
conditions. A **job** is one batch of episodes of one policy (and one world model, for imagined rollouts): the
unit an executor runs, streams back and retries. Jobs are cut deterministically (sorted episodes, fixed batch
size), and every job carries everything a worker needs (start frames, the actions to replay), so a job's result
is a function of the job alone: the same on the local executor and on any Ray worker.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from harness.data.reader import DatasetReader
from harness.errors import ConfigError

#: job kinds; OPEN_LOOP: a batch of a world-model suite's rollout requests (``harness.runner.run_suite``)
REAL, CLOSED_LOOP, REPLAY, OPEN_LOOP = "real", "closed-loop", "replay", "open-loop"


@dataclass(frozen=True)
class EvalEpisode:
    task: str
    seed: int
    instruction: str
    n_chunks: int

    @property
    def key(self) -> str:
        return f"{self.task}/seed-{self.seed:04d}"


@dataclass
class Job:
    """One batch of episodes for one policy: run in the simulator (``REAL``), imagined in closed loop by
    ``model`` (``CLOSED_LOOP``), or ``model`` fed the actions the policy took in the simulator (``REPLAY``).

    ``start_frames``: ``{view: uint8 (B, H, W, 3)}`` the real o_0 of each episode (imagined kinds);
    ``start_proprio``: float ``(B, P)`` the state vector at o_0 (imagined kinds; None from a store written
    before it was kept); ``actions``: float32 ``(B, K, Δ, A)`` the simulator actions (``REPLAY``)."""

    kind: str
    policy: str
    episodes: tuple[EvalEpisode, ...]
    model: str | None = None
    start_frames: dict[str, np.ndarray] = field(default_factory=dict)
    actions: np.ndarray | None = None
    #: ``OPEN_LOOP``: the batch of ``harness.suites.base.RolloutRequest`` to imagine, and the views to return
    requests: tuple = ()
    views: tuple[str, ...] = ()
    start_proprio: np.ndarray | None = None  # after the older fields: callers build jobs positionally

    @property
    def key(self) -> str:
        if self.kind == OPEN_LOOP:
            return f"{self.kind}|{self.model}|{self.requests[0].key}..{self.requests[-1].key}|{len(self.requests)}"
        first, last = self.episodes[0].key, self.episodes[-1].key
        return f"{self.kind}|{self.model or 'simulator'}|{self.policy}|{first}..{last}|{len(self.episodes)}"

    @property
    def seed(self) -> int:
        """The RNG seed a worker sets before running the job (stochastic world models sample from it)."""
        return int.from_bytes(hashlib.sha256(self.key.encode()).digest()[:4], "little")


def evaluation_episodes(reader: DatasetReader, env_backend, episodes_per_task: int, max_steps: int, chunk: int,
                        tasks: list[str] | None = None) -> list[EvalEpisode]:
    """The first ``episodes_per_task`` test seeds of each task (all dataset tasks unless ``tasks``), sorted."""
    out = []
    test = sorted(reader.episodes(split="test"), key=lambda r: (r.task, r.seed))
    for task in sorted(tasks or {r.task for r in reader.episodes()}):
        seeds = sorted({r.seed for r in test if r.task == task})[:episodes_per_task]
        if not seeds:
            continue
        spec = env_backend.task_spec(task)
        n_chunks = min(spec.max_steps, max_steps) // chunk
        if n_chunks == 0:
            raise ConfigError(f"task {task}: a horizon of {min(spec.max_steps, max_steps)} steps holds no whole "
                              f"chunk of {chunk}; raise [policies] max_steps to at least {chunk}")
        out += [EvalEpisode(task, int(s), spec.instruction, n_chunks) for s in seeds]
    return out


def cut_jobs(kind: str, policy: str, episodes: list[EvalEpisode], batch_size: int, model: str | None = None
             ) -> list[Job]:
    """Batches of ``batch_size`` episodes in order (episodes of one batch may differ in length)."""
    return [Job(kind, policy, tuple(episodes[i:i + batch_size]), model)
            for i in range(0, len(episodes), batch_size)]
