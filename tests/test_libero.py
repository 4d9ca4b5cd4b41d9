"""LIBERO backend (optional extra ``.[libero]``): determinism, replay, exact restore, expert, progress, data.

Skipped with the enabling command as the reason when LIBERO is not installed.
"""

import importlib.util

import numpy as np
import pytest

from harness.envs import MILESTONES, make_env
from harness.errors import ConfigError, UnknownNameError

pytestmark = pytest.mark.skipif(importlib.util.find_spec("libero") is None,
                                reason='LIBERO is not installed: pip install -e ".[libero]"')

SOUP = "libero_object.pick_up_the_alphabet_soup_and_place_it_in_the_basket"
BUTTER = "libero_object.pick_up_the_butter_and_place_it_in_the_basket"
VIEWS = ("agentview", "robot0_eye_in_hand")


@pytest.fixture(scope="module")
def libero():
    e = make_env("libero", resolution=32, views=VIEWS)
    yield e
    e.close()


def _actions(n, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (n, 7)).astype(np.float32)
    a[:, 3:6] *= 0.2
    return a


def _run(env, task, seed, actions, render=False):
    env.reset(task, seed)
    states, frames = [], []
    for a in actions:
        env.step(a)
        states.append(env.get_state().physics)
        if render:
            frames.append(env.render())
    return np.stack(states), frames


def test_task_names_suites_and_errors(libero):
    tasks = libero.expand_task_names(["libero_object"])
    assert len(tasks) == 10 and SOUP in tasks
    assert libero.expand_task_names([SOUP]) == [SOUP]
    spec = libero.task_spec(SOUP)
    assert spec.instruction == "pick up the alphabet soup and place it in the basket" and spec.family == "pick_place"
    assert libero.task_spec("libero_goal.turn_on_the_stove").family == "other"
    with pytest.raises(UnknownNameError, match="libero_object"):
        libero.task_spec("libero_objekt")
    with pytest.raises(UnknownNameError, match="agentview"):
        make_env("libero", views=("agentveiw",))
    with pytest.raises(ConfigError, match="resolution"):
        make_env("libero", resolution=4)


def test_reset_on_a_reused_env_equals_a_fresh_env(libero):
    """Warm starts, controls and the gripper's command integrator must not leak from one episode to the next."""
    acts = _actions(15)
    a, _ = _run(libero, SOUP, 3, acts)
    _run(libero, SOUP, 4, _actions(10, seed=1))  # another episode in between
    b, _ = _run(libero, SOUP, 3, acts)
    assert np.array_equal(a, b)
    with make_env("libero", resolution=32, views=VIEWS) as fresh:
        c, _ = _run(fresh, SOUP, 3, acts)
    assert np.array_equal(a, c)
    first = libero.reset(SOUP, 0).state
    assert not np.array_equal(first, libero.reset(SOUP, 1).state), "seeds pick different official init states"
    assert np.array_equal(first, libero.reset(SOUP, 50).state), "seed s uses init state s mod 50"


def test_replay_and_state_restore_are_exact(libero):
    acts = _actions(24, seed=2)
    states, frames = _run(libero, SOUP, 2, acts, render=True)
    libero.reset(SOUP, 2)
    for a in acts[:10]:
        libero.step(a)
    snap = libero.get_state()
    libero.reset(BUTTER, 0)  # restoring also brings back the task
    libero.set_state(snap)
    assert np.array_equal(libero.render()["agentview"], frames[9]["agentview"])
    for k, a in enumerate(acts[10:], start=10):
        libero.step(a)
        assert np.array_equal(libero.get_state().physics, states[k]), f"diverged at step {k}"
    assert np.array_equal(libero.render()["robot0_eye_in_hand"], frames[-1]["robot0_eye_in_hand"])


def test_interleaved_sessions_match_continuous_runs(libero):
    """The oracle's pattern: several episodes advanced chunk by chunk through get_state/set_state. Steps with a
    zero rotation delta (a stalled policy) make robosuite keep its previous orientation goal, so the
    controller's goals must travel with the snapshot."""
    runs = {}
    for seed in (0, 1):
        acts = _actions(16, seed=seed)
        acts[8:, 3:6] = 0.0
        runs[seed] = (acts, _run(libero, SOUP, seed, acts)[0])
    sessions = {}
    for seed in runs:
        libero.reset(SOUP, seed)
        sessions[seed] = libero.get_state()
    for k in range(0, 16, 4):
        for seed, (acts, states) in runs.items():
            libero.set_state(sessions[seed])
            for j in range(k, k + 4):
                libero.step(acts[j])
                assert np.array_equal(libero.get_state().physics, states[j]), f"seed {seed} diverged at step {j}"
            sessions[seed] = libero.get_state()


def test_render_shapes(libero):
    libero.reset(SOUP, 0)
    frames = libero.render(["agentview", "robot0_eye_in_hand", "frontview"])
    for v, img in frames.items():
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8 and img.std() > 0, v


def test_action_errors(libero):
    libero.reset(SOUP, 0)
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        libero.step(np.zeros(4))
    with pytest.raises(ValueError, match="non-finite"):
        libero.step(np.array([0, 0, np.nan, 0, 0, 0, 0]))
    inv = libero.inverse_action(np.array([0.1, -0.2, 0.3, 0.1, 0.2, 0.3, 1.0]))
    assert np.allclose(inv, [-0.1, 0.2, -0.3, -0.1, -0.2, -0.3, 1.0])


def test_expert_succeeds_and_progress_is_exact(libero):
    """The scripted expert solves a seed; labels pass every milestone and are 1.0 exactly at success."""
    from harness.data.episode import record_episode
    from harness.policies import make_policy

    spec = libero.task_spec(BUTTER)
    rec = record_episode(libero, make_policy("expert", libero), BUTTER, 0, (), spec.max_steps, success_hold=5)
    assert rec.success
    assert set(np.round(np.unique(rec.progress).astype(float), 6)) == set(MILESTONES)
    assert np.array_equal(rec.progress == 1.0, rec.sim_success)
    first = {m: int(np.argmax(rec.progress >= m)) for m in MILESTONES[1:]}
    assert list(first.values()) == sorted(first.values()), f"milestones out of order: {first}"
    assert rec.progress[0] == 0.0 and rec.actions.shape[1] == 7


def test_a_stalled_expert_fails_and_never_reaches_one(libero):
    from harness.data.episode import record_episode
    from harness.policies import make_policy

    rec = record_episode(libero, make_policy("stall", libero), SOUP, 0, (), 120, success_hold=5)
    assert not rec.success and rec.progress.max() < 1.0


def test_expert_coverage_is_checked_before_generation(tmp_path):
    from harness.config import data_config_for, load_profile
    from harness.data.generate import generate_dataset

    cfg = data_config_for(load_profile("smoke"), env="libero", tasks=("libero_goal.turn_on_the_stove",))
    with pytest.raises(ConfigError, match="does not cover"):
        generate_dataset(cfg, tmp_path / "ds", show_progress=False)


def test_platform_defaults_and_suite_expansion():
    from harness.config import data_config_for, load_profile

    quick = load_profile("quick")
    cfg = data_config_for(quick, env="libero")
    assert cfg.env == "libero" and cfg.views == VIEWS and len(cfg.tasks) == 10  # [platforms.libero]: LIBERO-Object
    assert data_config_for(quick, env="libero", tasks=tuple(cfg.tasks)).recipe_hash() == cfg.recipe_hash()
    assert data_config_for(quick) == quick.data  # the profile's own platform is untouched


def test_generated_dataset_is_read_by_the_common_reader(tmp_path):
    """A LIBERO dataset goes through the same writer, manifest and reader as Meta-World's."""
    from harness.config import data_config_for, load_profile
    from harness.data.generate import generate_dataset
    from harness.data.reader import DatasetReader

    cfg = data_config_for(load_profile("smoke"), env="libero", tasks=(BUTTER,), episodes_per_task=2,
                          resolution=32, workers=1, failure_share=0.5, failure_policies=("stall",), max_steps=60)
    manifest = generate_dataset(cfg, tmp_path / "ds", show_progress=False)
    assert manifest["episodes"] == 2
    reader = DatasetReader(tmp_path / "ds", verify=True)
    assert reader.views == VIEWS
    ep = reader.load_episode(reader.episodes()[0])
    assert ep.frames["agentview"].shape[1:] == (32, 32, 3) and ep.actions.shape[1] == 7
    assert ep.frames["agentview"].shape[0] == ep.actions.shape[0] + 1


# The slow variant trains dworldeval on both platforms from the smoke profile's LIBERO data (about 5 min on 2
# cores); the default one runs the reference rows on two short LIBERO episodes (both go to the test split).
@pytest.mark.parametrize("models, episodes", [
    pytest.param(("oracle", "copy-last"), dict(episodes_per_task=2, max_steps=40), id="reference-rows"),
    pytest.param(("oracle", "copy-last", "dworldeval"), {}, marks=pytest.mark.slow, id="with-dworldeval")])
def test_fidelity_runs_over_metaworld_and_libero(models, episodes, tmp_path):
    """`harness run --suite fidelity` over the platforms present: every suite input comes from the common
    dataset reader, the oracle is the floor on both platforms, one Table 4 groups the platforms; the trainable
    model (slow variant) trains on LIBERO's 7-dim actions and views unchanged."""
    import dataclasses

    from harness.config import load_profile
    from harness.results import RunResult
    from harness.runner import run_over_platforms
    from reports import build_report
    from harness.results import platform_runs
    from reports.tables import fidelity_tables_over

    smoke = load_profile("smoke")
    profile = dataclasses.replace(smoke, platforms={**smoke.platforms,
                                                    "libero": {**smoke.platforms["libero"], **episodes}})
    run = run_over_platforms("fidelity", ["metaworld", "libero"], profile=profile, models=list(models),
                             out=tmp_path / "fid", show_progress=False, say=lambda *_: None)
    for d in platform_runs(run):  # as `harness run` does: each platform's report, then the one over them
        build_report(d)
    build_report(run)
    results = [RunResult.load(d) for d in platform_runs(run)]
    assert [r.dataset["env"] for r in results] == ["metaworld", "libero"]
    lib = results[1]
    for view in VIEWS:
        assert lib.models["oracle"].metrics[f"lpips_{view}"].value == 0.0
        assert lib.models["copy-last"].metrics[f"lpips_{view}"].value > 0.0
        if "dworldeval" in models:
            assert np.isfinite(lib.models["dworldeval"].metrics[f"lpips_{view}"].value)
    table = fidelity_tables_over(results)[0]
    assert len(table.groups) == 2
    assert (run / "report" / "report.html").exists() and (run / "libero" / "report" / "report.html").exists()
    with pytest.raises(ConfigError, match=r"no table over platforms .*compare platforms: fidelity\)"):
        run_over_platforms("controllability", ["metaworld", "libero"], profile="smoke", out=tmp_path / "c")


def test_open_simulators_are_bounded_and_reopen_identically(libero, monkeypatch):
    import harness.envs.libero_backend as lb

    monkeypatch.setattr(lb, "MAX_OPEN_TASKS", 3)
    tasks = libero.expand_task_names(["libero_object"])[:4]
    first = libero.reset(tasks[0], 2).state
    for t in tasks[1:]:
        libero.reset(t, 0)
    assert len(libero._envs) <= 3 and tasks[0] not in libero._envs
    assert np.array_equal(libero.reset(tasks[0], 2).state, first)
