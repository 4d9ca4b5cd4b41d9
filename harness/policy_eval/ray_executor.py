"""``RayExecutor``: the jobs of a policy evaluation on a pool of Ray actors (``--executor ray [--address ADDR]``).

Each actor wraps one ``EvalWorker`` built once from the ``WorkerSpec`` and reused for every job it runs, so a
world model, a simulator and a policy are loaded once per actor, not once per job. There is one actor per CPU of
the cluster, or one per GPU when the cluster has GPUs (each actor then asks for one GPU and sees only it).

``run`` keeps ``in_flight`` jobs queued on every actor (the next one is already there when the current one ends),
waits on all of them with ``ray.wait`` and yields each ``JobResult`` the moment it arrives, so the caller writes
results while the others still run. A job's arguments (start frames, actions) and its result arrays travel
through Ray's object store.

Faults:

- an actor that dies (its process killed or crashed, its node lost) is replaced by a fresh actor and every job it
  had not finished is submitted again; the job it was running is charged one attempt, and a job that has lost its
  worker ``max_attempts`` times stops the run with ``JobFailedError`` naming the job (a job that crashes its
  worker every time is not retried forever);
- an ordinary Python exception raised by a job is not retried: it is raised in the caller, the same type with the
  job's key and the worker's name put in front of its message.

Ray is an optional extra: without it the constructor raises ``ConfigError`` with the command that installs it.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
from collections import deque
from typing import Iterator

from harness.errors import ConfigError, HarnessError
from harness.policy_eval.episodes import Job
from harness.policy_eval.executors import Executor
from harness.policy_eval.worker import EvalWorker, JobResult, WorkerSpec

INSTALL_HINT = "pip install 'dworldeval-harness[ray]' (or bash scripts/setup.sh --with ray)"
#: environment variables an actor gets from the driver (headless rendering, the harness's cache and drivers),
#: so that actors on other nodes render and read caches the way this process does
FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "EGL_DEVICE_ID")
FORWARDED_PREFIX = "HARNESS_"
#: seconds without a finished job after which the executor checks that its actors could start
STALL_WARNING_S = 60.0

log = logging.getLogger(__name__)


class JobFailedError(HarnessError):
    """A job lost its worker too many times (or failed in a way that cannot be raised as its own type)."""


class _ActorWorker:
    """What runs inside one Ray actor: an ``EvalWorker`` (or a subclass) kept across jobs."""

    def __init__(self, spec: WorkerSpec, worker_class: type, name: str) -> None:
        import ray
        import torch

        # threads 0 ("torch's default") in an actor: the CPUs Ray gave it, not every core of the node (torch's own
        # default there), so that the actors of one node do not oversubscribe it
        cpus = ray.get_runtime_context().get_assigned_resources().get("CPU", 1.0)
        torch.set_num_threads(int(spec.threads) if spec.threads > 0 else max(1, int(cpus)))
        # the actor sees only its own GPU(s): the models it builds compute on it ("cuda:3" on the head is "cuda"
        # here); an actor without a GPU computes on its CPU whatever the head resolved
        device = "cuda" if ray.get_gpu_ids() else "cpu"
        models = {k: dataclasses.replace(m, context=dataclasses.replace(m.context, device=device))
                  for k, m in spec.models.items()}
        spec = dataclasses.replace(spec, models=models)
        self.name = name
        self.worker = worker_class(spec)

    def info(self) -> dict:
        import ray

        return {"name": self.name, "pid": os.getpid(), "host": socket.gethostname(),
                "gpus": [str(g) for g in ray.get_gpu_ids()]}

    def run(self, job: Job) -> JobResult:
        # arrays from the object store are read-only views: the worker gets writable copies, as a local one does
        job = dataclasses.replace(job, start_frames={v: _writable(a) for v, a in job.start_frames.items()},
                                  actions=None if job.actions is None else _writable(job.actions))
        result = self.worker.run(job)
        result.worker = self.name
        return result

    def close(self) -> None:
        self.worker.close()


@dataclasses.dataclass
class _Actor:
    index: int
    name: str
    handle: object
    info_ref: object
    in_flight: deque = dataclasses.field(default_factory=deque)  # object refs, in submission (= execution) order


class RayExecutor(Executor):
    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None, *, in_flight: int = 2,
                 max_attempts: int = 3, worker_class: type = EvalWorker) -> None:
        try:
            import ray
        except ImportError as e:
            raise ConfigError(f"--executor ray needs Ray, which is not installed: {INSTALL_HINT}") from e
        if workers is not None and workers < 1:
            raise ConfigError(f"--workers {workers}: expected at least 1 Ray worker")
        if in_flight < 1 or max_attempts < 1:
            raise ConfigError(f"in_flight {in_flight}, max_attempts {max_attempts}: expected at least 1 each")
        if not issubclass(worker_class, EvalWorker):
            raise ConfigError(f"worker_class {worker_class!r}: expected EvalWorker or a subclass")
        self._ray = ray
        self.address = address
        self._owns_ray = False
        if not ray.is_initialized():
            if address is not None:
                ray.init(address=address)
            else:
                ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False)
            self._owns_ray = True
        resources = ray.cluster_resources()
        self._cpus = float(resources.get("CPU", 1.0))
        self._gpus = float(resources.get("GPU", 0.0))
        self.workers = int(workers or (int(self._gpus) if self._gpus >= 1 else max(1, int(self._cpus))))
        self.in_flight, self.max_attempts, self.worker_class = in_flight, max_attempts, worker_class
        self._actors: dict[int, _Actor] = {}
        self._next_index = 0
        self._spec: WorkerSpec | None = None
        self._spec_ref = None
        self._retried: set[str] = set()
        self.replaced_workers = 0
        self._warned = False

    # ---- actors ----------------------------------------------------------------------------------------------
    def _resources(self, spec: WorkerSpec) -> dict:
        """One actor's share: a GPU each where the cluster has enough (a share of one where not), and the CPUs
        its torch threads use, never more than the cluster's CPUs divided among the actors (so all of them fit)."""
        fair = self._cpus / self.workers
        share = {"num_cpus": min(float(spec.threads), fair) if spec.threads > 0 else fair}  # 0: an equal share
        if self._gpus > 0:
            share["num_gpus"] = min(1.0, self._gpus / self.workers)
        return share

    def _start_actor(self) -> _Actor:
        ray = self._ray
        index, self._next_index = self._next_index, self._next_index + 1
        name = f"ray-{index}"
        env = {k: v for k, v in os.environ.items() if k in FORWARDED_ENV or k.startswith(FORWARDED_PREFIX)}
        options = dict(self._resources(self._spec), max_restarts=0, max_task_retries=0)
        if env:
            options["runtime_env"] = {"env_vars": env}
        handle = ray.remote(_ActorWorker).options(**options).remote(self._spec_ref, self.worker_class, name)
        actor = _Actor(index, name, handle, handle.info.remote())  # the actor's first call: runs before any job
        self._actors[index] = actor
        return actor

    def _stop_actors(self) -> None:
        for actor in self._actors.values():
            try:
                self._ray.kill(actor.handle, no_restart=True)
            except Exception:  # already gone
                pass
        self._actors.clear()

    def _ensure_actors(self, spec: WorkerSpec) -> None:
        if self._spec is not spec:
            self._stop_actors()
            self._spec, self._spec_ref = spec, self._ray.put(spec)
        while len(self._actors) < self.workers:
            self._start_actor()

    def _warn_if_unplaced(self) -> None:
        """Nothing finished for a while: say so if some actors have not started (the cluster lacks the CPUs or
        GPUs they ask for, e.g. held by another executor) instead of waiting in silence."""
        waiting = [a.name for a in self._actors.values()
                   if not self._ray.wait([a.info_ref], timeout=0)[0]]
        if waiting and not self._warned:
            self._warned = True
            log.warning("Ray workers %s have not started after %.0f s: each asks for %s, the cluster has %s free",
                        ", ".join(waiting), STALL_WARNING_S, self._resources(self._spec),
                        self._ray.available_resources())

    def warm_up(self, spec: WorkerSpec, jobs: list[Job]) -> None:
        """Run every one of ``jobs`` on every worker and drop the results: each actor builds its simulators and
        loads its world models and policies now, so that a timed ``run`` measures the jobs alone."""
        from ray.exceptions import RayTaskError

        self._ensure_actors(spec)
        refs = [(a.name, job, a.handle.run.remote(job)) for a in self._actors.values() for job in jobs]
        for name, job, ref in refs:
            try:
                self._ray.get(ref)
            except RayTaskError as e:
                raise _job_error(job, name, e)

    def worker_info(self, timeout: float | None = 60.0) -> dict[str, dict]:
        """Name -> ``{"pid", "host", "gpus"}`` of every live actor (waits for the actors to have started)."""
        return {a.name: self._ray.get(a.info_ref, timeout=timeout) for a in self._actors.values()}

    # ---- jobs ------------------------------------------------------------------------------------------------
    def run(self, spec: WorkerSpec, jobs: list[Job]) -> Iterator[JobResult]:
        ray = self._ray
        from ray.exceptions import (NodeDiedError, ObjectLostError, OutOfMemoryError, RayActorError,
                                    RayTaskError, WorkerCrashedError)

        lost_errors = (RayActorError, WorkerCrashedError, ObjectLostError, NodeDiedError, OutOfMemoryError)
        keys = [j.key for j in jobs]
        if len(set(keys)) != len(keys):
            dup = sorted({k for k in keys if keys.count(k) > 1})
            raise ConfigError(f"jobs must have distinct keys; repeated: {', '.join(dup)}")
        if not jobs:
            return
        self._ensure_actors(spec)
        queue: deque[Job] = deque(jobs)
        pending: dict[object, tuple[Job, int]] = {}  # object ref -> (job, actor index)
        attempts: dict[str, int] = {}

        def submit() -> None:
            while queue:
                free = [a for a in self._actors.values() if len(a.in_flight) < self.in_flight]
                if not free:
                    return
                actor = min(free, key=lambda a: (len(a.in_flight), a.index))
                job = queue.popleft()
                ref = actor.handle.run.remote(job)
                actor.in_flight.append(ref)
                pending[ref] = (job, actor.index)

        def resubmit(refs: list) -> None:
            """Put the jobs of ``refs`` back at the front of the queue, in their order."""
            for ref in reversed(refs):
                job, _ = pending.pop(ref)
                self._retried.add(job.key)
                queue.appendleft(job)

        def charge(job: Job, worker: str, error: Exception) -> None:
            """One more lost attempt of ``job``; too many stop the run."""
            attempts[job.key] = attempts.get(job.key, 0) + 1
            if attempts[job.key] >= self.max_attempts:
                raise JobFailedError(
                    f"job {job.key}: its Ray worker was lost {attempts[job.key]} times while running it "
                    f"(last on {worker}: {type(error).__name__}: {error})") from error

        def lose(actor: _Actor, error: Exception) -> None:
            """``actor`` is gone: charge its running job an attempt, resubmit what it had not finished, and start
            a replacement. Results it finished before dying stay pending and are collected as usual."""
            del self._actors[actor.index]
            try:
                ray.kill(actor.handle, no_restart=True)
            except Exception:
                pass
            refs = [r for r in actor.in_flight if r in pending]
            done, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
            done = set(done)
            unfinished = []
            for r in refs:  # in execution order: the first unfinished one is the job that was running
                if r in done:
                    try:
                        ray.get(r, timeout=0)
                        continue  # finished before the actor died: its result is collected as usual
                    except lost_errors:
                        pass
                    except RayTaskError:
                        continue  # the job's own error: raised when its turn comes
                unfinished.append(r)
            if unfinished:
                charge(pending[unfinished[0]][0], actor.name, error)
            resubmit(unfinished)
            self._start_actor()
            self.replaced_workers += 1

        try:
            submit()
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=STALL_WARNING_S)
                if not ready:
                    self._warn_if_unplaced()
                    continue
                ref = ready[0]
                job, index = pending[ref]
                actor = self._actors.get(index)
                try:
                    result = ray.get(ref)
                except RayTaskError as e:
                    raise _job_error(job, actor.name if actor else f"ray-{index}", e)
                except lost_errors as e:
                    if actor is not None and isinstance(e, ObjectLostError):  # the result lost, not the actor
                        charge(job, actor.name, e)
                        actor.in_flight.remove(ref)
                    elif actor is not None:  # the first of its refs to tell: the actor is replaced
                        lose(actor, e)
                    if ref in pending:
                        resubmit([ref])
                    submit()
                    continue
                del pending[ref]
                result.arrays = [{k: _writable(a) for k, a in arrays.items()} for arrays in result.arrays]
                if actor is not None:
                    actor.in_flight.remove(ref)
                submit()
                yield result
        finally:
            for ref in pending:  # the caller stopped early or a job failed: drop what has not started
                try:
                    ray.cancel(ref)
                except Exception:
                    pass
            for actor in self._actors.values():
                actor.in_flight.clear()

    # ---- the executor's life ---------------------------------------------------------------------------------
    def close(self) -> None:
        self._stop_actors()
        self._spec = self._spec_ref = None
        if self._owns_ray and self._ray.is_initialized():
            self._ray.shutdown()
            self._owns_ray = False

    def describe(self) -> dict:
        return {"executor": self.name, "workers": self.workers, "address": self.address,
                "ray": self._ray.__version__, "retried_jobs": len(self._retried),
                "replaced_workers": self.replaced_workers,
                "gpus_per_worker": min(1.0, self._gpus / self.workers) if self._gpus else 0}


def _writable(a):
    """``a`` itself if it is writable (or not an array), else a copy: what came through the object store is
    read-only, what a local worker makes is not."""
    import numpy as np

    return np.array(a) if isinstance(a, np.ndarray) and not a.flags.writeable else a


def _job_error(job: Job, worker: str, error) -> BaseException:
    """The exception a job raised inside its worker, as its own type, its message led by the job's key."""
    cause = getattr(error, "cause", None)
    where = f"job {job.key} (Ray worker {worker})"
    if isinstance(cause, BaseException) and len(cause.args) == 1 and isinstance(cause.args[0], str):
        message = cause.args[0]
        cause.args = (f"{where}: {message}",)
        if job.key in str(cause):
            return cause
        cause.args = (message,)  # a type whose message is not its argument: wrapped below
    if isinstance(cause, BaseException):
        out = JobFailedError(f"{where}: {type(cause).__name__}: {cause}")
        out.__cause__ = cause
        return out
    return JobFailedError(f"{where}: {error}")
