import numpy as np
import pytest

from harness.errors import ConfigError
from harness.policies import make_policy, parse_policy_spec
from harness.policies.base import Observation


def test_spec_parsing():
    assert parse_policy_spec("expert") == ("expert", 0.0)
    assert parse_policy_spec("noise-0.5") == ("noise", 0.5)
    assert parse_policy_spec("random-0.75") == ("random", 0.75)
    assert parse_policy_spec("early-release") == ("early-release", 0.0)
    for bad in ("noise", "noise-x", "random-1.5", "expertt", "stall-3"):
        with pytest.raises(ConfigError):
            parse_policy_spec(bad)


def _actions(env, spec, seed, n=60):
    pol = make_policy(spec, env)
    pol.reset("pick-place-v3", seed)
    r = env.reset("pick-place-v3", seed)
    out = []
    for t in range(n):
        a = pol.act(Observation(r.state, step=t), "")
        out.append(a)
        r = env.step(a)
    return pol, np.stack(out)


@pytest.mark.parametrize("spec", ["noise-1.0", "random-0.5", "stall", "early-release"])
def test_suboptimal_policies_are_seeded_and_bounded(env, spec):
    pol, a1 = _actions(env, spec, 4)
    _, a2 = _actions(env, spec, 4)
    _, expert = _actions(env, "expert", 4)
    assert np.array_equal(a1, a2), "an episode is a function of its seed"
    assert np.all(a1 >= -1) and np.all(a1 <= 1)
    assert pol.name == spec
    if spec != "early-release":  # early-release only departs after the gripper has closed for a while
        assert not np.array_equal(a1, expert)


def test_stall_stops_translation(env):
    pol, a = _actions(env, "stall", 2, n=60)
    assert np.all(a[pol.onset:, :3] == 0) and np.any(a[: pol.onset, :3] != 0)
