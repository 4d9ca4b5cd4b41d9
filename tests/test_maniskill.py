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
BIMANUAL = "TwoRobotStackCube-v1"  # two arms, 16-dimensional actions, a wrist camera per arm
BIMANUAL_VIEWS = ("base_camera", "hand_camera", "right_hand_camera")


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


def _check_restore(env, task, seed, acts, split, other, view):
    """Snapshot after ``split`` steps, reset elsewhere (``other``: task, seed), restore: the frame and every
    later state equal a continuous run's."""
    states, frames = _run(env, task, seed, acts)
    env.reset(task, seed)
    for x in acts[:split]:
        env.step(x)
    snap = env.get_state()
    env.reset(*other)
    env.set_state(snap)
    assert np.array_equal(env.render()[view], frames[split - 1][view])
    for k, x in enumerate(acts[split:], start=split):
        env.step(x)
        assert np.array_equal(env.get_state().physics, states[k]), f"diverged at step {k}"


def test_state_restore_is_exact(ms):
    _check_restore(ms, "StackCube-v1", 1, _actions(16, 2), 6, ("PickCube-v1", 3), "base_camera")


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


def test_smoke_datasets_and_table_4_over_maniskill_and_its_bimanual_dataset(tmp_path):
    """Both datasets (8- and 16-dim actions, two and three views) go through the common writer, reader, suite
    and report; the bimanual one is the smoke profile's ``[platforms.maniskill-bimanual]``, its own row group."""
    import dataclasses

    from harness.config import load_profile
    from harness.results import RunResult
    from harness.runner import run_over_platforms
    from reports import build_report, to_markdown
    from harness.results import platform_runs
    from reports.tables import fidelity_tables_over

    # episodes cut to 24 steps (6 chunks): the reference rows need no more, and SAPIEN steps slowly on 2 cores
    smoke = load_profile("smoke")
    profile = dataclasses.replace(smoke, platforms={name: {**table, "max_steps": 24} if name.startswith("maniskill")
                                                    else table for name, table in smoke.platforms.items()})
    run = run_over_platforms("fidelity", ["maniskill", "maniskill-bimanual"], profile=profile, out=tmp_path / "fid",
                             models=["oracle", "copy-last"], show_progress=False, say=lambda *_: None)
    for d in platform_runs(run):  # as `harness run` does: each platform's report, then the one over them
        build_report(d)
    build_report(run)
    single, bimanual = (RunResult.load(d) for d in platform_runs(run))
    assert single.dataset["env"] == bimanual.dataset["env"] == "maniskill"
    assert single.dataset["views"] == list(VIEWS) and bimanual.dataset["views"] == list(BIMANUAL_VIEWS)
    for result, views in ((single, VIEWS), (bimanual, BIMANUAL_VIEWS)):
        for view in views:
            assert result.models["oracle"].metrics[f"lpips_{view}"].value == 0.0
            assert result.models["copy-last"].metrics[f"lpips_{view}"].value > 0.0
    table = to_markdown(fidelity_tables_over([single, bimanual])[0])
    assert "| maniskill " in table and "| maniskill-bimanual " in table and "right_hand_camera" in table
    assert (run / "report" / "report.html").exists()


def test_expert_episode_is_a_function_of_task_and_seed(ms):
    """The planner's env is rebuilt per plan: what ran before in this process does not change an episode."""
    from harness.data.episode import record_episode
    from harness.policies import make_policy

    record_episode(ms, make_policy("expert", ms), "StackCube-v1", 2, (), 40, success_hold=0)
    after = record_episode(ms, make_policy("expert", ms), "PickCube-v1", 1, (), 40, success_hold=0)
    with make_env("maniskill", resolution=32, views=VIEWS) as fresh:
        first = record_episode(fresh, make_policy("expert", fresh), "PickCube-v1", 1, (), 40, success_hold=0)
    assert np.array_equal(after.actions, first.actions) and np.array_equal(after.states, first.states)


# ---- the bimanual task: two arms, 16-dimensional actions, a wrist camera per arm -------------------------------


@pytest.fixture(scope="module")
def ms2():
    e = make_env("maniskill", resolution=32, views=BIMANUAL_VIEWS)
    yield e
    e.close()


def test_bimanual_task_has_two_arms_and_a_wrist_camera_each(ms, ms2):
    from harness.errors import ConfigError

    assert len(ms2.action_bounds(BIMANUAL)[0]) == 16 and len(ms2.action_bounds("PickCube-v1")[0]) == 8
    assert ms2.gripper_dims(16) == (7, 15) and ms2.gripper_dims(8) == (7,)
    assert "right_hand_camera" in ms2.task_view_names(BIMANUAL)
    assert "right_hand_camera" not in ms2.task_view_names("PickCube-v1")
    with pytest.raises(ConfigError, match="right_hand_camera"):
        ms2.reset("PickCube-v1", 0)  # a single-arm task has no second wrist camera
    r = ms2.reset(BIMANUAL, 0)
    with pytest.raises(ValueError, match=r"\(16,\)"):
        ms2.step(np.zeros(8, np.float32))
    frames = ms2.render()
    assert all(frames[v].shape == (32, 32, 3) and frames[v].std() > 0 for v in BIMANUAL_VIEWS)
    assert not np.array_equal(frames["hand_camera"], frames["right_hand_camera"])
    # each arm's gripper dimension drives that arm's fingers only (state: left qpos 0..8, right qpos 9..17)
    left0, right0 = r.state[7] + r.state[8], r.state[16] + r.state[17]
    close_left = np.zeros(16, np.float32)
    close_left[7], close_left[15] = 1.0, -1.0  # ManiSkill's gripper targets are absolute: -1 (open) holds it open
    for _ in range(10):
        r = ms2.step(close_left)
    assert r.state[7] + r.state[8] < left0 - 0.02 and abs(r.state[16] + r.state[17] - right0) < 1e-3
    # the round-trip inverse keeps both gripper commands and negates every joint delta
    a = np.linspace(-0.8, 0.8, 16).astype(np.float32)
    inv = ms2.inverse_action(a)
    assert inv[7] == a[7] and inv[15] == a[15] and np.allclose(np.delete(inv, [7, 15]), -np.delete(a, [7, 15]))


def test_bimanual_replay_and_restore_are_exact(ms2):
    acts = np.random.default_rng(3).uniform(-1, 1, (10, 16)).astype(np.float32)
    _check_restore(ms2, BIMANUAL, 2, acts, 4, (BIMANUAL, 7), "right_hand_camera")


def test_bimanual_expert_succeeds_through_the_milestones_in_order(ms2):
    from harness.data.episode import record_episode
    from harness.policies import make_policy

    spec = ms2.task_spec(BIMANUAL)
    rec = record_episode(ms2, make_policy("expert", ms2), BIMANUAL, 0, (), spec.max_steps, success_hold=3)
    assert rec.success and rec.actions.shape[1] == 16
    first = [int(np.argmax(rec.progress == m)) for m in MILESTONES[1:]]
    assert all(np.any(rec.progress == m) for m in MILESTONES[1:]) and first == sorted(first), first
    assert np.array_equal(rec.progress == 1.0, rec.sim_success)
    stalled = record_episode(ms2, make_policy("stall", ms2), BIMANUAL, 0, (), 120, success_hold=3)
    assert not stalled.success and stalled.progress.max() < 1.0
    released = record_episode(ms2, make_policy("early-release", ms2), BIMANUAL, 0, (), 120, success_hold=3)
    assert not released.success
    # both arms' grippers close, and each opens for good a few steps later
    for g in (7, 15):
        closed_at = int(np.argmax(released.actions[:, g] > 0))
        assert released.actions[closed_at, g] > 0 and np.all(released.actions[closed_at + 20:, g] == -1.0)


def test_a_dataset_holds_one_action_width_and_only_views_its_tasks_have(tmp_path):
    from harness.config import data_config_for, load_profile
    from harness.data.generate import validate_config
    from harness.errors import ConfigError

    smoke = load_profile("smoke")
    with pytest.raises(ConfigError, match="one action width"):
        validate_config(data_config_for(smoke, env="maniskill", tasks=("PickCube-v1", BIMANUAL)))
    with pytest.raises(ConfigError, match="right_hand_camera"):
        validate_config(data_config_for(smoke, env="maniskill", views=BIMANUAL_VIEWS))
    validate_config(data_config_for(smoke, env="maniskill", tasks=(BIMANUAL,), views=BIMANUAL_VIEWS))


def test_the_oracle_keeps_one_simulator_per_session_where_restores_replay(ms):
    """ManiSkill restores by replaying from the reset, so interleaved sessions on one simulator would replay
    their whole history at every chunk; the oracle gives each session its own and matches a continuous run."""
    from adapters.oracle import OracleAdapter
    from harness.world_model import EpisodeContext, RolloutStart

    acts = _actions(8, 5).reshape(2, 4, 8)
    seeds = (1, 2)
    oracle = OracleAdapter()
    first = {v: np.zeros((2, 32, 32, 3), np.uint8) for v in VIEWS}
    oracle.start(RolloutStart(session_ids=["a", "b"], frames=first, instructions=["", ""], chunk=4,
                              context=[EpisodeContext(f"e{s}", "maniskill", "PickCube-v1", s) for s in seeds]))
    assert len({id(e) for e in oracle._slots}) == 2
    out = [oracle.step(np.stack([acts[k], acts[k]])) for k in range(2)]
    oracle.close()
    for i, seed in enumerate(seeds):
        _, frames = _run(ms, "PickCube-v1", seed, acts.reshape(8, 8))
        for k in range(2):
            assert np.array_equal(out[k].frames["base_camera"][i], frames[4 * k + 3]["base_camera"])
