"""Simulator platforms behind one interface (``EnvBackend``) and one registry.

``make_env("metaworld", resolution=64, views=("corner", "gripperPOV"))`` builds a backend; heavy simulator
modules are imported only when their backend is first made.
"""

from __future__ import annotations

from harness.envs.base import MILESTONES, EnvBackend, SimState, StepResult, TaskSpec
from harness.registry import Registry

#: registry key -> "module:attr" (lazy: importing harness.envs does not import MuJoCo); the same Registry class
#: as the world models', with its own entry-point group for third-party platforms
ENV_BACKENDS: Registry[EnvBackend] = Registry(
    "environment", base_cls=EnvBackend, entry_point_group="harness.envs",
    builtins={"metaworld": "harness.envs.metaworld_backend:MetaWorldBackend",
              "libero": "harness.envs.libero_backend:LiberoBackend",
              "maniskill": "harness.envs.maniskill_backend:ManiSkillBackend",
              # recorded robot data (an imported LeRobot dataset): no simulator (harness/envs/recorded.py)
              "lerobot": "harness.envs.recorded:RecordedBackend"},
)


def env_backend_class(name: str) -> type[EnvBackend]:
    return ENV_BACKENDS.get(name)


def make_env(name: str, **kwargs) -> EnvBackend:
    return env_backend_class(name)(**kwargs)


def usable_platforms() -> list[str]:
    """The registered platforms whose simulator is installed in this environment (``harness doctor`` goes
    further and exercises each one)."""
    from harness.errors import PlatformUnavailable

    usable = []
    for name in ENV_BACKENDS.names():
        if not env_backend_class(name).simulates:  # recorded data: no simulator to use
            continue
        try:
            with make_env(name) as env:
                env.task_names()
        except PlatformUnavailable:
            continue
        usable.append(name)
    return usable


__all__ = ["ENV_BACKENDS", "MILESTONES", "EnvBackend", "SimState", "StepResult", "TaskSpec",
           "env_backend_class", "make_env", "usable_platforms"]
