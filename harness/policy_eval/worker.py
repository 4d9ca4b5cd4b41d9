"""``EvalWorker``: what runs a job, on the local executor or inside a Ray actor.

A worker is built from a ``WorkerSpec`` (plain data: the platform, the policies' checkpoint folders, the world
models' load contexts) and keeps what is expensive to build — simulators, world models, policies — across the
jobs it runs, so a Ray actor loads each world model once and then serves batches of sessions. Before every job
it seeds numpy and torch from the job (``Job.seed``): a job's result depends on the job only, not on which worker
ran it or what it ran before (``tests/test_ray_executor.py`` checks Ray against the local executor).

Three kinds of job (``harness.policy_eval.episodes``):

- ``real``: the policy in the simulator, one episode after another from ``reset(task, seed)``, acting on the
  rendered frames of its views every Δ steps, for the episode's ``n_chunks`` chunks; the result has the
  simulator's success flag at the final step (**real success**), whether it was ever raised, the progress label
  at every chunk boundary, the actions, the o_0 frames of every view and the final third-person frame.
- ``closed-loop``: the policy acting on the world model's imagined frames, chunk by chunk, from the real o_0.
- ``replay``: the world model fed the policy's simulator actions open loop (any policy, state-based ones too).

Imagined results carry the progress after every chunk (models with a progress output), the model's own success
verdict (a model with a success output: the oracle) and the final imagined frame of the third-person view
(the success judge decides from it, in the main process, for models with neither).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from harness.errors import ConfigError
from harness.policy_eval.episodes import CLOSED_LOOP, OPEN_LOOP, REAL, REPLAY, Job
from harness.world_model import NO_MEMORY, EpisodeContext, LoadContext, RolloutStart, validate_prediction


@dataclass
class ModelSpec:
    """How a worker builds one world model: its adapter's registry name, the variant, and the load context; for a
    reference row (``reference``: its result key) those of the model that brings it, which the worker loads and
    takes the row from (``WorldModel.reference_models``)."""

    adapter: str
    variant: str | None
    context: LoadContext
    reference: str | None = None


def model_spec(pm) -> ModelSpec:
    """How a worker builds the row: a reference row from the model that brings it."""
    if pm.brought_by is not None:
        owner = pm.brought_by
        return ModelSpec(owner.model.name, owner.model.variant, owner.context, reference=pm.key)
    return ModelSpec(pm.model.name, pm.model.variant, pm.context)


@dataclass
class WorkerSpec:
    env: str
    resolution: int
    views: tuple[str, ...]  # every view of the dataset (sessions start from all a model supports)
    third_person_view: str
    chunk: int
    policies: dict[str, str]  # policy id -> checkpoint folder (learned) or a spec string (state-based)
    models: dict[str, ModelSpec] = field(default_factory=dict)  # result key -> how to build it
    threads: int = 1  # torch CPU threads of this worker
    #: open-loop suites: the dataset the requests refer to (the worker reads their start frames from it)
    dataset: str | None = None


@dataclass
class JobResult:
    key: str
    kind: str
    policy: str
    model: str | None
    records: list[dict]  # one per episode, JSON-able
    arrays: list[dict[str, np.ndarray]]  # one per episode: what the run directory keeps as .npz
    seconds: float
    worker: str = ""


class EvalWorker:
    def __init__(self, spec: WorkerSpec) -> None:
        self.spec = spec
        self._envs: dict[str, object] = {}
        self._models: dict[str, object] = {}
        self._policies: dict[str, object] = {}
        self._parents: list = []  # the models that brought reference rows along
        self._lent: set[str] = set()  # models the caller built and closes itself (``lend``)

    # ---- what a worker keeps ---------------------------------------------------------------------------------
    def env(self):
        from harness.envs import make_env

        if "sim" not in self._envs:
            self._envs["sim"] = make_env(self.spec.env, resolution=self.spec.resolution, views=self.spec.views)
        return self._envs["sim"]

    def policy(self, policy_id: str):
        if policy_id not in self._policies:
            from harness.policies import make_policy
            from harness.policies.learned import is_learned_policy_id, load_policy

            from harness.policies.openpi import connect_policy, is_remote_policy_id

            source = self.spec.policies[policy_id]
            if is_remote_policy_id(policy_id):
                self._policies[policy_id] = connect_policy(source)
            else:
                self._policies[policy_id] = load_policy(source) if is_learned_policy_id(policy_id) else \
                    make_policy(source, self.env())
        return self._policies[policy_id]

    def model(self, key: str):
        if key not in self._models:
            from harness.models import ADAPTERS

            ms = self.spec.models[key]
            model = ADAPTERS.get(ms.adapter).load(ms.context)
            if ms.variant == NO_MEMORY:
                model = model.without_memory()
            if ms.reference is not None:
                rows = {r.result_key: r for r in model.reference_models()}
                if ms.reference not in rows:
                    raise ConfigError(f"{ms.adapter} ({ms.context.checkpoint_dir}) brings no reference row "
                                      f"{ms.reference!r}; it brings {', '.join(rows) or 'none'}")
                self._parents.append(model)  # it holds the code the row's frames pass through
                model = rows[ms.reference]
            self._models[key] = model
        return self._models[key]

    def lend(self, models: dict) -> None:
        """Use these already built models (result key -> model) instead of building them again; the caller
        keeps them (this worker never closes them)."""
        self._models.update(models)
        self._lent |= set(models)

    def close(self) -> None:
        for m in (*[m for k, m in self._models.items() if k not in self._lent], *self._parents):
            m.close()
        self._lent.clear()
        self._parents.clear()
        for e in self._envs.values():
            e.close()
        for p in self._policies.values():  # a remote policy's connection
            if hasattr(p, "close"):
                p.close()
        self._policies.clear()
        self._models.clear()
        self._envs.clear()

    # ---- jobs ------------------------------------------------------------------------------------------------
    def run(self, job: Job) -> JobResult:
        import torch

        from harness.judges.classifier import torch_threads

        if job.kind not in (REAL, CLOSED_LOOP, REPLAY, OPEN_LOOP):
            raise ValueError(f"job {job.key}: unknown kind {job.kind!r}")
        # build what the job needs first: building draws random numbers (a network's initial weights), and the
        # draws the job itself sees must not depend on whether this worker has built it before
        if job.kind not in (REPLAY, OPEN_LOOP):
            self.policy(job.policy)
        if job.kind == REAL:
            self.env()
        else:
            self.model(job.model)
        numpy_state = np.random.get_state()
        with torch_threads(self.spec.threads), torch.random.fork_rng(devices=[]):
            torch.manual_seed(job.seed)
            np.random.seed(job.seed % (2 ** 32))
            t0 = time.perf_counter()
            try:
                records, arrays = self._real(job) if job.kind == REAL else \
                    self._open_loop(job) if job.kind == OPEN_LOOP else self._imagined(job)
            finally:  # the caller's process (the local executor's) keeps its own random state
                np.random.set_state(numpy_state)
            seconds = time.perf_counter() - t0
        for r in records:
            r["job"] = job.key
        return JobResult(job.key, job.kind, job.policy, job.model, records, arrays, seconds)

    def reader(self):
        from harness.data.reader import DatasetReader

        if "reader" not in self._envs:
            if self.spec.dataset is None:
                raise ValueError("an open-loop job needs WorkerSpec.dataset")
            self._envs["reader"] = DatasetReader(self.spec.dataset, verify=False)
        return self._envs["reader"]

    def _open_loop(self, job: Job) -> tuple[list[dict], list[dict]]:
        """A world-model suite's batch of requests, imagined as one batch of sessions (``harness.rollout``);
        every rollout's frames of ``job.views`` and its progress go back as arrays, the head scores them."""
        from harness.rollout import imagine

        model, requests = self.model(job.model), list(job.requests)
        records, arrays = [], []
        for batch, outputs, _ in imagine(model, requests, self.reader(), tuple(job.views), self.spec.chunk,
                                         len(requests), self.spec.env):
            for r, o in zip(batch, outputs):
                records.append({"request": r.key})
                arrays.append({**{f"frames/{v}": f for v, f in o.frames.items()},
                               **({"progress": o.progress} if o.progress is not None else {})})
        return records, arrays

    def _act(self, policy, frames: dict[str, np.ndarray], instructions: list[str], states=None,
             episodes: list[str] | None = None) -> np.ndarray:
        """Action chunks ``(B, Δ, A)`` from an image policy (learned, or served: batched) or a state-based one (one
        by one). ``states``: the simulator's, where there is one (imagined frames have none); ``episodes``: the
        sessions' episode keys, which a served policy names when it fails."""
        from harness.policies.base import Observation

        if hasattr(policy, "episodes"):
            policy.episodes = list(episodes or [])
        if hasattr(policy, "act_batch"):
            return policy.act_batch(frames, instructions, states)
        out = []
        for i, instruction in enumerate(instructions):
            obs = Observation(state=states[i], images={v: f[i] for v, f in frames.items()})
            a = np.asarray(policy.act(obs, instruction), np.float32)
            out.append(a)
        return np.stack(out)

    def _real(self, job: Job) -> tuple[list[dict], list[dict]]:
        env, policy, chunk, spec = self.env(), self.policy(job.policy), self.spec.chunk, self.spec
        policy_views = tuple(getattr(policy, "views", ()))
        records, arrays = [], []
        for ep in job.episodes:
            t0 = time.perf_counter()
            policy.reset(ep.task, ep.seed)
            res = env.reset(ep.task, ep.seed)
            start, start_state = env.render(spec.views), res.state
            frames = {v: start[v] for v in policy_views}
            actions, progress, flags = [], [], []
            for _ in range(ep.n_chunks):
                out = self._act(policy, {v: f[None] for v, f in frames.items()}, [ep.instruction],
                                [res.state], [ep.key])[0]
                if out.ndim == 1:  # a state-based policy returns one action: it acts at every step of the chunk
                    chunk_actions, res, step_flags = _per_step(policy, env, res, out, ep.instruction, chunk)
                else:
                    chunk_actions, step_flags = [], []
                    for a in out[:chunk]:
                        res = env.step(a)
                        chunk_actions.append(a)
                        step_flags.append(bool(res.success))
                    chunk_actions = np.stack(chunk_actions)
                actions.append(chunk_actions.astype(np.float32))
                flags += step_flags
                progress.append(float(res.progress))
                if policy_views:
                    frames = env.render(policy_views)
            final = env.render((spec.third_person_view,))[spec.third_person_view]
            records.append({"episode": ep.key, "task": ep.task, "seed": ep.seed, "n_chunks": ep.n_chunks,
                            "success": bool(res.success), "success_any": bool(any(flags)),
                            "progress": progress, "seconds": round(time.perf_counter() - t0, 4)})
            arrays.append({"actions": np.stack(actions) if actions else np.zeros((0, chunk, 0), np.float32),
                           "final_frame": final, "start_proprio": np.asarray(start_state, np.float64),
                           **{f"start/{v}": start[v] for v in spec.views}})
        return records, arrays

    def _imagined(self, job: Job) -> tuple[list[dict], list[dict]]:
        model = self.model(job.model)
        caps = model.capabilities()
        spec, chunk = self.spec, self.spec.chunk
        eps = job.episodes
        B = len(eps)
        views = tuple(spec.views) if caps.views is None else tuple(v for v in spec.views if v in caps.views)
        ids = [f"{job.policy}|{e.key}" for e in eps]
        model.start(RolloutStart(
            session_ids=ids, frames={v: job.start_frames[v] for v in views},
            instructions=[e.instruction for e in eps], chunk=chunk,
            context=[EpisodeContext(e.key, spec.env, e.task, e.seed) for e in eps] if caps.privileged else [],
            proprio=job.start_proprio))
        policy = self.policy(job.policy) if job.kind == CLOSED_LOOP else None
        policy_views = tuple(getattr(policy, "views", ())) if policy is not None else ()
        current = {v: job.start_frames[v] for v in views}
        K = max(e.n_chunks for e in eps)
        A = job.actions.shape[-1] if job.actions is not None else None
        progress, success, final = [[] for _ in eps], [None] * B, [None] * B
        taken = []
        for k in range(K):
            if policy is not None:
                actions = self._act(policy, {v: current[v] for v in policy_views}, [e.instruction for e in eps],
                                    episodes=[e.key for e in eps])
            else:
                actions = np.zeros((B, chunk, A), np.float32)
                for i, e in enumerate(eps):
                    if k < e.n_chunks:
                        actions[i] = job.actions[i, k]
            actions = np.ascontiguousarray(actions[:, :chunk], dtype=np.float32)
            taken.append(actions)
            pred = validate_prediction(model.result_key, model.step(actions), ids, views, spec.resolution,
                                       caps.progress)
            current = pred.frames
            for i, e in enumerate(eps):
                if k < e.n_chunks:
                    if caps.progress:
                        progress[i].append(float(pred.progress[i]))
                    if getattr(pred, "success", None) is not None:
                        success[i] = bool(pred.success[i])
                    if k == e.n_chunks - 1:
                        final[i] = pred.frames[spec.third_person_view][i]
        model.end()
        records, arrays = [], []
        for i, e in enumerate(eps):
            rec = {"episode": e.key, "task": e.task, "seed": e.seed, "instruction": e.instruction,
                   "n_chunks": e.n_chunks}
            if caps.progress:
                rec["progress"] = progress[i]
            if success[i] is not None:
                rec["model_success"] = success[i]
            records.append(rec)
            arrays.append({"final_frame": final[i],
                           "actions": np.stack([a[i] for a in taken[:e.n_chunks]]).astype(np.float32)})
        return records, arrays


def _per_step(policy, env, res, first, instruction, chunk):
    """A state-based policy that returns one action at a time: it acts at every step of the chunk."""
    from harness.policies.base import Observation

    actions, flags, a = [], [], first
    for t in range(chunk):
        if t > 0:
            a = np.asarray(policy.act(Observation(state=res.state), instruction), np.float32)
        res = env.step(a)
        actions.append(a)
        flags.append(bool(res.success))
    return np.stack(actions), res, flags
