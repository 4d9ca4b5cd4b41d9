"""Policy evaluation through imagination: learned policies, the simulator's verdicts, closed loop, replay, resume.

On the smoke dataset (two tasks) with the smoke [policies] table: toy policies that train in seconds. The oracle
is the world model whose imagined success must equal the simulator's episode by episode (its r is the ceiling
of every ranking); copy-last never moves, so the judge sees the first frame only.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from harness.errors import ConfigError
from harness.results import EXECUTION_METRICS


@pytest.fixture(scope="module")
def trained(suite_dataset, smoke_profile):
    from harness.data.reader import DatasetReader
    from harness.policies.learned import policy_root, trained_policy_ids
    from harness.policies.training import train_policies

    reader = DatasetReader(suite_dataset)
    summary = train_policies(smoke_profile, reader, show_progress=False, say=lambda *_: None)
    root = policy_root(smoke_profile.name, reader.recipe_hash)
    return reader, root, trained_policy_ids(root), summary


def test_family_is_trained_saved_and_acts_deterministically(trained, smoke_profile):
    from harness.policies.learned import load_policy

    reader, root, ids, summary = trained
    assert ids == ["alexnet-mlp@40", "bc-cnn@20", "bc-cnn@80", "bc-cnn-seed1@40", "bc-cnn-small@80"]
    # an independent run: its own seed, recorded in its policy.json
    from harness.policies.learned import read_policy_meta
    from harness.suites.policy_eval import policy_run

    assert read_policy_meta(root / "bc-cnn-seed1@40")["seed"] == 1 and read_policy_meta(root / "bc-cnn@20")["seed"] == 0
    assert len({policy_run(p) for p in ids}) == 4  # bc-cnn's two snapshots are one run
    # (the smoke split has one expert train episode a task, so half of them is still one a task)
    assert summary["bc-cnn-small"]["demonstrations"] <= summary["bc-cnn"]["demonstrations"]
    ep = reader.load_episode(reader.episodes(split="test")[0], views=("corner",))
    frames = {"corner": np.stack([ep.frames["corner"][0], ep.frames["corner"][-1]])}
    chunks = {}
    for pid in ids:
        policy = load_policy(root / pid)
        a = policy.act_batch(frames, [ep.instruction] * 2)
        assert a.shape == (2, smoke_profile.eval.chunk, 4) and a.dtype == np.float32
        assert np.all(np.abs(a) <= 1.0)
        np.testing.assert_array_equal(a, load_policy(root / pid).act_batch(frames, [ep.instruction] * 2))
        chunks[pid] = a
    # snapshots of one training differ (the policy moved between them), and so do the architectures
    assert not np.allclose(chunks["bc-cnn@20"], chunks["bc-cnn@80"])
    assert not np.allclose(chunks["bc-cnn@80"], chunks["alexnet-mlp@40"])
    with pytest.raises(ConfigError, match="unknown instruction"):
        load_policy(root / ids[0]).act_batch(frames, ["fly to the moon"] * 2)


def test_finished_training_is_reused_and_other_settings_refused(trained, smoke_profile):
    import dataclasses

    from harness.errors import CheckpointError
    from harness.policies.training import train_policies

    reader, root, ids, _ = trained
    said = []
    train_policies(smoke_profile, reader, show_progress=False, say=said.append)
    assert all("already trained" in s for s in said) and len(said) == 4
    other = dataclasses.replace(smoke_profile, policies=dataclasses.replace(smoke_profile.policies, hidden=32))
    with pytest.raises(CheckpointError, match="hidden"):
        train_policies(other, reader, show_progress=False, say=lambda *_: None)
    # a seed family's own snapshots are checked too (the seed-0 families are not concerned by them)
    other = dataclasses.replace(smoke_profile, policies=dataclasses.replace(smoke_profile.policies,
                                                                            seed_snapshots=(60,)))
    with pytest.raises(CheckpointError, match=r"bc-cnn-seed1.*seed_snapshots: \[40\] -> \[60\]"):
        train_policies(other, reader, show_progress=False, say=lambda *_: None)


def test_families_trained_in_processes_are_the_ones_trained_one_after_another(trained, smoke_profile, tmp_path):
    """``[policies] workers = 2``: the families train at once, each in a spawned process, and save bitwise the
    weights of the serial training (a family's updates depend on its seed and data alone)."""
    import dataclasses

    from safetensors.numpy import load_file

    from harness.policies.learned import WEIGHTS, trained_policy_ids
    from harness.policies.training import train_policies

    reader, root, ids, summary = trained
    two = dataclasses.replace(smoke_profile, policies=dataclasses.replace(smoke_profile.policies, workers=2))
    said = []
    parallel = train_policies(two, reader, show_progress=False, say=said.append, root=tmp_path)
    assert any("on 2 processes" in s for s in said), said
    assert list(parallel) == list(summary) and trained_policy_ids(tmp_path) == ids
    for pid in ids:
        a, b = load_file(root / pid / f"{WEIGHTS}.safetensors"), load_file(tmp_path / pid / f"{WEIGHTS}.safetensors")
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{pid}: {k}")
    # finished here, they are reused whatever the worker count (it is not part of what a policy is)
    said.clear()
    train_policies(smoke_profile, reader, show_progress=False, say=said.append, root=tmp_path)
    assert len(said) == len(summary) and all("already trained" in s for s in said)
    with pytest.raises(ConfigError, match="policies config: workers must be an integer >= 1, got 0"):
        dataclasses.replace(smoke_profile.policies, workers=0)


def test_a_family_that_fails_in_its_process_is_named_and_the_others_are_kept(trained, smoke_profile, tmp_path):
    """A family whose resumable state is unreadable fails in its own process; the others train and stay, and the
    error names it. Its recorded values are checked before anything trains (a changed key is said at once), and a
    family another process is training is refused by name."""
    import dataclasses
    import fcntl

    from harness.errors import CheckpointError
    from harness.policies.learned import WEIGHTS
    from harness.policies.training import COMPLETE, LOCK, TRAIN_DIR, train_policies

    reader, root, ids, summary = trained
    two = dataclasses.replace(smoke_profile, policies=dataclasses.replace(smoke_profile.policies, workers=2))
    broken = tmp_path / TRAIN_DIR / "bc-cnn-small"
    broken.mkdir(parents=True)
    (broken / "train_config.json").write_text(json.dumps(two.policies.to_json()))
    (broken / f"{WEIGHTS}.json").write_text(json.dumps({"step": 40, "seconds": 1.0}))
    (broken / f"{WEIGHTS}.safetensors").write_bytes(b"not a safetensors file")
    (broken / f"{WEIGHTS}.optim.safetensors").write_bytes(b"not one either")
    others = sorted(set(summary) - {"bc-cnn-small"})
    with pytest.raises(CheckpointError, match=rf"bc-cnn-small: CheckpointError: .*trained and kept: "
                                              rf"{', '.join(others)}"):
        train_policies(two, reader, show_progress=False, say=lambda *_: None, root=tmp_path)
    assert all((tmp_path / TRAIN_DIR / f / COMPLETE).is_file() for f in others)
    assert not (broken / COMPLETE).is_file()
    # a changed value of the unfinished family is refused before any training
    (broken / "train_config.json").write_text(json.dumps({**two.policies.to_json(), "hidden": 7}))
    with pytest.raises(CheckpointError, match="hidden"):
        train_policies(two, reader, show_progress=False, say=lambda *_: None, root=tmp_path)
    # a family whose folder another process holds is refused by name
    with open(broken / LOCK, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        (broken / "train_config.json").write_text(json.dumps(two.policies.to_json()))
        with pytest.raises(CheckpointError, match="another process is training the policy family bc-cnn-small"):
            train_policies(smoke_profile, reader, show_progress=False, say=lambda *_: None, root=tmp_path)


def test_extra_demonstrations_recorded_on_processes_are_those_recorded_in_one(suite_dataset, smoke_profile,
                                                                              tmp_path):
    import dataclasses

    from harness.data.reader import DatasetReader
    from harness.policies.training import extra_demonstrations

    reader = DatasetReader(suite_dataset)
    recorded = {}
    for workers in (1, 2):
        cfg = dataclasses.replace(smoke_profile.policies, extra_demonstrations_per_task=1, workers=workers)
        said = []
        recorded[workers] = extra_demonstrations(cfg, reader, tmp_path / str(workers), said.append)
        assert len(said) == 1 and ("on 2 processes" in said[0]) == (workers == 2), said
    one, two = recorded[1], recorded[2]
    assert [d.task for d in one] == sorted({r.task for r in reader.episodes()}) == [d.task for d in two]
    for a, b in zip(one, two):
        assert a.instruction == b.instruction
        np.testing.assert_array_equal(a.actions, b.actions)
        for v in smoke_profile.policies.views:
            np.testing.assert_array_equal(a.frames[v], b.frames[v])


def _run(suite, tmp_path, profile, dataset, **kw):
    from harness.policy_eval.runner import run_policy_suite

    return run_policy_suite(suite, profile=profile, dataset=dataset, out=tmp_path / suite,
                            show_progress=False, say=lambda *_: None, **kw)


def _records(run_dir):
    return [json.loads(line) for line in (run_dir / "episodes.jsonl").read_text().splitlines()]


def test_closed_loop_oracle_equals_the_simulator(trained, smoke_profile, suite_dataset, tmp_path):
    from harness.results import RunResult

    reader, root, ids, _ = trained
    run = _run("policy-eval", tmp_path, smoke_profile, suite_dataset, models=["oracle", "copy-last"], policies=ids)
    recs = _records(run)
    oracle = [r for r in recs if r["model"] == "oracle"]
    # 2 tasks x 2 test seeds for every policy
    assert len(oracle) == 4 * len(ids)
    assert all(r["imagined_success"] == r["success"] for r in oracle)
    assert {r["success_judge"] for r in oracle} == {"own success output"}
    # the closed loop on the oracle is the simulator run itself: the same progress after every chunk (so the
    # policy saw the same frames and took the same actions), and a policy that moves things gets somewhere
    assert all(r["progress"] == r["real_progress"] for r in oracle)
    assert any(max(r["real_progress"]) > 0 for r in oracle)
    copy_last = [r for r in recs if r["model"] == "copy-last"]
    assert {r["success_judge"] for r in copy_last} == {"classifier (corner)"}
    # one common judge for every model: the oracle's rollouts are judged too, beside its own verdict
    assert all(r["common_judge"] == "classifier (corner)" and isinstance(r["common_judge_success"], bool)
               for r in recs)
    assert all(r["common_judge_success"] == r["imagined_success"] for r in copy_last)
    # copy-last imagines the first frame whatever the policy does: one verdict per episode, the same for all
    by_episode = {}
    for r in copy_last:
        by_episode.setdefault(r["episode"], set()).add(r["imagined_success"])
    assert all(len(v) == 1 for v in by_episode.values())
    res = RunResult.load(run)
    om = res.models["oracle"].metrics
    for pid in ids:
        assert om[f"real_success_{pid}"].value == om[f"imagined_success_{pid}"].value
    assert np.isnan(res.models["copy-last"].metrics["pearson_r"].value)  # constant imagined rates: undefined
    assert res.models["oracle"].progress_judge == "own success output"
    # the oracle's dynamics are the simulator's, so the common judge is measured on its closed-loop frames against
    # each rollout's own flag; copy-last's rollouts have no known truth, so it gets no such entries
    judged = [(r["imagined_success"], r["common_judge_success"], r["progress"][-1]) for r in oracle]
    assert om["judge_accuracy"].labels["truth"] == "simulator"
    assert om["judge_accuracy"].value == pytest.approx(np.mean([a == b for a, b, _ in judged]))
    assert om["judge_accuracy"].n == len(oracle)
    true_failures = [(said, final) for truth, said, final in judged if not truth]
    fp = om["final_progress_false_positive"]
    assert fp.n == sum(said for said, _ in true_failures)
    said_finals = [final for said, final in true_failures if said]
    assert (fp.value == pytest.approx(np.mean(said_finals))) if said_finals else math.isnan(fp.value)
    assert om["final_progress_true_negative"].n == sum(not said for said, _ in true_failures)
    assert not any(k.startswith(("judge_", "final_progress_")) for k in res.models["copy-last"].metrics)
    assert set(res.policies) == set(ids)
    # every imagined rollout's actions and final frame are kept in the run directory; the oracle's equal the
    # simulator's bitwise (the exact oracle: batch-invariant policies)
    from harness.policy_eval.runner import (_episodes, evaluation_setting, imagined_dir, policy_identity,
                                            read_episode_npz, real_store_dir)

    episodes = _episodes(reader, reader.config["env"], smoke_profile.policies, smoke_profile.eval.chunk)
    setting = evaluation_setting(reader, reader.config["env"], smoke_profile.eval.chunk, episodes)
    for pid in ids:
        store = real_store_dir(policy_identity(pid, str(root / pid)), setting)
        for e in episodes:
            real_arrays = read_episode_npz(store, e.key)
            oracle_arrays = read_episode_npz(imagined_dir(run, "oracle", pid), e.key)
            np.testing.assert_array_equal(oracle_arrays["actions"], real_arrays["actions"])
            np.testing.assert_array_equal(oracle_arrays["final_frame"], real_arrays["final_frame"])
            assert read_episode_npz(imagined_dir(run, "copy-last", pid), e.key)["actions"].shape == \
                real_arrays["actions"].shape


def test_replay_of_state_based_policies_and_resume(trained, smoke_profile, suite_dataset, tmp_path):
    from harness.results import RunResult

    policies = ["expert", "stall", "noise-1.5"]
    run = _run("policy-replay", tmp_path, smoke_profile, suite_dataset, models=["oracle"], policies=policies)
    res = RunResult.load(run)
    m = res.models["oracle"].metrics
    assert m["replay_accuracy"].value == 1.0
    assert m["real_success_expert"].value > m["real_success_stall"].value  # the expert succeeds, stalling does not
    assert m["pearson_r"].value == pytest.approx(1.0)
    assert m["mmrv"].value == 0.0
    n = sum(v.value for k, v in m.items() if k.startswith("confusion_"))
    assert n == 4 * len(policies)
    assert m["confusion_real-success_imagined-failure"].value == 0

    # a killed run: keep the first job's records and half of the second's, run again: the same results, the
    # finished job not redone, the torn one completed without duplicates
    lines = (run / "episodes.jsonl").read_text().splitlines()
    jobs = list(dict.fromkeys(json.loads(line)["job"] for line in lines))
    second = [line for line in lines if json.loads(line)["job"] == jobs[1]]
    kept = [line for line in lines if json.loads(line)["job"] == jobs[0]] + second[:len(second) // 2]
    (run / "episodes.jsonl").write_text("\n".join(kept) + "\n")
    again = RunResult.load(_run("policy-replay", tmp_path, smoke_profile, suite_dataset, models=["oracle"],
                                policies=policies))
    assert again.models["oracle"].metrics["replay_accuracy"].value == 1.0
    recs = _records(run)
    assert len(recs) == len(lines) and recs[:len(kept)] == [json.loads(k) for k in kept]
    assert len({(r["model"], r["key"]) for r in recs}) == len(recs)
    assert {k: v.value for k, v in again.models["oracle"].metrics.items() if k not in EXECUTION_METRICS} == \
        {k: v.value for k, v in m.items() if k not in EXECUTION_METRICS}


def test_closed_loop_refuses_state_based_policies_and_unknown_ids(trained, smoke_profile, suite_dataset, tmp_path):
    with pytest.raises(ConfigError, match="cannot act on imagined frames"):
        _run("policy-eval", tmp_path, smoke_profile, suite_dataset, models=["oracle"], policies=["expert", "stall"])
    with pytest.raises(ConfigError, match="no such trained policy"):
        _run("policy-eval", tmp_path, smoke_profile, suite_dataset, models=["oracle"],
             policies=["bc-cnn@20", "bc-cnn@999"])
    with pytest.raises(ConfigError, match="at least 2 policies"):
        _run("policy-eval", tmp_path, smoke_profile, suite_dataset, models=["oracle"], policies=["bc-cnn@20"])


def test_progress_suite_runs_models_with_progress_only(trained, smoke_profile, suite_dataset, tmp_path):
    from harness.results import RunResult

    reader, root, ids, _ = trained
    run = _run("progress", tmp_path, smoke_profile, suite_dataset, policies=ids[:2])
    res = RunResult.load(run)
    assert "oracle" in res.models and "copy-last" not in res.models
    assert "progress output" in res.skipped_models.get("copy-last", "")
    recs = [r for r in _records(run) if r["model"] == "oracle"]
    # the oracle's progress is the simulator's label after every chunk
    assert all(r["progress"] == r["real_progress"] for r in recs)


def test_oracle_closed_loop_acts_bitwise_as_the_simulator_run(trained, smoke_profile, suite_dataset):
    """The exact oracle: a learned policy acting for a batch of 8 imagined sessions takes, chunk for chunk, the
    very actions it took alone in the simulator (its inference is batch-invariant), so the oracle's imagined
    success is the real one by construction, not up to rounding."""
    from harness.policy_eval.episodes import CLOSED_LOOP, REAL, EvalEpisode, Job
    from harness.policy_eval.runner import _episodes
    from harness.policy_eval.worker import EvalWorker, ModelSpec, WorkerSpec
    from harness.runner import third_person_view
    from harness.world_model import LoadContext

    reader, root, ids, _ = trained
    env_name, chunk = reader.config["env"], smoke_profile.eval.chunk
    base = _episodes(reader, env_name, smoke_profile.policies, chunk)
    episodes = tuple(EvalEpisode(e.task, e.seed + 1000 * k, e.instruction, e.n_chunks) for k in range(2) for e in base)
    assert len(episodes) >= 8
    policy = "bc-cnn@80"
    spec = WorkerSpec(env=env_name, resolution=reader.resolution, views=tuple(reader.views),
                      third_person_view=third_person_view(reader), chunk=chunk, policies={policy: str(root / policy)},
                      models={"oracle": ModelSpec("oracle", None, LoadContext(profile=smoke_profile))}, threads=1)
    worker = EvalWorker(spec)
    try:
        real = worker.run(Job(REAL, policy, episodes))
        start = {v: np.stack([a[f"start/{v}"] for a in real.arrays]) for v in reader.views}
        imagined = worker.run(Job(CLOSED_LOOP, policy, episodes, model="oracle", start_frames=start))
    finally:
        worker.close()
    moved = 0
    for r, i, ra, ia in zip(real.records, imagined.records, real.arrays, imagined.arrays):
        assert r["episode"] == i["episode"]
        np.testing.assert_array_equal(ia["actions"], ra["actions"])  # bitwise: assert_array_equal, no tolerance
        np.testing.assert_array_equal(ia["final_frame"], ra["final_frame"])
        assert i["progress"] == r["progress"] and i["model_success"] == r["success"]
        moved += int(np.abs(ra["actions"]).max() > 0)
    assert moved == len(episodes)  # the policy acted (a policy of zeros would pass trivially)


def test_explaining_rows_join_a_finished_run_with_exact_dynamics(trained, smoke_profile, suite_dataset, tmp_path,
                                                                 dworldeval_smoke):
    """The rows that explain a closed-loop failure: with ``[policies] explaining_rows`` a run gains dworldeval's
    tokenized-oracle rows (the simulator executes the policy's actions, the policy sees the simulator's frames
    through dworldeval's tokenizer) and dworldeval without memory, while the rows it already has are read back,
    not imagined again."""
    import dataclasses

    from harness.envs import make_env
    from harness.policy_eval.runner import _episodes, imagined_dir, read_episode_npz
    from harness.results import RunResult

    reader, root, ids, _ = trained
    ctx, _ = dworldeval_smoke
    kw = dict(models=["oracle", "dworldeval"], policies=ids[:2], checkpoints={"dworldeval": ctx.checkpoint_dir})
    first = _run("policy-eval", tmp_path, smoke_profile, suite_dataset, **kw)
    assert not smoke_profile.policies.explaining_rows
    assert set(RunResult.load(first).models) == {"oracle", "dworldeval"}
    before = _records(first)

    explaining = dataclasses.replace(smoke_profile, policies=dataclasses.replace(smoke_profile.policies,
                                                                                  explaining_rows=True))
    run = _run("policy-eval", tmp_path, explaining, suite_dataset, **kw)
    assert run == first
    res = RunResult.load(run)
    rows = {"tokenized-oracle", "tokenized-oracle[residual]", "dworldeval[no-memory]"}
    assert set(res.models) == {"oracle", "dworldeval"} | rows
    recs = _records(run)
    assert recs[:len(before)] == before  # the finished rows were not imagined again
    assert {(r["model"]) for r in recs[len(before):]} == rows
    assert res.models["dworldeval[no-memory]"].display_name.endswith("(w/o memory)")
    assert {res.models[k].progress_judge for k in ("tokenized-oracle", "tokenized-oracle[residual]")} == \
        {"own success output"}
    from reports.policy_tables import policy_eval_tables
    from reports.render import to_markdown

    ranking = to_markdown(policy_eval_tables(res)[0])
    assert "exact dynamics, seen through the model's tokens" in ranking and "(observation shift" in ranking

    # exact dynamics: the simulator, replaying the actions the policy took on the coded frames, ends where the
    # row says (its success flag); the policy saw other pixels than the oracle's, so it acted otherwise somewhere
    episodes = {e.key: e for e in _episodes(reader, reader.config["env"], smoke_profile.policies,
                                            smoke_profile.eval.chunk)}
    env = make_env(reader.config["env"], resolution=reader.resolution, views=reader.views)
    differs = 0
    try:
        for r in (r for r in recs if r["model"] == "tokenized-oracle"):
            actions = read_episode_npz(imagined_dir(run, "tokenized-oracle", r["policy"]), r["episode"])["actions"]
            oracle = read_episode_npz(imagined_dir(run, "oracle", r["policy"]), r["episode"])["actions"]
            differs += int(not np.array_equal(actions, oracle))
            e = episodes[r["episode"]]
            env.reset(e.task, e.seed)
            for a in actions.reshape(-1, actions.shape[-1]):
                res_ = env.step(a)
            assert bool(res_.success) == r["imagined_success"]
    finally:
        env.close()
    assert differs > 0


def test_a_run_directory_gains_models_but_keeps_the_ones_it_has(tmp_path):
    from harness.runner import RUN_CONFIG, _check_run_dir

    fp = {"suite": "policy-eval", "models": {"oracle": {"adapter": "oracle", "variant": None}}}
    _check_run_dir(tmp_path, fp, overwrite=False)
    more = {**fp, "models": {**fp["models"], "copy-last": {"adapter": "copy-last", "variant": None}}}
    _check_run_dir(tmp_path, more, overwrite=False)
    assert set(json.loads((tmp_path / RUN_CONFIG).read_text())["models"]) == {"oracle", "copy-last"}
    _check_run_dir(tmp_path, fp, overwrite=False)  # a later call with fewer models resumes too
    retrained = {**fp, "models": {"oracle": {"adapter": "oracle", "variant": None, "trained": "other"}}}
    with pytest.raises(ConfigError, match=r"different models \(oracle\)"):
        _check_run_dir(tmp_path, retrained, overwrite=False)
    with pytest.raises(ConfigError, match="different suite"):
        _check_run_dir(tmp_path, {**fp, "suite": "policy-replay"}, overwrite=False)


def test_the_judge_learns_from_the_policies_rollouts_on_train_seeds(trained, smoke_profile):
    """[judge] policy_episodes: each learned policy rolled out on train-split seeds (never the test seeds it is
    evaluated on), a frame at every chunk boundary, labelled by the simulator; the judge keeps its own checkpoint."""
    import dataclasses

    from harness.envs import make_env
    from harness.judges import JudgeError
    from harness.judges.classifier import ensure_success_judge
    from harness.judges.policy_frames import policy_rollout_frames, train_seeds

    reader, root, ids, _ = trained
    seeds = train_seeds(reader, 1)
    test_seeds = {(r.task, r.seed) for r in reader.episodes(split="test")}
    assert set(seeds) == {r.task for r in reader.episodes()} and all(len(s) == 1 for s in seeds.values())
    assert not {(t, s) for t, ss in seeds.items() for s in ss} & test_seeds
    with make_env("metaworld", resolution=reader.resolution, views=reader.views) as env:
        got = policy_rollout_frames(reader, [root / ids[0], root / ids[1]], 1, 40, "corner", env, goal=True,
                                    clip=3.0, say=lambda *_: None)
        with pytest.raises(JudgeError, match="given no policy to roll out"):
            policy_rollout_frames(reader, [], 1, 40, "corner", env, goal=False, clip=3.0)
    episodes = 2 * len(seeds)  # two policies, one seed a task
    assert got.episodes == episodes and got.final.sum() == episodes
    assert len(got.success) == episodes * (40 // 4 + 1)  # o_0 and every chunk boundary up to 40 steps
    assert got.frames.shape[1:] == (reader.resolution, reader.resolution, 3)
    np.testing.assert_array_equal(got.goal_log_ratio <= 0, got.success)

    profile = dataclasses.replace(smoke_profile, judge=dataclasses.replace(smoke_profile.judge, policy_episodes=1))
    judge = ensure_success_judge(profile, reader, "corner", show_progress=False, say=lambda *_: None)
    assert judge.name == "classifier (corner; policy rollouts)"
    assert judge.directory.parent.name == "success-judge-with-policies"


def test_a_seed_family_is_refused_only_when_its_own_snapshots_change(tmp_path):
    """seed_snapshots gaining an early count adds a snapshot to bc-cnn-seed<s> (trained again) but not to
    alexnet-mlp-seed<s>, which saves only the last count: that family stays valid."""
    import json

    from harness.config import PolicyConfig
    from harness.errors import CheckpointError
    from harness.policies.training import _check_recorded, families

    before = PolicyConfig(cnn_seeds=(1,), mlp_seeds=(1,), seed_snapshots=(1200,))
    after = PolicyConfig(cnn_seeds=(1,), mlp_seeds=(1,), seed_snapshots=(10, 1200))
    (tmp_path / "train_config.json").write_text(json.dumps(before.to_json()))
    by_name = {f.name: f for f in families(after)}
    _check_recorded(after, tmp_path, by_name["alexnet-mlp-seed1"])  # its snapshots: (1200,) both times
    with pytest.raises(CheckpointError, match=r"seed_snapshots: \[1200\] -> \[10, 1200\]"):
        _check_recorded(after, tmp_path, by_name["bc-cnn-seed1"])
    _check_recorded(after, tmp_path, by_name["bc-cnn"])  # the seed-0 families do not read seed_snapshots


def test_the_family_ids_are_those_a_finished_training_saved(tmp_path):
    """A family that finished here names what it saved (a clock-bound one its last update); the others, and
    every family before training, one id per configured snapshot."""
    import json

    from harness.config import PolicyConfig
    from harness.policies.training import COMPLETE, SUMMARY, TRAIN_DIR, family_policy_ids

    cfg = PolicyConfig(cnn_snapshots=(150, 600), mlp_snapshots=(300,), small_data_fraction=0.0)
    assert family_policy_ids(cfg, tmp_path) == ["bc-cnn@150", "bc-cnn@600", "alexnet-mlp@300"]
    done = tmp_path / TRAIN_DIR / "bc-cnn"
    done.mkdir(parents=True)
    (done / SUMMARY).write_text(json.dumps({"policies": ["bc-cnn@150", "bc-cnn@517"]}))  # the clock bound at 517
    assert family_policy_ids(cfg, tmp_path)[:2] == ["bc-cnn@150", "bc-cnn@600"]  # not finished: no complete.json
    (done / COMPLETE).write_text("{}")
    assert family_policy_ids(cfg, tmp_path) == ["bc-cnn@150", "bc-cnn@517", "alexnet-mlp@300"]
