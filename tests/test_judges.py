"""The success judge (harness/judges/): calibration maths, the classifier trained on the smoke suite dataset
(better than chance and calibrated on held-out test frames), input checks, checkpoints (identical reload, a killed
training resumed, a changed config refused) and the controllability suite judging copy-last with it."""

from __future__ import annotations

import dataclasses
import json
import types

import numpy as np
import pytest

from harness.config import load_profile
from harness.data.reader import DatasetReader
from harness.errors import CheckpointError, ConfigError
from harness.judges import PROGRESS_TOKEN_JUDGE, JudgeError, SuccessJudge
from harness.judges.evaluation import (binary_summary, brier_score, evaluate_judge, expected_calibration_error,
                                       fit_temperature)

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")
VIEW = "corner"  # Meta-World's third-person view


def quiet(message: str) -> None:
    pass


@pytest.fixture(scope="module")
def reader(suite_dataset):
    return DatasetReader(suite_dataset)


@pytest.fixture(scope="module")
def judge(reader, smoke_profile):
    """The smoke profile's judge of the suite dataset, trained once (the runner finds it in the same cache)."""
    from harness.judges.classifier import ensure_success_judge

    return ensure_success_judge(smoke_profile, reader, VIEW, show_progress=False, say=quiet)


@pytest.fixture(scope="module")
def test_frames(reader):
    from harness.judges.evaluation import load_split_frames

    return load_split_frames(reader, sorted(reader.episodes(split="test"), key=lambda r: r.episode_id), VIEW)


# ---- the maths ----------------------------------------------------------------------------------------------
def test_calibration_metrics_against_hand_values():
    y = np.array([1, 0, 1, 0, 0, 1, 1, 0, 1, 1], bool)
    assert expected_calibration_error(y.astype(float), y) == 0.0 and brier_score(y.astype(float), y) == 0.0
    assert expected_calibration_error(np.full(10, 0.6), y) == pytest.approx(0.0)  # 60% succeed at p = 0.6
    assert expected_calibration_error(np.full(10, 0.9), np.zeros(10, bool)) == pytest.approx(0.9)
    # two bins: p = .2 on four frames (one succeeds: .25), p = .95 on six (four succeed: .667)
    p = np.array([.2, .2, .2, .2, .95, .95, .95, .95, .95, .95])
    labels = np.array([1, 0, 0, 0, 1, 1, 1, 1, 0, 0], bool)
    assert expected_calibration_error(p, labels) == pytest.approx(0.4 * 0.05 + 0.6 * (0.95 - 4 / 6))
    assert brier_score(p, labels) == pytest.approx(np.mean((p - labels) ** 2))
    s = binary_summary(p, labels)
    assert s["accuracy"] == 0.7 and s["majority_accuracy"] == 0.5 and s["balanced_accuracy"] == pytest.approx(0.7)


def test_temperature_fit_recovers_an_overconfident_scale():
    rng = np.random.default_rng(0)
    z = rng.normal(0.0, 2.0, 20000)
    y = rng.random(20000) < 1.0 / (1.0 + np.exp(-z))  # calibrated at T = 1
    assert fit_temperature(3.0 * z, y) == pytest.approx(3.0, rel=0.1)
    assert fit_temperature(z / 2.0, y) == pytest.approx(0.5, rel=0.1)
    assert fit_temperature(z, np.ones(len(z), bool)) == 1.0  # one class: nothing to fit


# ---- the classifier on held-out frames ----------------------------------------------------------------------
def test_the_judge_beats_chance_and_is_calibrated_on_held_out_test_frames(judge, reader):
    """Trained on the 4 train episodes, scored on the 4 test episodes (2 D_succ, 2 D_fail). Successful frames are
    ~3% of all frames, so on every frame the balanced accuracy is the test (a constant judge gets 0.5); on the
    final frames, which the suites judge, half succeed and plain accuracy must beat that."""
    ev = evaluate_judge(judge, reader, "test", VIEW)
    every, final = ev["overall"]["all_frames"], ev["overall"]["final_frames"]
    assert final["n"] == 4 and final["positive_share"] == 0.5
    assert final["accuracy"] > final["majority_accuracy"], final
    assert final["brier"] < 0.125, final  # half the Brier score of answering 0.5
    assert every["balanced_accuracy"] >= 0.85, every
    assert every["ece"] <= 0.1, every  # an untrained network (p ~ 0.5 everywhere) has ~0.45
    for task, scopes in ev["per_task"].items():
        assert scopes["all_frames"]["balanced_accuracy"] >= 0.75, (task, scopes)


def test_reloading_the_checkpoint_gives_identical_probabilities(judge, test_frames):
    from harness.judges.classifier import FrameSuccessClassifier

    frames = {VIEW: test_frames.frames}
    p = judge.success_probability(frames, test_frames.instructions)
    again = FrameSuccessClassifier.load(judge.directory)
    assert again.identity() == judge.identity() and len(judge.identity()["weights_sha256"]) == 64
    np.testing.assert_array_equal(again.success_probability(frames, test_frames.instructions), p)
    assert p.dtype == np.float64 and p.shape == (len(test_frames.success),) and 0.0 <= p.min() <= p.max() <= 1.0
    np.testing.assert_array_equal(again.judge_success(frames, test_frames.instructions), p >= 0.5)


# ---- inputs -------------------------------------------------------------------------------------------------
def test_bad_inputs_are_clear_errors(judge, test_frames):
    x, instr = test_frames.frames[:3], test_frames.instructions[:3]
    cases = [
        ([x], instr, "frames must be a dict of view"),
        ({"gripperPOV": x}, instr, "no 'corner' view .*got views 'gripperPOV'"),
        ({VIEW: x.astype(np.float32) / 255}, instr, "dtype float32, expected uint8"),
        ({VIEW: x[..., 0]}, instr, r"shape \(3, 32, 32\), expected \(B, H, W, 3\)"),
        ({VIEW: x}, instr[:2], "2 instructions for 3 frames"),
        ({VIEW: x}, instr[0], "instructions must be a list of strings"),
        ({VIEW: x}, ["open the pod bay doors"] * 3, "unknown instruction.*'open the pod bay doors'.*reach the red"),
        ({VIEW: np.zeros((3, 16, 16, 3), np.uint8)}, instr, "16x16 px, expected 32x32"),
    ]
    for frames, instructions, message in cases:
        with pytest.raises(JudgeError, match=message):
            judge.success_probability(frames, instructions)


class _FixedJudge(SuccessJudge):
    """A judge of another kind (a VLM would be one): it answers ``answer`` whatever it sees."""

    name = "fixed"
    views = (VIEW,)

    def __init__(self, answer):
        self.answer = answer

    def predict(self, frames, instructions):
        return self.answer(len(instructions))


def test_a_judge_of_another_kind_is_checked_on_what_it_returns(test_frames):
    frames, instr = {VIEW: test_frames.frames[:4]}, test_frames.instructions[:4]
    good = _FixedJudge(lambda b: np.linspace(0.0, 1.0, b))
    np.testing.assert_array_equal(good.judge_success(frames, instr), [False, False, True, True])
    assert good.identity() == {"kind": "_FixedJudge", "name": "fixed"}
    for answer, message in ((lambda b: np.full(b, 1.5), r"outside \[0, 1\]"), (lambda b: np.zeros(b + 1), r"shape"),
                            (lambda b: np.ones(b, bool), "expected float"),
                            (lambda b: np.full(b, np.nan), "NaN")):
        with pytest.raises(JudgeError, match=message):
            _FixedJudge(answer).success_probability(frames, instr)


def test_the_judge_table_of_a_profile_is_checked(tmp_path):
    base = open(__import__("harness.profiles", fromlist=["x"]).__path__[0] + "/smoke.toml").read()
    assert load_profile("smoke").judge.channels == (8, 16, 32)
    path = tmp_path / "p.toml"
    for extra, message in (("colour = 3", r"\[judge\]: unknown key 'colour'"),
                           ("lr = 'fast'", r"\[judge\]: lr must be float, got 'fast'"),
                           ("final_frame_share = 2.0", "final_frame_share must be in \\[0, 1\\], got 2.0")):
        path.write_text(base.replace("[judge]\n", f"[judge]\n{extra}\n"))
        with pytest.raises(ConfigError, match=message):
            load_profile("mine", path)
    path.write_text(base.split("[judge]")[0])  # a profile without the table takes the defaults
    assert load_profile("mine", path).judge.steps == 2000


# ---- training: resumption -----------------------------------------------------------------------------------
def test_a_killed_training_resumes_and_is_never_taken_for_finished(reader, smoke_profile, monkeypatch):
    from harness.checkpoints import read_meta
    from harness.judges import classifier
    from harness.training import COMPLETE, is_trained

    profile = dataclasses.replace(smoke_profile, name="smoke-resume")  # a checkpoint directory of its own
    out = classifier.judge_checkpoint_dir(profile, reader)
    draw, calls = classifier.BalancedSampler.draw, []

    def killed_after_150(self, rng, batch):
        calls.append(1)
        if len(calls) > 150:
            raise KeyboardInterrupt  # as Ctrl-C between updates
        return draw(self, rng, batch)

    monkeypatch.setattr(classifier.BalancedSampler, "draw", killed_after_150)
    with pytest.raises(KeyboardInterrupt):
        classifier.ensure_success_judge(profile, reader, VIEW, show_progress=False, say=quiet)
    monkeypatch.setattr(classifier.BalancedSampler, "draw", draw)
    assert not is_trained(out) and read_meta(out, classifier.WEIGHTS)["step"] == 100  # the last checkpoint
    with pytest.raises(CheckpointError, match="calibration.json: missing"):  # a half-trained judge never judges
        classifier.FrameSuccessClassifier.load(out)

    other = dataclasses.replace(profile, judge=dataclasses.replace(profile.judge, hidden=32))
    with pytest.raises(CheckpointError, match=r"other \[judge\] values \(hidden: 64 -> 32\)"):
        classifier.ensure_success_judge(other, reader, VIEW, show_progress=False, say=quiet)

    said = []
    resumed = classifier.ensure_success_judge(profile, reader, VIEW, show_progress=False, say=said.append)
    assert any("resuming at update 100" in m for m in said), said
    done = json.loads((out / COMPLETE).read_text())
    assert is_trained(out) and done["steps"] == profile.judge.steps and done["stopped_by"] == "steps"
    assert resumed.name == "classifier (corner)"


# ---- the runner ---------------------------------------------------------------------------------------------
def test_controllability_judges_copy_last_with_the_classifier(tmp_path, suite_dataset, smoke_profile, judge):
    from harness.results import RunResult
    from harness.runner import EPISODES, RUN_CONFIG, EpisodeLog, run_suite
    from reports import tables_for

    run_dir = tmp_path / "run"
    run_suite("controllability", models=["copy-last"], profile=smoke_profile, dataset=suite_dataset, out=run_dir,
              show_progress=False, say=quiet)
    records = EpisodeLog(run_dir / EPISODES).records
    assert len(records) == 4
    for r in records:
        assert r["success_judge"] == judge.name == "classifier (corner)"
        assert 0.0 <= r["success_probability"] <= 1.0
        assert r["imagined_success"] == (r["success_probability"] >= 0.5)
    model = RunResult.load(run_dir).models["copy-last"]
    assert model.progress_judge == judge.name
    for subset in ("expert", "failure"):
        acc = model.metrics[f"success_accuracy_{subset}"]
        assert acc.n == 2 and acc.metric == "success_accuracy" and acc.labels == {"subset": subset}
        assert f"progress_exact_{subset}" not in model.metrics  # no progress output
    # copy-last ends on o_0, which shows no task done: a working judge calls every rollout failed
    assert model.metrics["success_accuracy_failure"].value == 1.0
    assert model.metrics["success_accuracy_expert"].value == 0.0
    table = next(t for t in tables_for(RunResult.load(run_dir)) if t.name == "controllability_progress")
    assert [r.labels for g in table.groups for r in g.rows] == [("copy-last (no-dynamics baseline)", judge.name)]

    recorded = json.loads((run_dir / RUN_CONFIG).read_text())
    assert recorded["success_judge"] == judge.identity()
    recorded["success_judge"]["weights_sha256"] = "0" * 64  # as if another judge had scored the records
    (run_dir / RUN_CONFIG).write_text(json.dumps(recorded))
    with pytest.raises(ConfigError, match="judged by"):
        run_suite("controllability", models=["copy-last"], profile=smoke_profile, dataset=suite_dataset,
                  out=run_dir, show_progress=False, say=quiet)


def test_only_suites_that_score_imagined_success_use_the_judge():
    from harness.runner import _judged_keys
    from harness.suites import SUITES

    def planned(key, progress):
        caps = types.SimpleNamespace(progress=progress)
        return types.SimpleNamespace(key=key, model=types.SimpleNamespace(capabilities=lambda: caps))

    models = [planned("oracle", True), planned("copy-last", False)]
    # the open-loop suites: controllability, and judge-imagined (which measures the judge itself); the
    # policy-evaluation suites judge in their own runner
    assert {n for n in SUITES.names() if SUITES.get(n).uses_imagined_success} == {
        "controllability", "judge-imagined", "policy-eval", "policy-replay", "progress"}
    assert _judged_keys(SUITES.get("controllability")(), models) == {"copy-last"}
    assert _judged_keys(SUITES.get("judge-imagined")(), models) == {"oracle", "copy-last"}  # every model
    for name in ("consistency", "shuffle", "fidelity", "sensitivity"):
        assert _judged_keys(SUITES.get(name)(), models) == set(), name
    assert PROGRESS_TOKEN_JUDGE == "progress token"


def test_the_judge_command_writes_held_out_accuracy_and_calibration_per_task(tmp_path, suite_dataset, judge,
                                                                             capsys):
    from harness.cli import main

    out = tmp_path / "judge.json"
    assert main(["judge", "--profile", "smoke", "--dataset", str(suite_dataset), "--out", str(out), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == doc
    assert doc["judge"] == judge.identity() and doc["training"]["steps"] == 300
    assert doc["calibration"]["fitted_on"] is None  # the smoke data has no val split
    assert set(doc["test"]["per_task"]) == {"reach-v3", "button-press-topdown-v3"}
    overall = doc["test"]["overall"]
    assert overall["final_frames"]["n"] == 4 and {"accuracy", "brier", "ece"} <= set(overall["all_frames"])
    for task, scopes in doc["test"]["per_task"].items():  # two test episodes a task: two final frames
        assert scopes["final_frames"]["n"] == 2 and {"accuracy", "brier", "ece"} <= set(scopes["all_frames"]), task


# ---- the predicate judge ------------------------------------------------------------------------------------
def test_the_goal_distance_is_under_the_radius_exactly_where_the_simulator_says_success(reader):
    """Every frame of the suite dataset: the task's own goal distance at the recorded state is within its success
    radius exactly where the recorded flag is set; a flag that disagrees is refused by episode and frame."""
    from harness.envs import make_env
    from harness.judges.evaluation import goal_log_ratios

    refs = sorted(reader.episodes(), key=lambda r: r.episode_id)
    with make_env("metaworld", resolution=reader.resolution, views=reader.views) as env:
        for ref in refs:
            ep = reader.load_episode(ref, views=())
            d, r = env.goal_distances(ref.task, ref.seed, ep.states)
            assert d.shape == ep.sim_success.shape and r == env.task_spec(ref.task).success_radius
            np.testing.assert_array_equal(d <= r, ep.sim_success.astype(bool))
            ratio = goal_log_ratios(env, ref.episode_id, ref.task, ref.seed, ep.states, ep.sim_success.astype(bool),
                                    clip=3.0)
            np.testing.assert_array_equal(ratio <= 0, ep.sim_success.astype(bool))
            assert np.abs(ratio).max() <= 3.0
        assert any(reader.load_episode(r, views=()).sim_success.any() for r in refs)  # both kinds occur
        ep = reader.load_episode(refs[0], views=())
        wrong = ep.sim_success.astype(bool).copy()
        wrong[0] = not wrong[0]
        with pytest.raises(JudgeError, match=f"episode {refs[0].episode_id} .*frame 0 has goal distance"):
            goal_log_ratios(env, refs[0].episode_id, refs[0].task, refs[0].seed, ep.states, wrong, clip=3.0)
        with pytest.raises(ValueError, match=r"states of .* have shape \(3,\)"):
            env.goal_distances(refs[0].task, refs[0].seed, np.zeros(3))


@pytest.fixture(scope="module")
def predicate_profile(smoke_profile):
    return dataclasses.replace(smoke_profile, judge=dataclasses.replace(smoke_profile.judge, target="goal-distance"))


def test_the_predicate_judge_reads_the_distance_and_applies_the_radius(reader, predicate_profile, judge, test_frames):
    """Trained like the classifier on the smoke data, in a checkpoint of its own; its probability is >= 0.5
    exactly where the log(d / r) it reads is <= 0, and it separates the held-out frames."""
    from harness.judges import classifier

    pj = classifier.ensure_success_judge(predicate_profile, reader, VIEW, show_progress=False, say=quiet)
    assert pj.name == "predicate (corner)" and pj.identity()["kind"] == "frame-goal-distance-regressor"
    assert pj.directory.parent.name == "success-judge-goal-distance" and pj.directory != judge.directory
    frames = {VIEW: test_frames.frames}
    log_ratio = pj.network_outputs(test_frames.frames, test_frames.instructions)
    p = pj.success_probability(frames, test_frames.instructions)
    np.testing.assert_array_equal(p >= 0.5, log_ratio <= 0)
    ev = evaluate_judge(pj, reader, "test", VIEW)["overall"]["all_frames"]
    assert ev["balanced_accuracy"] >= 0.75, ev
    again = classifier.FrameSuccessClassifier.load(pj.directory)
    assert again.identity() == pj.identity() and again.target == "goal-distance"
    np.testing.assert_array_equal(again.success_probability(frames, test_frames.instructions), p)


def test_a_judge_trained_before_the_target_existed_is_a_classifier(tmp_path):
    from harness.judges import classifier

    cfg = load_profile("smoke").judge
    recorded = {k: v for k, v in json.loads(json.dumps(cfg.to_json())).items()
                if k not in ("target", "policy_episodes")}
    (tmp_path / classifier.TRAIN_CONFIG).write_text(json.dumps(recorded))
    classifier.check_recorded_config(cfg, tmp_path)  # accepted: it classified
    with pytest.raises(CheckpointError, match="target: 'success' -> 'goal-distance'"):
        classifier.check_recorded_config(dataclasses.replace(cfg, target="goal-distance"), tmp_path)
    with pytest.raises(ConfigError, match="target must be one of 'success', 'goal-distance', got 'vibes'"):
        dataclasses.replace(cfg, target="vibes")


def test_a_judge_that_learns_from_policies_trains_them_first_when_there_are_none(reader, smoke_profile, monkeypatch):
    from harness.judges import classifier
    from harness.policies import training

    calls, said = [], []
    monkeypatch.setattr(training, "train_policies", lambda profile, rd, **kw: calls.append((profile.name, rd.root)))
    profile = dataclasses.replace(smoke_profile, name="smoke-no-policies",
                                  judge=dataclasses.replace(smoke_profile.judge, policy_episodes=1))
    with pytest.raises(CheckpointError, match=r"the learned policies \['bc-cnn@20'.* are missing after their training"):
        classifier._policy_dirs(profile, reader, False, said.append)  # the stub trained nothing
    assert calls == [("smoke-no-policies", reader.root)]  # every unfinished family is trained (resumed) first
    assert classifier._policy_dirs(smoke_profile, reader, False, said.append) == [] and len(calls) == 1


def test_policy_rollouts_apply_only_where_the_policies_can_run(smoke_profile):
    """A dataset without the policies' view, or without a simulator, gets the judge of its own frames."""
    from harness.judges.classifier import judge_config_for, judge_model_key

    profile = dataclasses.replace(smoke_profile, judge=dataclasses.replace(smoke_profile.judge, policy_episodes=3))
    here = types.SimpleNamespace(views=("corner", "gripperPOV"), config={"env": "metaworld"})
    assert judge_config_for(profile, here).policy_episodes == 3
    said = []
    for other, why in ((types.SimpleNamespace(views=("agentview",), config={"env": "libero"}), "no 'corner' view"),
                       (types.SimpleNamespace(views=("corner",), config={"env": "lerobot"}), "has no simulator")):
        cfg = judge_config_for(profile, other, said.append)
        assert cfg.policy_episodes == 0 and judge_model_key(cfg) == "success-judge" and why in said[-1], said


def test_a_finished_judge_of_another_policy_family_is_refused(tmp_path, smoke_profile):
    """The judge's policy ids must be the profile's family (its [policies] table, or what a finished training
    saved); the weights digests may differ (another machine's kernels)."""
    from harness.judges import classifier
    from harness.policies.training import families

    profile = dataclasses.replace(smoke_profile, judge=dataclasses.replace(smoke_profile.judge, policy_episodes=1))
    here = types.SimpleNamespace(recipe_hash="no-policies-trained-here")
    ids = [f"{fam.name}@{at}" for fam in families(profile.policies) for at in fam.snapshots]

    def judge_learned_from(policy_ids):
        source = {"policies": {p: "digest of another machine" for p in policy_ids}, "max_steps": 100}
        (tmp_path / f"{classifier.WEIGHTS}.json").write_text(json.dumps({"policy_rollouts_source": source}))
        (tmp_path / f"{classifier.WEIGHTS}.safetensors").write_bytes(b"")

    judge_learned_from(ids)
    classifier.check_policy_family(profile, here, tmp_path)
    judge_learned_from(ids[:-1] + ["bc-cnn@7"])
    with pytest.raises(CheckpointError, match=rf"without {ids[-1]} of the expected; with bc-cnn@7 beyond.*--restart"):
        classifier.check_policy_family(profile, here, tmp_path)
    (tmp_path / f"{classifier.WEIGHTS}.json").write_text("{}")  # a judge that learned from no rollouts at all
    with pytest.raises(CheckpointError, match=r"records no policy rollouts; expected the family .*bc-cnn@20"):
        classifier.check_policy_family(profile, here, tmp_path)
    classifier.check_policy_family(smoke_profile, here, tmp_path)  # a judge of the dataset's frames: not concerned
