"""ManiSkill backend (optional extra ``.[maniskill]``, its own venv): determinism, replay, restore, expert, labels.

Skipped with the enabling command as the reason when ManiSkill is not installed.
"""

import importlib.util

import numpy as np
import pytest

from harness.envs import MILESTONES, make_env
from harness.errors import UnknownNameError

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("mani_skill") is None,
    reason='ManiSkill is not installed: pip install -e ".[maniskill]"')

VIEWS = ("base_camera", "hand_camera")


@pytest.fixture(scope="module")
def ms():
    e = make_env("maniskill", resolution=32, views=VIEWS)
    yield e
    e.close()


def _actions(n, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (n, 8)).astype(np.float32)


def _run(env, task, seed, actions):
    env.reset(task, seed)
    states, frames = [], []
    for a in actions:
        env.step(a)
        states.append(env.get_state().physics)
        frames.append(env.render())
    return np.stack(states), frames


def test_tasks_views_and_errors(ms):
    assert set(ms.task_names()) >= {"PickCube-v1", "StackCube-v1", "PushCube-v1", "PegInsertionSide-v1"}
    with pytest.raises(UnknownNameError, match="PickCube-v1"):
        ms.task_spec("PickCub-v1")
    with pytest.raises(UnknownNameError, match="hand_camera"):
        make_env("maniskill", views=("hand_cam",))
    ms.reset("PickCube-v1", 0)
    frames = ms.render()
    for v in VIEWS:
        assert frames[v].shape == (32, 32, 3) and frames[v].dtype == np.uint8 and frames[v].std() > 0


def test_replay_is_exact_and_seeds_differ(ms):
    acts = _actions(12)
    a, fa = _run(ms, "PickCube-v1", 4, acts)
    _run(ms, "PickCube-v1", 5, _actions(5, 1))
    b, fb = _run(ms, "PickCube-v1", 4, acts)
    assert np.array_equal(a, b)
    assert all(np.array_equal(x[v], y[v]) for x, y in zip(fa, fb) for v in VIEWS)
    assert not np.array_equal(ms.reset("PickCube-v1", 4).state, ms.reset("PickCube-v1", 5).state)


def test_state_restore_is_exact(ms):
    acts = _actions(16, 2)
    states, frames = _run(ms, "StackCube-v1", 1, acts)
    ms.reset("StackCube-v1", 1)
    for x in acts[:6]:
        ms.step(x)
    snap = ms.get_state()
    ms.reset("PickCube-v1", 3)
    ms.set_state(snap)
    assert np.array_equal(ms.render()["base_camera"], frames[5]["base_camera"])
    for k, x in enumerate(acts[6:], start=6):
        ms.step(x)
        assert np.array_equal(ms.get_state().physics, states[k]), f"diverged at step {k}"


def test_gripper_convention_positive_closes(ms):
    ms.reset("PickCube-v1", 0)
    close = np.zeros(8, np.float32)
    close[-1] = 1.0
    for _ in range(10):
        r = ms.step(close)
    closed = r.state[7] + r.state[8]  # finger joints
    open_ = close.copy()
    open_[-1] = -1.0
    for _ in range(10):
        r = ms.step(open_)
    assert r.state[7] + r.state[8] > closed + 0.02


def test_expert_succeeds_and_labels_are_exact(ms):
    from harness.data.episode import record_episode
    from harness.policies import make_policy

    rec = record_episode(ms, make_policy("expert", ms), "PickCube-v1", 0, (), 150, success_hold=5)
    assert rec.success and rec.actions.shape[1] == 8
    assert set(np.round(np.unique(rec.progress).astype(float), 6)) == set(MILESTONES)
    assert np.array_equal(rec.progress == 1.0, rec.sim_success)
    stalled = record_episode(ms, make_policy("stall", ms), "PickCube-v1", 0, (), 60, success_hold=5)
    assert not stalled.success and stalled.progress.max() < 1.0


def test_smoke_dataset_and_fidelity_suite_on_maniskill(tmp_path):
    """Generated through the common writer and read by the common reader; the oracle replays it exactly."""
    from harness.results import RunResult
    from harness.runner import run_suite

    run = run_suite("fidelity", models=["oracle", "copy-last"], profile="smoke", env="maniskill",
                    out=tmp_path / "fid", show_progress=False, report=False, say=lambda *_: None)
    result = RunResult.load(run)
    assert result.dataset["env"] == "maniskill" and result.dataset["views"] == list(VIEWS)
    for view in VIEWS:
        assert result.models["oracle"].metrics[f"lpips_{view}"].value == 0.0
        assert result.models["copy-last"].metrics[f"lpips_{view}"].value > 0.0


def test_expert_episode_is_a_function_of_task_and_seed(ms):
    """The planner's env is rebuilt per plan: what ran before in this process does not change an episode."""
    from harness.data.episode import record_episode
    from harness.policies import make_policy

    record_episode(ms, make_policy("expert", ms), "StackCube-v1", 2, (), 40, success_hold=0)
    after = record_episode(ms, make_policy("expert", ms), "PickCube-v1", 1, (), 40, success_hold=0)
    with make_env("maniskill", resolution=32, views=VIEWS) as fresh:
        first = record_episode(fresh, make_policy("expert", fresh), "PickCube-v1", 1, (), 40, success_hold=0)
    assert np.array_equal(after.actions, first.actions) and np.array_equal(after.states, first.states)
