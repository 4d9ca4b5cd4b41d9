"""The success judge on imagined frames (``judge-imagined`` suite, ``metrics.judging``): confusion rates, Platt
calibration and the Rogan–Gladen correction against hand values and scipy, then the suite on the smoke data."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import optimize

from metrics.judging import apply_platt, confusion_rates, fit_platt, rogan_gladen


def test_confusion_rates_hand_values():
    real = [True, True, True, False, False, False, False, False]
    said = [True, True, False, True, False, False, False, False]
    c = confusion_rates(real, said)
    assert c["accuracy"] == 6 / 8 and c["precision"] == 2 / 3 and c["recall"] == 2 / 3
    assert c["specificity"] == 4 / 5 and c["prevalence"] == 3 / 8 and c["positive_rate"] == 3 / 8 and c["n"] == 8
    assert math.isnan(confusion_rates([False, False], [False, False])["recall"])  # no real success
    with pytest.raises(ValueError, match="equal lengths"):
        confusion_rates([True], [True, False])


def test_platt_fit_is_the_maximum_likelihood_against_scipy():
    rng = np.random.default_rng(0)
    y = rng.random(400) < 0.25
    p = np.clip(np.where(y, rng.beta(4, 2, 400), rng.beta(2, 2, 400)), 1e-3, 1 - 1e-3)
    a, b = fit_platt(p, y, ridge=0.0)
    x = np.log(p / (1 - p))

    def loss(w):
        z = w[0] * x + w[1]
        return float(np.sum(np.logaddexp(0, z) - y * z))

    ref = optimize.minimize(loss, [1.0, 0.0], method="BFGS").x
    assert (a, b) == (pytest.approx(ref[0], abs=1e-4), pytest.approx(ref[1], abs=1e-4))
    # the data's prior: the mean calibrated probability matches the positive rate (a property of the MLE with an
    # intercept), where the judge's own probabilities were tuned to a balanced prior
    assert apply_platt(p, a, b).mean() == pytest.approx(y.mean(), abs=1e-6)
    with pytest.raises(ValueError, match="both classes"):
        fit_platt([0.2, 0.7], [True, True])


def test_rogan_gladen_hand_values():
    assert rogan_gladen(0.5, 0.8, 0.9) == pytest.approx((0.5 + 0.9 - 1) / 0.7)
    assert rogan_gladen(0.05, 0.8, 0.9) == 0.0  # below the false-positive floor: clipped
    assert rogan_gladen(0.99, 0.8, 0.9) == 1.0
    assert math.isnan(rogan_gladen(0.5, 0.5, 0.5))  # a judge no better than chance corrects nothing
    assert math.isnan(rogan_gladen(0.5, math.nan, 0.9))
    # the correction inverts the judge: a true rate t is observed as Se·t + (1 − Sp)(1 − t)
    t, se, sp = 0.3, 0.7, 0.85
    assert rogan_gladen(se * t + (1 - sp) * (1 - t), se, sp) == pytest.approx(t)


@pytest.fixture(scope="module")
def judged_run(tmp_path_factory, suite_dataset, smoke_profile):
    from harness.runner import run_suite
    from harness.results import RunResult

    out = tmp_path_factory.mktemp("judge_imagined")
    run_suite("judge-imagined", models=["oracle", "copy-last"], profile=smoke_profile, dataset=suite_dataset,
              out=out, show_progress=False, say=lambda m: None)
    return out, RunResult.load(out)


def test_every_model_is_judged_on_both_splits(judged_run):
    run_dir, result = judged_run
    recs = [json.loads(line) for line in (run_dir / "episodes.jsonl").read_text().splitlines()]
    for model in ("oracle", "copy-last"):
        mine = [r for r in recs if r["model"] == model]
        assert {r["split"] for r in mine} == {"train", "test"}
        # the judge decides for the oracle too, which has its own progress output
        assert all(r["success_judge"].startswith("classifier") and 0 <= r["success_probability"] <= 1 for r in mine)
        m = result.models[model].metrics
        test = [r for r in mine if r["split"] == "test"]
        truth = np.mean([r["real_success_at_end"] for r in test])
        assert m["success_rate_test_simulator"].value == pytest.approx(truth)
        said = np.array([r["success_probability"] >= 0.5 for r in test])
        real = np.array([r["real_success_at_end"] for r in test])
        assert m["judge_accuracy_test_none"].value == pytest.approx(np.mean(said == real))
        assert m["success_rate_test_judge"].value == pytest.approx(said.mean())
        train = [r for r in mine if r["split"] == "train"]
        rates = confusion_rates([r["real_success_at_end"] for r in train],
                                [r["success_probability"] >= 0.5 for r in train])
        rg = m["success_rate_test_rogan-gladen"]
        assert rg.labels["sensitivity"] == pytest.approx(rates["recall"])
        want = rogan_gladen(said.mean(), rates["recall"], rates["specificity"])
        assert rg.value == pytest.approx(want) or (math.isnan(rg.value) and math.isnan(want))
    # copy-last's final frame is o_0: the judge cannot see any success there
    assert result.models["copy-last"].metrics["success_rate_test_judge"].value <= \
        result.models["oracle"].metrics["success_rate_test_judge"].value


def test_judge_imagined_report_table(judged_run):
    from reports import tables_for, to_markdown

    _, result = judged_run
    (t,) = tables_for(result)
    assert t.name == "judge_imagined"
    keys = [c.key for c in t.value_columns]
    assert keys[:4] == ["accuracy_none", "precision_none", "recall_none", "specificity_none"]
    assert keys[-4:] == ["rate_simulator", "rate_judge", "rate_judge, calibrated", "rate_judge, Rogan-Gladen"]
    md = to_markdown(t)
    assert "| oracle" in md and "| copy-last" in md and "Rogan" in md


def test_the_per_task_cap_keeps_every_task_and_both_outcomes():
    """``[eval] judge_episodes_per_task``: k episodes of every task, successful and failed in turn (by id), where a
    cap on the sorted list would keep the first tasks only and the first k of a task could all be successes."""
    import types

    from harness.suites.judge_imagined import per_task

    refs = [types.SimpleNamespace(task=t, episode_id=f"{t}/seed-{i:04d}", success=i <= 3)
            for t in ("reach", "push") for i in (3, 1, 2, 5, 4)]
    assert [r.episode_id for r in per_task(refs, 2)] == ["push/seed-0001", "push/seed-0004", "reach/seed-0001",
                                                          "reach/seed-0004"]
    assert [r.episode_id for r in per_task(refs, 4)][:4] == ["push/seed-0001", "push/seed-0002", "push/seed-0004",
                                                              "push/seed-0005"]
    only_successes = [r for r in refs if r.success]
    assert [r.episode_id for r in per_task(only_successes, 2)] == ["push/seed-0001", "push/seed-0002",
                                                                   "reach/seed-0001", "reach/seed-0002"]
    assert per_task(refs, 0) is refs
