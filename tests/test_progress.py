"""Progress labels: 1.0 exactly at simulator success, milestones in order on expert episodes."""

import numpy as np
import pytest

from harness.data.episode import record_episode
from harness.envs import MILESTONES, make_env
from harness.policies import make_policy

TASKS = ["reach-v3", "push-v3", "pick-place-v3", "drawer-open-v3", "drawer-close-v3", "button-press-topdown-v3",
         "door-open-v3", "window-open-v3", "plate-slide-v3", "peg-insert-side-v3"]


def _labels(env, task, seed, policy):
    """Progress labels and success flags of one episode, without rendering (fast)."""
    rec = record_episode(env, make_policy(policy, env), task, seed, (), env.task_spec(task).max_steps, 10)
    # stored as float32; the milestones are tenths, so rounding recovers the exact Python values
    return np.round(rec.progress.astype(np.float64), 1), rec.sim_success


@pytest.fixture(scope="module")
def menv():
    e = make_env("metaworld", resolution=16, views=("corner",))
    yield e
    e.close()


@pytest.mark.parametrize("task", TASKS)
def test_expert_labels_pass_milestones_in_order(menv, task, record_property):
    labels, flags = _labels(menv, task, seed=0, policy="expert")
    assert set(labels.tolist()) <= set(MILESTONES)
    assert np.array_equal(labels == 1.0, flags), "label 1.0 exactly when the simulator reports success"
    assert flags[-1] and labels[-1] == 1.0, f"the {task} expert should succeed on seed 0"
    first_visit = [float(v) for k, v in enumerate(labels) if v not in labels[:k]]
    assert first_visit == sorted(first_visit), f"milestones reached out of order: {first_visit}"
    assert len(first_visit) >= 3, f"an expert episode should pass intermediate milestones: {first_visit}"
    fallback = float(np.mean(np.diff(labels) < 0))
    record_property("fallback_share", fallback)
    assert fallback <= 0.05, f"{task}: labels fall back on {fallback:.1%} of steps"


@pytest.mark.parametrize("task", ["pick-place-v3", "drawer-open-v3"])
def test_failure_episode_never_labelled_success(menv, task):
    labels, flags = _labels(menv, task, seed=1, policy="stall")
    assert not flags.any() and labels.max() < 1.0


def test_recorded_episode_success_agrees_with_labels(menv):
    for policy in ("expert", "stall"):
        rec = record_episode(menv, make_policy(policy, menv), "reach-v3", 2, ("corner",), 100, 5)
        assert rec.success == bool(rec.sim_success[-1]) == (rec.progress[-1] == 1.0)
        assert rec.frames["corner"].shape[0] == rec.actions.shape[0] + 1 == rec.progress.shape[0]
