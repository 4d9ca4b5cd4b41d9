"""``lerobot``: the platform of robot data recorded elsewhere (a LeRobot dataset imported with ``harness data
import --format lerobot``). It has no simulator.

An imported dataset is an ordinary harness dataset (shards, manifest, content hash) whose ``config.env`` is
``RECORDED_ENV``, so every suite that reads only frames and actions runs on it (controllability, fidelity,
shuffle, sensitivity on the recorded futures, round-trip consistency). What needs a simulator is refused by
name: the oracle row (it replays the simulator), policy evaluation's real arm, and generating data. The
backend is registered like the simulators so that the one lookup (``env_backend_class(config["env"])``) works
for every dataset; every simulator method raises ``NoSimulator``, and ``task_names`` raises
``PlatformUnavailable`` so that the platform never counts among the usable simulators (Table 4's list).

Actions are taken as the imported dataset's own: round-trip consistency's inverse chunk negates every
dimension but the gripper (the last), as for the simulators' delta actions; a dataset whose actions are
absolute positions says so in its manifest (``action_kind``), and the suite that inverts actions refuses it.
"""

from __future__ import annotations

import numpy as np

from harness.envs.base import EnvBackend, StepResult, SimState, TaskSpec
from harness.errors import PlatformUnavailable

RECORDED_ENV = "lerobot"


class NoSimulator(PlatformUnavailable):
    """Something asked a recorded dataset's platform for a simulator."""


def check_invertible(reader, what: str) -> None:
    """Refuse ``what`` (a suite that inverts action chunks) on a recorded dataset whose actions are absolute
    positions: negating them undoes nothing, and the inverse needs the position before the chunk."""
    from harness.errors import ConfigError

    kind = reader.manifest.get("action_kind", "delta")
    if reader.config.get("env") == RECORDED_ENV and kind != "delta":
        raise ConfigError(f"{what}: dataset {reader.root} holds {kind} actions (imported with --action-kind {kind}); "
                          "its inverse chunks are defined for delta actions only")


class RecordedBackend(EnvBackend):
    name = RECORDED_ENV
    third_person_view = ""  # the dataset's first view (``harness.runner.third_person_view``)
    simulates = False
    enable_command = "harness data import --format lerobot PATH"

    def __init__(self, resolution: int | None = None, views=None, **_ignored) -> None:
        self.resolution, self.views = resolution, views

    def _refuse(self, what: str):
        raise NoSimulator(f"{RECORDED_ENV}: recorded robot data has no simulator, so {what} cannot run on it "
                          "(the oracle row, policy evaluation's real arm and data generation need one)")

    def task_names(self) -> list[str]:
        self._refuse("listing its tasks")

    def task_spec(self, task: str) -> TaskSpec:
        self._refuse(f"task {task!r}")

    def view_names(self) -> list[str]:
        return list(self.views or ())

    def reset(self, task: str, seed: int) -> StepResult:
        self._refuse("a simulator reset")

    def step(self, action: np.ndarray) -> StepResult:
        self._refuse("a simulator step")

    def render(self, views) -> dict[str, np.ndarray]:
        self._refuse("rendering")

    def get_state(self) -> SimState:
        self._refuse("reading a simulator state")

    def set_state(self, state: SimState) -> None:
        self._refuse("restoring a simulator state")

    def action_bounds(self, task: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        self._refuse("the action space's bounds")
