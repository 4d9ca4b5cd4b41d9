"""The ``oracle`` reference adapter: a "world model" that is the simulator.

It resets the episode's own simulator from the same ``(task, seed)`` and executes the chunks it is given, so
on ground-truth actions it reproduces the dataset's frames exactly and every error metric is 0 (DESIGN.md:
the floor that makes the other rows readable). On shuffled or inverse actions it shows what the physics
really does, which is the round-trip suite's physical floor (Sec. 4.2.2). Its progress output is the exact
simulator label (App. C milestones), so imagined success equals real success on the same actions.
"""

from __future__ import annotations

import numpy as np

from harness.envs import SimState, make_env
from harness.world_model import Capabilities, CapabilityError, Prediction, RolloutStart, WorldModel


class OracleAdapter(WorldModel):
    name = "oracle"

    def __init__(self) -> None:
        self._envs: dict[tuple, object] = {}  # (env, resolution, views) -> backend, reused across batches
        self._sessions: list[SimState] = []
        self._ids: list[str] = []
        self._env = None
        self._views: tuple[str, ...] = ()

    def capabilities(self) -> Capabilities:
        return Capabilities(views=None, progress=True, memory=True, language=True, privileged=True)

    def start(self, batch: RolloutStart) -> None:
        if len(batch.context) != batch.batch_size:
            raise CapabilityError("oracle: needs RolloutStart.context (the simulator task and seed of every "
                                  "session); the suite did not provide it")
        envs = {c.env for c in batch.context}
        if len(envs) != 1:
            raise CapabilityError(f"oracle: one batch must come from one platform, got {sorted(envs)}")
        views = tuple(batch.frames)
        resolution = next(iter(batch.frames.values())).shape[1]
        key = (envs.pop(), resolution, views)
        if key not in self._envs:
            self._envs[key] = make_env(key[0], resolution=resolution, views=views)
        self._env, self._views = self._envs[key], views
        self._ids = list(batch.session_ids)
        self._sessions = []
        for c in batch.context:
            self._env.reset(c.task, c.seed)
            self._sessions.append(self._env.get_state())

    def step(self, actions: np.ndarray) -> Prediction:
        frames = {v: [] for v in self._views}
        progress = np.zeros(len(self._sessions))
        for i, state in enumerate(self._sessions):
            self._env.set_state(state)
            for a in actions[i]:
                result = self._env.step(a)
            rendered = self._env.render(self._views)
            for v in self._views:
                frames[v].append(rendered[v])
            progress[i] = result.progress
            self._sessions[i] = self._env.get_state()
        return Prediction(session_ids=list(self._ids), frames={v: np.stack(f) for v, f in frames.items()},
                          progress=progress)

    def end(self) -> None:
        self._sessions, self._ids = [], []

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()
