"""Simulator platforms behind one interface (``EnvBackend``) and one registry.

``make_env("metaworld", resolution=64, views=("corner", "gripperPOV"))`` builds a backend; heavy simulator
modules are imported only when their backend is first made.
"""

from __future__ import annotations

import importlib

from harness.envs.base import MILESTONES, EnvBackend, SimState, StepResult, TaskSpec
from harness.errors import did_you_mean

#: registry key -> "module:attr" (lazy: importing harness.envs does not import MuJoCo)
ENV_BACKENDS: dict[str, str] = {
    "metaworld": "harness.envs.metaworld_backend:MetaWorldBackend",
}


def env_backend_class(name: str) -> type[EnvBackend]:
    if name not in ENV_BACKENDS:
        raise did_you_mean(name, ENV_BACKENDS, "environment")
    module, attr = ENV_BACKENDS[name].split(":")
    return getattr(importlib.import_module(module), attr)


def make_env(name: str, **kwargs) -> EnvBackend:
    return env_backend_class(name)(**kwargs)


__all__ = ["ENV_BACKENDS", "MILESTONES", "EnvBackend", "SimState", "StepResult", "TaskSpec",
           "env_backend_class", "make_env"]
