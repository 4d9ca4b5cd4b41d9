"""The ``oracle`` reference adapter: a "world model" that is the simulator.

It resets the episode's own simulator from the same ``(task, seed)`` and executes the chunks it is given, so
on ground-truth actions it reproduces the dataset's frames exactly (a session that starts at frame t first
replays the episode's own first t actions, ``EpisodeContext.prefix_actions``) and every error metric is 0 (docs/protocols.md:
the floor that makes the other rows readable). On shuffled or inverse actions it shows what the physics
really does, which is the round-trip suite's physical floor (Sec. 4.2.2). Its progress output is the exact
simulator label (App. C milestones), so imagined success equals real success on the same actions; its success
output is the simulator's own flag (``Capabilities.success``), which the policy-evaluation suites take as its
verdict, so its imagined success *is* the real one.

Sessions of a batch are interleaved on one simulator, restored from snapshots, except on a platform whose
restore replays the episode from its reset (``EnvBackend.restore_replays``, ManiSkill): there each session has
a simulator of its own, so a session costs its own steps, not a replay of its history at every chunk (which
grows with the square of the episode's length).
"""

from __future__ import annotations

import hashlib

import numpy as np

from harness.envs import SimState, env_backend_class, make_env
from harness.world_model import Capabilities, CapabilityError, Prediction, RolloutStart, WorldModel


class OracleAdapter(WorldModel):
    name = "oracle"
    cacheable_rollouts = True  # the simulator replaying the request's actions: a function of the dataset alone

    def __init__(self) -> None:
        # (env, resolution, views, slot) -> backend, reused across batches; slot 0 only, unless restores replay
        self._envs: dict[tuple, object] = {}
        self._sessions: list[SimState] = []
        self._ids: list[str] = []
        self._slots: list = []  # the backend of each session of the batch
        self._views: tuple[str, ...] = ()

    def capabilities(self) -> Capabilities:
        return Capabilities(views=None, progress=True, memory=True, language=True, privileged=True, success=True,
                            verdict_is_simulated=True)

    def start(self, batch: RolloutStart) -> None:
        if len(batch.context) != batch.batch_size:
            raise CapabilityError("oracle: needs RolloutStart.context (the simulator task and seed of every "
                                  "session); the suite did not provide it")
        envs = {c.env for c in batch.context}
        if len(envs) != 1:
            raise CapabilityError(f"oracle: one batch must come from one platform, got {sorted(envs)}")
        views = tuple(batch.frames)
        resolution = next(iter(batch.frames.values())).shape[1]
        env_name = envs.pop()
        per_session = env_backend_class(env_name).restore_replays
        self._slots = []
        for i in range(batch.batch_size):
            key = (env_name, resolution, views, i if per_session else 0)
            if key not in self._envs:
                self._envs[key] = make_env(env_name, resolution=resolution, views=views)
            self._slots.append(self._envs[key])
        self._views = views
        self._ids = list(batch.session_ids)
        self._sessions = []
        reached: dict[tuple, SimState] = {}  # sessions of one batch that start from the same frame share a replay
        for env, c in zip(self._slots, batch.context):
            prefix = np.zeros((0, 0), np.float32) if c.prefix_actions is None else np.asarray(c.prefix_actions)
            key = (id(env), c.task, c.seed, prefix.shape, hashlib.sha1(prefix.tobytes()).hexdigest())
            if key not in reached:
                env.reset(c.task, c.seed)
                for a in prefix:  # a session that starts at o_t: the episode's own first t actions, replayed
                    env.step(a)
                reached[key] = env.get_state()
            self._sessions.append(reached[key])

    def step(self, actions: np.ndarray) -> Prediction:
        frames = {v: [] for v in self._views}
        progress = np.zeros(len(self._sessions))
        success = np.zeros(len(self._sessions), dtype=bool)
        for i, (env, state) in enumerate(zip(self._slots, self._sessions)):
            env.set_state(state)  # a no-op replay on a session's own simulator (ManiSkill's fast path)
            for a in actions[i]:
                result = env.step(a)
            rendered = env.render(self._views)
            for v in self._views:
                frames[v].append(rendered[v])
            progress[i] = result.progress
            success[i] = bool(result.success)
            self._sessions[i] = env.get_state()
        return Prediction(session_ids=list(self._ids), frames={v: np.stack(f) for v, f in frames.items()},
                          progress=progress, success=success)

    def end(self) -> None:
        self._sessions, self._ids, self._slots = [], [], []

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()
