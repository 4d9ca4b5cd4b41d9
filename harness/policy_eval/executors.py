"""Executors: where the jobs of a policy evaluation run.

    executor.run(spec, jobs) -> iterator of JobResult, each as soon as its job finishes (any order)

The runner (``harness.policy_eval.runner``) writes every result into the run directory the moment it arrives and
hands an executor only the jobs that have no result there yet, so a killed run resumes without recomputing
anything finished, whatever executor ran it. Results must not depend on the executor: a job seeds its worker
(``EvalWorker.run``), and jobs are cut the same way for every executor.

- ``LocalExecutor`` (the default): one ``EvalWorker`` in this process, jobs in order.
- ``RayExecutor`` (``--executor ray [--address ADDR]``, ``harness.policy_eval.ray_executor``): one actor per
  worker, each holding its own world models, simulators and policies; jobs go to idle actors; a job whose
  actor dies is retried on a fresh actor.
"""

from __future__ import annotations

import abc
from typing import Iterator

from harness.errors import ConfigError
from harness.policy_eval.episodes import Job
from harness.policy_eval.worker import EvalWorker, JobResult, WorkerSpec

EXECUTORS = ("local", "ray")


class Executor(abc.ABC):
    name: str = ""

    @abc.abstractmethod
    def run(self, spec: WorkerSpec, jobs: list[Job]) -> Iterator[JobResult]:
        """Run ``jobs`` on workers built from ``spec``; yield each result as its job finishes."""

    def close(self) -> None:
        """Release the workers (the runner calls it once every job has a result)."""

    def describe(self) -> dict:
        """What results.json records about where the jobs ran."""
        return {"executor": self.name}


class LocalExecutor(Executor):
    name = "local"

    def __init__(self) -> None:
        self._worker: EvalWorker | None = None
        self._spec: WorkerSpec | None = None
        self._lent: dict = {}

    def lend(self, models: dict) -> None:
        """World models this process has already built (result key -> model): the worker uses them instead of
        loading them again (an open-loop suite has loaded every model to check it can run)."""
        self._lent.update(models)

    def run(self, spec: WorkerSpec, jobs: list[Job]) -> Iterator[JobResult]:
        if self._worker is None or self._spec is not spec:
            if self._worker is not None:
                self._worker.close()
            self._worker, self._spec = EvalWorker(spec), spec
            self._worker.lend(self._lent)
        for job in jobs:
            result = self._worker.run(job)
            result.worker = "local"
            yield result

    def close(self) -> None:
        if self._worker is not None:
            self._worker.close()
            self._worker = None


def make_executor(name: str = "local", address: str | None = None, workers: int | None = None) -> Executor:
    """The executor ``name``; ``address`` and ``workers`` are Ray's (a running cluster, the number of actors)."""
    if name == "local":
        if address is not None:
            raise ConfigError("--address is the Ray cluster's address; it needs --executor ray")
        if workers is not None:
            raise ConfigError("--workers is the number of Ray actors; it needs --executor ray (the local executor "
                              "runs one worker in this process)")
        return LocalExecutor()
    if name == "ray":
        from harness.policy_eval.ray_executor import RayExecutor

        return RayExecutor(address=address, workers=workers)
    raise ConfigError(f"--executor {name!r}: expected one of {', '.join(EXECUTORS)}")
