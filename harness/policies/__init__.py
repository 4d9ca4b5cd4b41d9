"""Policies behind one interface, built from spec strings recorded in every episode.

Specs: ``expert``, ``noise-<σ>`` (Gaussian action noise), ``random-<p>`` (random action with probability p),
``stall``, ``early-release``. ``make_policy(spec, env)`` builds one for an environment backend. These read the
simulator's state; the learned image-based policies that the policy-evaluation suites rank are in
``harness.policies.learned`` (ids ``<family>@<updates>``, trained by ``harness.policies.training``).
"""

from __future__ import annotations

from harness.errors import ConfigError
from harness.policies.base import Observation, Policy
from harness.policies.suboptimal import EarlyRelease, GaussianNoise, RandomActions, Stall

#: spec prefix -> (wrapper class or None for the bare expert, whether it takes a numeric parameter)
POLICY_KINDS = {
    "expert": (None, False),
    "noise": (GaussianNoise, True),
    "random": (RandomActions, True),
    "stall": (Stall, False),
    "early-release": (EarlyRelease, False),
}


def parse_policy_spec(spec: str) -> tuple[str, float]:
    """``"noise-0.5"`` -> ``("noise", 0.5)``; ``"stall"`` -> ``("stall", 0.0)``. Raises ``ConfigError``."""
    for kind, (_, takes_value) in POLICY_KINDS.items():
        if takes_value and spec.startswith(kind + "-"):
            try:
                value = float(spec[len(kind) + 1:])
            except ValueError:
                break
            if value < 0 or (kind == "random" and value > 1):
                raise ConfigError(f"policy {spec!r}: {kind} needs a value in "
                                  f"{'[0, 1]' if kind == 'random' else '[0, inf)'}")
            return kind, value
        if not takes_value and spec == kind:
            return kind, 0.0
    raise ConfigError(f"Unknown policy spec {spec!r}; expected one of: expert, noise-<sigma>, random-<p>, "
                      "stall, early-release")


def make_policy(spec: str, env) -> Policy:
    """The policy ``spec`` for backend ``env`` (its expert, wrapped as the spec says)."""
    kind, value = parse_policy_spec(spec)
    expert = env.expert_policy()
    wrapper, takes_value = POLICY_KINDS[kind]
    if wrapper is None:
        return expert
    policy = wrapper(expert, env, value) if takes_value else wrapper(expert, env)
    policy.name = spec  # the id datasets record is the spec as written (and seeds the wrapper's noise)
    return policy


__all__ = ["Observation", "Policy", "POLICY_KINDS", "make_policy", "parse_policy_spec"]
