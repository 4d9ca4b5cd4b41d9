"""Recording one episode: a policy acting in an environment backend, every view rendered at every step.

Shapes (T = number of actions taken):
    frames[view]  uint8   (T+1, H, W, 3)   o_0 .. o_T (index t = before action t; T = after the last action)
    actions       float32 (T, A)           a_0 .. a_{T-1}
    states        float64 (T+1, S)         the simulator's exact integration state at each frame
    proprio       float64 (T+1, P)         the policy-facing state vector
    progress      float32 (T+1,)           exact milestone labels
    sim_success   bool    (T+1,)           the simulator's success flag at each frame

Episode success, defined once here: **the simulator's success flag at the final frame**. An episode ends
``success_hold`` steps after the flag first rises (so the frames show the completed task) or at
``max_steps``. With labels defined as 1.0 exactly when the flag is set, ``success == (progress[-1] == 1.0)``,
which is also the paper's criterion for imagined rollouts (Sec. 4.2.3: terminal progress equals 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harness.envs.base import EnvBackend
from harness.policies.base import Observation, Policy


@dataclass
class EpisodeRecord:
    task: str
    instruction: str
    policy: str
    noise: float
    seed: int
    frames: dict[str, np.ndarray]
    actions: np.ndarray
    states: np.ndarray
    proprio: np.ndarray
    progress: np.ndarray
    sim_success: np.ndarray
    attrs: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return bool(self.sim_success[-1])

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


def episode_success(sim_success: np.ndarray) -> bool:
    """The one definition of an episode's success: the simulator's flag at the final frame."""
    return bool(np.asarray(sim_success)[-1])


def record_episode(env: EnvBackend, policy: Policy, task: str, seed: int, views, max_steps: int,
                   success_hold: int, noise: float = 0.0) -> EpisodeRecord:
    """Roll ``policy`` out from ``env.reset(task, seed)``; chunks returned by the policy run in full."""
    spec = env.task_spec(task)
    policy.reset(task, seed)
    res = env.reset(task, seed)
    frames = {v: [] for v in views}
    actions, states, proprio, progress, flags = [], [], [], [], []

    def observe(r):
        if views:  # views=() records labels and states only (fast: no rendering)
            for v, img in env.render(views).items():
                frames[v].append(img)
        states.append(env.get_state().physics)
        proprio.append(r.state)
        progress.append(r.progress)
        flags.append(r.success)

    observe(res)
    first_success = 0 if res.success else None
    t = 0
    while t < max_steps and not (first_success is not None and t >= first_success + success_hold):
        obs = Observation(state=res.state, images={}, step=t)
        out = np.asarray(policy.act(obs, spec.instruction), dtype=np.float32)
        for action in (out[None] if out.ndim == 1 else out):
            if t >= max_steps:
                break
            res = env.step(action)
            actions.append(action)
            t += 1
            observe(res)
            if res.success and first_success is None:
                first_success = t
    return EpisodeRecord(
        task=task, instruction=spec.instruction, policy=policy.name, noise=float(noise), seed=int(seed),
        frames={v: np.stack(f) for v, f in frames.items() if f},
        actions=np.stack(actions).astype(np.float32) if actions else np.zeros((0, len(env.action_bounds(task)[0])), np.float32),
        states=np.stack(states), proprio=np.stack(proprio),
        progress=np.asarray(progress, dtype=np.float32), sim_success=np.asarray(flags, dtype=bool),
        attrs={"first_success_step": -1 if first_success is None else int(first_success)},
    )
