"""reports/policy_tables.py and reports/policy_figures.py: the policy-eval, policy-replay and progress reports.

Synthetic run directories: episode records written as the runner writes them (episodes.jsonl) and the results.json
entries computed from them by the suites' own aggregation (``ranking_metrics`` / ``replay_metrics``), so the
numbers the tables show can be checked against the records by hand. Models: the oracle (its own success output),
copy-last (constant imagined success: Pearson r is NaN), dworldeval (progress token), a judged toy model; the
progress run adds dworldeval[no-memory] whose records carry no ``real_progress`` (an old run).
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harness.judges import PROGRESS_TOKEN_JUDGE
from harness.policy_eval.runner import MODEL_VERDICT_JUDGE
from harness.results import MetricValue, ModelResult, RunResult
from harness.suites.policy_eval import policy_sort_key, ranking_metrics, replay_metrics
from reports.tables import find_metric
from reports import build_report, tables_for, to_csv, to_markdown
from reports import policy_figures as pf
from reports import policy_tables as pt

CLASSIFIER = "classifier (corner)"
EPISODES = ["pick-v3/seed-0001", "pick-v3/seed-0002", "reach-v3/seed-0001", "reach-v3/seed-0002"]
# real success per policy and episode (in EPISODES order); written in a scrambled order on purpose: plain string
# sorting would put bc-cnn@2400 before bc-cnn@600
REAL = {"bc-cnn@2400": [1, 1, 1, 1], "bc-cnn@150": [0, 0, 0, 0], "alexnet-mlp@300": [0, 0, 1, 0],
        "bc-cnn@600": [1, 0, 1, 0]}
ORDERED = ["alexnet-mlp@300", "bc-cnn@150", "bc-cnn@600", "bc-cnn@2400"]
REPLAY_REAL = {"noise-1.0": [0, 0, 0, 1], "bc-cnn@600": [1, 0, 1, 0], "expert": [1, 1, 1, 1],
               "bc-cnn@150": [0, 0, 0, 0]}
REPLAY_ORDERED = ["bc-cnn@150", "bc-cnn@600", "expert", "noise-1.0"]
SUCCESS_CURVE, FAILURE_CURVE = [0.2, 0.6, 1.0], [0.1, 0.3, 0.3]
REAL_SUCCESS_CURVE, REAL_FAILURE_CURVE = [0.3, 0.7, 1.0], [0.1, 0.2, 0.2]
FLIP = ("bc-cnn@150", "reach-v3/seed-0001")  # dworldeval's one wrong verdict: imagined success of a real failure
RESAMPLES = 200


def imagined(model: str, policy: str, i: int, real: int) -> bool:
    if model == "oracle":
        return bool(real)
    if model == "copy-last":
        return False
    if model.startswith("dworldeval"):
        return bool(real) or (policy, EPISODES[i]) == FLIP
    if policy == "noise-1.0" and i == 0:  # toy (replay): one false positive
        return True
    return bool(real) if policy != "alexnet-mlp@300" else not real  # toy: wrong on every alexnet-mlp episode


def judged(model: str, policy: str, i: int, real: int) -> bool:
    """The common judge's verdict: the models it decides for get their imagined success; on the oracle's real
    frames it errs once (a false positive); dworldeval's imagined frames fool it into success every time."""
    if JUDGES[model] == CLASSIFIER:
        return imagined(model, policy, i, real)
    if model == "oracle":
        return bool(real) or (policy, i) == ("bc-cnn@150", 1)
    return True


def record(model: str, policy: str, i: int, real: int, suite_of_records: str = "policy-eval") -> dict:
    ep = EPISODES[i]
    im = imagined(model, policy, i, real)
    r = {"model": model, "policy": policy, "key": f"{policy}|{ep}", "episode": ep, "task": ep.split("/")[0],
         "seed": int(ep[-4:]), "instruction": "do it", "n_chunks": 3, "success": bool(real),
         "imagined_success": im, "seconds": 0.5}
    real_progress = REAL_SUCCESS_CURVE if real else REAL_FAILURE_CURVE
    if suite_of_records == "policy-replay":  # every replayed record carries the simulator run's progress
        r["real_progress"] = list(real_progress)
    if model == "oracle":
        r.update(success_judge=MODEL_VERDICT_JUDGE, progress=list(real_progress))
    elif model.startswith("dworldeval"):
        curve = SUCCESS_CURVE if im else FAILURE_CURVE
        r.update(success_judge=PROGRESS_TOKEN_JUDGE, progress=list(curve), final_progress=curve[-1])
        if model == "dworldeval":  # the no-memory variant's records predate real_progress
            r["real_progress"] = list(real_progress)
    else:
        r.update(success_judge=CLASSIFIER, success_probability=0.9 if im else 0.1)
    if model != "dworldeval[no-memory]":  # whose records predate the common judge
        j = judged(model, policy, i, real)
        r.update(common_judge=CLASSIFIER, common_judge_probability=0.9 if j else 0.1, common_judge_success=j)
    return r


JUDGES = {"oracle": MODEL_VERDICT_JUDGE, "copy-last": CLASSIFIER, "dworldeval": PROGRESS_TOKEN_JUDGE,
          "dworldeval[no-memory]": PROGRESS_TOKEN_JUDGE, "toy": CLASSIFIER}
MODELS = {"policy-eval": ["oracle", "copy-last", "dworldeval", "toy"],
          "policy-replay": ["oracle", "copy-last", "toy"],
          "progress": ["oracle", "dworldeval", "dworldeval[no-memory]"]}


def make_run(run_dir: Path, suite: str) -> RunResult:
    """results.json + episodes.jsonl of a synthetic run of ``suite``."""
    real = REPLAY_REAL if suite == "policy-replay" else REAL
    records = [record(m, p, i, s, suite) for m in MODELS[suite] for p, ss in real.items() for i, s in enumerate(ss)]
    models = {}
    for key in MODELS[suite]:
        mine = [r for r in records if r["model"] == key]
        metrics = (replay_metrics if suite == "policy-replay" else ranking_metrics)(mine, RESAMPLES, 0)
        metrics["imagined_seconds_per_policy"] = MetricValue("imagined_seconds_per_policy", 2.0, 2.0, 2.0,
                                                             len(real), False, {})
        metrics["simulator_seconds_per_policy"] = MetricValue("simulator_seconds_per_policy", 7.5, 7.5, 7.5,
                                                              len(real), False, {})
        adapter = key.split("[")[0]
        models[key] = ModelResult(display_name=key.replace("[no-memory]", " (w/o memory)"), adapter=adapter,
                                  variant="no-memory" if "no-memory" in key else None,
                                  capabilities={"progress": adapter in ("oracle", "dworldeval")},
                                  progress_judge=JUDGES[key], metrics=metrics)
    policies = {}
    for p in real:
        if "@" in p:
            policies[p] = {"id": p, "architecture": p.split("@")[0].removesuffix("-small"), "views": ["corner"],
                           "weights_sha256": "0" * 64, "real_store": f"/cache/policy-real/{p}"}
        else:
            policies[p] = {"id": p, "kind": "state-based", "real_store": f"/cache/policy-real/{p}"}
    result = RunResult(
        suite=suite, created="2026-02-01T00:00:00+00:00", harness_version="0.1.0", git_hash="0123abcd",
        platform={"env": "metaworld", "machine": "x86_64", "cpus": 2, "device": "cpu", "python": "3.11.2"},
        profile="smoke", config={"chunk": 4, "bootstrap_resamples": RESAMPLES,
                                 "policies": {"episodes_per_task": 2, "max_steps": 12},
                                 "executor": {"executor": "local"}},
        seed=0, metric_backbone="lpips[alex]",
        dataset={"path": "/data/smoke", "recipe_hash": "feedbeef", "env": "metaworld", "resolution": 32,
                 "views": ["corner", "gripperPOV"], "third_person_view": "corner"},
        models=models, skipped_models={"ctrlworld": "no checkpoint"}, policies=policies)
    run_dir.mkdir(parents=True, exist_ok=True)
    result.save(run_dir / "results.json")
    (run_dir / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return RunResult.load(run_dir)  # as the report reads it: NaN through JSON null


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, tuple[Path, RunResult]]:
    out = {}
    for suite in MODELS:
        d = tmp_path_factory.mktemp(suite.replace("-", "_"))
        out[suite] = (d, make_run(d, suite))
    return out


def table(tables, name):
    hits = [t for t in tables if t.name == name]
    assert len(hits) == 1, [t.name for t in tables]
    return hits[0]


def row_of(t, first_label: str):
    hits = [r for g in t.groups for r in g.rows if r.labels[0].startswith(first_label)]
    assert len(hits) == 1, (first_label, [r.labels for g in t.groups for r in g.rows])
    return hits[0]


def cell(t, row, column: str):
    return row.cells[[c.key for c in t.value_columns].index(column)]


def metric(result, model, name, **labels):
    return next(m for m in result.models[model].metrics.values()
                if m.metric == name and all(m.labels.get(k) == v for k, v in labels.items()))


# ---------------------------------------------------------------- tables

def test_policy_ids_ordered_by_family_then_updates(runs):
    assert pt.policy_ids(runs["policy-eval"][1]) == ORDERED
    assert pt.policy_ids(runs["policy-replay"][1]) == REPLAY_ORDERED  # learned first, then state-based by name
    t = table(tables_for(runs["policy-eval"][1]), "policy_success")
    assert [r.labels[0] for g in t.groups for r in g.rows] == ORDERED
    assert [[r.labels[0] for r in b] for b in t.groups[0].blocks] == [["alexnet-mlp@300"], ORDERED[1:]]


def test_policy_eval_tables_main_first_with_fig5b(runs):
    result = runs["policy-eval"][1]
    names = [t.name for t in tables_for(result)]
    assert names == ["policy_ranking", "policy_ranking_common_judge", "policy_success", "progress_real_vs_auto"]
    assert "Fig. 6" in tables_for(result)[0].title
    no_progress = RunResult.from_json({**result.to_json(), "models": {
        k: m.to_json() for k, m in result.models.items() if m.progress_judge != PROGRESS_TOKEN_JUDGE}})
    assert [t.name for t in pt.policy_eval_tables(no_progress)] == ["policy_ranking", "policy_ranking_common_judge",
                                                                     "policy_success"]


def test_ranking_table_values_intervals_and_judges(runs):
    result = runs["policy-eval"][1]
    t = table(tables_for(result), "policy_ranking")
    assert [c.header for c in t.label_columns] == ["Method", "Judge"]
    rows = [r for g in t.groups for r in g.rows]
    assert [r.key for r in rows] == ["oracle", "copy-last", "dworldeval", "toy"]  # baselines first
    assert [r.labels[1] for r in rows] == [MODEL_VERDICT_JUDGE, CLASSIFIER, PROGRESS_TOKEN_JUDGE, CLASSIFIER]
    assert [r.contends for r in rows] == [False, False, True, True]
    for r in rows:
        for col, name in (("pearson_r", "pearson_r"), ("mmrv", "mmrv")):
            m, c = metric(result, r.key, name, over="policies"), cell(t, r, col)
            assert (c.value, c.ci_low, c.ci_high, c.n) == pytest.approx((m.value, m.ci_low, m.ci_high, 4),
                                                                        nan_ok=True)
    oracle = row_of(t, "oracle")
    assert cell(t, oracle, "pearson_r").value == pytest.approx(1.0)  # imagined == real
    assert cell(t, oracle, "mmrv").value == 0.0
    copy_last = row_of(t, "copy-last")
    assert math.isnan(cell(t, copy_last, "pearson_r").value)  # constant imagined rates
    assert cell(t, copy_last, "mmrv").value > 0  # MMRV is defined all the same
    # toy is wrong on alexnet-mlp@300 only: imagined 0.75 against real 0.25, which breaks the ranking
    toy_r = cell(t, row_of(t, "toy"), "pearson_r").value
    dwe_r = cell(t, row_of(t, "dworldeval"), "pearson_r").value
    assert 0 < toy_r < dwe_r < 1
    seconds = cell(t, oracle, "imagined_seconds")
    assert seconds.value == 2.0 and not seconds.has_interval and seconds.higher_is_better is None
    assert cell(t, oracle, "simulator_seconds").value == 7.5

    md = to_markdown(t)
    assert not any("nan" in ln.lower() for ln in md.splitlines() if ln.startswith("|"))  # never a number
    line = next(ln for ln in md.splitlines() if ln.startswith("| copy-last"))
    assert "— (n=4)" in line
    note = next(n for n in t.footnotes if "undefined (constant)" in n)
    assert "copy-last" in note and "imagined success rate is 0.000 for every policy" in note
    assert not any("undefined" in n and "dworldeval" in n for n in t.footnotes)
    assert any(n.startswith("Judge:") and PROGRESS_TOKEN_JUDGE in n and MODEL_VERDICT_JUDGE in n and CLASSIFIER in n
               for n in t.footnotes)
    assert any("ctrlworld (no checkpoint)" in n for n in t.footnotes)
    assert any("alexnet-mlp@300, bc-cnn@150, bc-cnn@600, bc-cnn@2400" in ln for ln in t.provenance)
    assert any("lpips[alex]" in ln for ln in t.provenance)
    csv = to_csv(t)
    assert "copy-last,copy-last (no-dynamics baseline)," in csv and ",pearson_r,NaN," in csv
    assert "oracle (ceiling: the simulator itself)" in csv


RANKING_KEYS = ["pearson_r", "pearson_r_fisher_z", "permutation_p", "r_loro_min", "r_loro_max", "spearman_rho",
                "kendall_tau", "mmrv", "mmrv_sign"]


def test_ranking_table_shows_the_statistics_of_few_policies(runs):
    """Every ranking column equals its metric function on the run's per-policy rates (docs/metrics.md)."""
    import metrics
    from harness.suites.policy_eval import policy_run

    result = runs["policy-eval"][1]
    t = table(tables_for(result), "policy_ranking")
    assert [c.key for c in t.value_columns] == [*RANKING_KEYS, "imagined_seconds", "simulator_seconds"]
    row = row_of(t, "dworldeval")
    policies = sorted({m.labels["policy"] for m in result.models["dworldeval"].metrics.values()
                       if m.metric == "real_success"}, key=policy_sort_key)
    rate = lambda metric, p: find_metric(result.models["dworldeval"], metric,  # noqa: E731
                                         {"policy": p, "estimator": None}).value
    real, imagined = [rate("real_success", p) for p in policies], [rate("imagined_success", p) for p in policies]
    r = metrics.pearson_r(real, imagined)
    assert cell(t, row, "pearson_r").value == pytest.approx(r)
    lo, hi = metrics.fisher_z_interval(r, len(policies))
    fz = cell(t, row, "pearson_r_fisher_z")
    assert (fz.value, fz.ci_low, fz.ci_high) == (pytest.approx(r), pytest.approx(lo), pytest.approx(hi))
    assert cell(t, row, "permutation_p").value == pytest.approx(metrics.permutation_p(real, imagined)[0])
    runs_of = [policy_run(p) for p in policies]
    assert sorted(set(runs_of)) == ["alexnet-mlp", "bc-cnn"]  # the bc-cnn snapshots are one training run
    lo, hi, _ = metrics.leave_one_run_out(metrics.pearson_r, real, imagined, runs_of)
    for key, want in (("r_loro_min", lo), ("r_loro_max", hi)):
        c = cell(t, row, key)
        assert c.n == 2 and (c.value == pytest.approx(want) or (math.isnan(c.value) and math.isnan(want)))
    assert cell(t, row, "spearman_rho").value == pytest.approx(metrics.spearman_rho(real, imagined))
    assert cell(t, row, "kendall_tau").value == pytest.approx(metrics.kendall_tau(real, imagined))
    assert cell(t, row, "mmrv").value == pytest.approx(metrics.mmrv(real, imagined))
    assert cell(t, row, "mmrv_sign").value == pytest.approx(metrics.mmrv_sign(real, imagined))
    # copy-last: constant imagined rates, so r, ρ, τ and p are undefined and only the sign convention calls it
    # perfect
    c = row_of(t, "copy-last")
    assert all(math.isnan(cell(t, c, k).value) for k in ("pearson_r", "permutation_p", "spearman_rho", "kendall_tau"))
    assert cell(t, c, "mmrv_sign").value == 0.0 and cell(t, c, "mmrv").value > 0
    assert any("ties never count: SIMPLER's paper equation" in n for n in t.footnotes)


def test_a_ranking_built_on_fewer_successes_than_policies_is_said_so(runs):
    """A row whose imagined successes number fewer than one a policy gets a note with the count (its r is
    defined but rests on a handful of episodes); rows with more, and rows whose r is undefined, get none."""
    import dataclasses

    result = runs["policy-eval"][1]
    # two imagined successes in 16 episodes, on the two best policies: r is defined and positive
    lucky = {("bc-cnn@2400", 0), ("bc-cnn@600", 0)}
    records = [dict(record("toy", p, i, s), imagined_success=(p, i) in lucky)
               for p, ss in REAL.items() for i, s in enumerate(ss)]
    sparse = dataclasses.replace(result.models["toy"], display_name="sparse",
                                 metrics=ranking_metrics(records, RESAMPLES, 0))
    result = dataclasses.replace(result, models={**result.models, "sparse": sparse})
    assert find_metric(sparse, "pearson_r", {"over": "policies", "estimator": None}).value > 0
    notes = pt.few_successes_notes(result, list(result.models))
    assert notes == ["Pearson r of sparse rests on 2 imagined successes in 16 episodes (fewer than 1 a policy): "
                     "one episode more or less moves it, and its permutation p, a lot."]
    t = table(tables_for(result), "policy_ranking")
    assert notes[0] in t.footnotes


def test_the_judge_on_simulated_closed_loop_frames_is_tabulated_with_its_near_misses(runs):
    """A row whose dynamics are the simulator's (its own verdict is each rollout's truth) gets the common judge's
    accuracy on its closed-loop frames and the final progress of its false positives; the table lists only such
    rows."""
    import dataclasses

    from harness.suites.policy_eval import judge_on_simulated_closed_loop

    result = runs["policy-eval"][1]
    # the reference row: the policies act worse on its frames (the shift), so its own flags differ from real;
    # the judge calls the near-misses (final progress .8) successful and one real failure as well
    shifted = {("bc-cnn@2400", 0): (False, 0.8), ("bc-cnn@2400", 1): (False, 0.8), ("bc-cnn@600", 0): (False, 0.4)}
    records = []
    for p, ss in REAL.items():
        for i, s in enumerate(ss):
            flag, final = shifted.get((p, i), (bool(s), 1.0 if s else 0.2))
            said = flag or final >= 0.8 or (p, i) == ("bc-cnn@150", 1)
            records.append(dict(record("oracle", p, i, s), imagined_success=flag, progress=[0.0, final / 2, final],
                                common_judge_success=said, common_judge_probability=0.9 if said else 0.1))
    got = judge_on_simulated_closed_loop(records, {"estimator": "common-judge", "judge": CLASSIFIER}, RESAMPLES, 0)
    truth = [r["imagined_success"] for r in records]
    said = [r["common_judge_success"] for r in records]
    assert got["judge_accuracy"].value == pytest.approx(np.mean(np.equal(truth, said)))
    assert got["judge_accuracy"].labels["truth"] == "simulator"
    fp = got["final_progress_false_positive"]
    assert (fp.n, fp.value) == (3, pytest.approx((0.8 + 0.8 + 0.2) / 3))
    tn = got["final_progress_true_negative"]
    assert tn.n == sum(1 for t, s_ in zip(truth, said) if not t and not s_)
    assert tn.value == pytest.approx(np.mean([r["progress"][-1] for r, t, s_ in zip(records, truth, said)
                                              if not t and not s_]))
    assert pt.simulated_judge_table(result) is None  # no row of the fixture has such entries
    ref = dataclasses.replace(result.models["oracle"], display_name="tokenized oracle",
                              metrics={**result.models["oracle"].metrics, **got})
    result = dataclasses.replace(result, models={**result.models, "tokenized-oracle": ref})
    t = table(tables_for(result), "policy_judge_closed_loop")
    assert [r.key for g in t.groups for r in g.rows] == ["tokenized-oracle"]
    row = row_of(t, "tokenized oracle")
    assert cell(t, row, "judge_accuracy").value == pytest.approx(got["judge_accuracy"].value)
    assert cell(t, row, "final_progress_false_positive").value == pytest.approx(fp.value)
    assert cell(t, row, "final_progress_true_negative").n == tn.n
    assert any("near-misses" in n for n in t.footnotes)


def test_p_value_cells_render_small_values_as_a_bound():
    from reports.render import _value_text
    from reports.table import Cell

    assert _value_text(Cell(value=0.0004, n=10, p_value=True)) == "<0.001"
    assert _value_text(Cell(value=0.0123, n=10, p_value=True)) == "0.012"
    assert _value_text(Cell(value=0.0004, n=10)) == "0.000"


def test_ranking_bold_and_paper_reference(runs):
    t = table(tables_for(runs["policy-eval"][1]), "policy_ranking")
    md = to_markdown(t)
    dwe = next(ln for ln in md.splitlines() if ln.startswith("| dworldeval "))
    toy = next(ln for ln in md.splitlines() if ln.startswith("| toy "))
    # dworldeval has the better r, ρ, τ and both MMRVs; seconds, p and the interval/range columns are never bold
    assert dwe.count("**") == 10 and "**" not in toy
    assert "**" not in next(ln for ln in md.splitlines() if ln.startswith("| oracle"))
    refs = {r.title: r for r in t.references}
    assert len(refs) == 4 and all("not measured by this harness" in title for title in refs)
    values = {(title.split(":")[1].split("(")[0].strip() + title.split("(")[1].split(")")[0], row.labels[0], k):
              c.value for title, ref in refs.items() for g in ref.groups for row in g.rows
              for k, c in zip([c.key for c in t.value_columns], row.cells) if c is not None}
    assert values == {("Fig. 6a", "dWorldEval (paper)", "mmrv"): 0.013,
                      ("Fig. 6b", "dWorldEval w/o history (paper)", "pearson_r"): 0.786,
                      ("Fig. 6b", "dWorldEval (paper)", "pearson_r"): 0.910,
                      ("Fig. 6c", "dWorldEval (paper)", "pearson_r"): 0.927,
                      ("Fig. 6d", "dWorldEval (paper)", "pearson_r"): 0.918}
    assert all(not r.contends for ref in t.references for g in ref.groups for r in g.rows)
    assert any("not tabulated in the paper" in n for n in t.footnotes)


def test_success_table_real_and_imagined_per_policy(runs):
    result = runs["policy-eval"][1]
    t = table(tables_for(result), "policy_success")
    assert [c.key for c in t.value_columns] == ["real", "imagined_oracle", "imagined_copy-last", "imagined_dworldeval",
                                                "imagined_toy", "judged_oracle", "judged_dworldeval"]
    headers = [c.header for c in t.value_columns]
    assert "dworldeval (progress token)" in headers and f"toy ({CLASSIFIER})" in headers
    assert f"oracle ({MODEL_VERDICT_JUDGE})" in headers
    for p in ORDERED:
        r = row_of(t, p)
        real = cell(t, r, "real")
        assert real.value == pytest.approx(np.mean(REAL[p]))
        m = metric(result, "oracle", "real_success", policy=p)
        assert (real.ci_low, real.ci_high, real.n) == (m.ci_low, m.ci_high, 4)
        assert cell(t, r, "imagined_copy-last").value == 0.0
    assert cell(t, row_of(t, "bc-cnn@150"), "imagined_dworldeval").value == 0.25  # the flipped episode
    assert cell(t, row_of(t, "alexnet-mlp@300"), "imagined_toy").value == 0.75
    assert "**" not in to_markdown(t)  # rows are policies: nothing is bolded
    assert all(not r.contends for g in t.groups for r in g.rows)


def test_progress_tables_real_vs_auto(runs):
    result = runs["progress"][1]
    tables = tables_for(result)
    assert [t.name for t in tables] == ["progress_real_vs_auto", "progress_ranking"]
    t = tables[0]
    assert "Fig. 5b" in t.title
    assert [c.key for c in t.value_columns] == ["real", "auto_dworldeval", "auto_dworldeval[no-memory]"]
    assert [r.labels[0] for g in t.groups for r in g.rows] == ORDERED
    for p in ORDERED:
        r = row_of(t, p)
        assert cell(t, r, "real").value == pytest.approx(np.mean(REAL[p]))
        expected = np.mean([imagined("dworldeval", p, i, s) for i, s in enumerate(REAL[p])])
        assert cell(t, r, "auto_dworldeval").value == pytest.approx(expected)
        assert cell(t, r, "auto_dworldeval").has_interval
    assert any("not tabulated in the paper" in n for n in t.footnotes)
    assert any("Human (imag.)" in n for n in t.footnotes)
    ranking = tables[1]
    assert [r.key for g in ranking.groups for r in g.rows] == ["oracle", "dworldeval", "dworldeval[no-memory]"]
    assert not ranking.references  # the paper's Fig. 6 numbers belong to policy_ranking only


def test_replay_table_confusion_counts_and_accuracy(runs):
    result = runs["policy-replay"][1]
    tables = tables_for(result)
    assert [t.name for t in tables] == ["policy_replay", "policy_success"]
    t = tables[0]
    assert [c.key for c in t.value_columns] == [
        "accuracy", "real_success_imagined_success", "real_success_imagined_failure", "real_failure_imagined_success",
        "real_failure_imagined_failure", *RANKING_KEYS, "judge_accuracy", "judge_precision", "judge_recall",
        "judge_specificity", "final_progress_false_positive", "final_progress_true_negative"]
    for key in MODELS["policy-replay"]:
        row = next(r for g in t.groups for r in g.rows if r.key == key)
        assert row.labels[1] == JUDGES[key]
        pairs = [(bool(s), imagined(key, p, i, s)) for p, ss in REPLAY_REAL.items() for i, s in enumerate(ss)]
        for rs, im in ((True, True), (True, False), (False, True), (False, False)):
            c = cell(t, row, f"real_{'success' if rs else 'failure'}_imagined_{'success' if im else 'failure'}")
            assert c.value == sum(1 for p in pairs if p == (rs, im)) and c.n == 16 and not c.has_interval
        acc = cell(t, row, "accuracy")
        m = metric(result, key, "replay_accuracy")
        assert acc.value == pytest.approx(np.mean([a == b for a, b in pairs]))
        assert (acc.ci_low, acc.ci_high) == (m.ci_low, m.ci_high)
    copy_last = next(r for g in t.groups for r in g.rows if r.key == "copy-last")
    assert cell(t, copy_last, "real_success_imagined_failure").value == 7  # 2 + 4 + 1 real successes, all missed
    toy = next(r for g in t.groups for r in g.rows if r.key == "toy")
    assert cell(t, toy, "real_failure_imagined_success").value == 1 and cell(t, toy, "accuracy").value == 15 / 16
    assert [c.header for c in t.value_columns][1:5] == ["success, success", "success, failure", "failure, success",
                                                        "failure, failure"]
    assert any("undefined (constant)" in n and "copy-last" in n for n in t.footnotes)
    success = tables[1]
    assert [r.labels[0] for g in success.groups for r in g.rows] == REPLAY_ORDERED
    assert cell(success, row_of(success, "expert"), "real").value == 1.0


# ---------------------------------------------------------------- figures

def assert_png(path: Path) -> None:
    assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(path) as im:
        assert im.format == "PNG" and im.width > 200 and im.height > 200


def test_figures_written_as_png(runs, tmp_path):
    for suite, fn, name in (("policy-eval", pf.ranking_scatter, pf.RANKING_FIGURE),
                            ("progress", pf.real_vs_auto, pf.REAL_VS_AUTO_FIGURE),
                            ("progress", pf.progress_curves, pf.PROGRESS_CURVES_FIGURE),
                            ("policy-eval", pf.progress_curves, pf.PROGRESS_CURVES_FIGURE)):
        run_dir, result = runs[suite]
        out = tmp_path / suite / fn.__name__
        out.mkdir(parents=True)
        png = fn(result, out, run_dir=run_dir) if fn is pf.progress_curves else fn(result, out)
        assert png == out / name
        assert_png(png)


def test_figure_text_names_r_undefined_and_judges(runs):
    result = runs["policy-eval"][1]
    assert pf.ranking_text(result.models["copy-last"]).startswith("r undefined (constant), MMRV = ")
    assert pf.ranking_text(result.models["oracle"]).startswith("r = 1.000")
    line = pf.judges_line(result, ["oracle", "dworldeval"])
    assert MODEL_VERDICT_JUDGE in line and PROGRESS_TOKEN_JUDGE in line


def test_figures_none_when_nothing_to_plot(runs, tmp_path):
    replay = runs["policy-replay"][1]  # no model with a progress token
    assert pf.real_vs_auto(replay, tmp_path) is None
    assert pf.progress_curves(replay, tmp_path, run_dir=runs["policy-replay"][0]) is None
    empty = RunResult.from_json({**replay.to_json(), "models": {}, "policies": {}})
    assert pf.ranking_scatter(empty, tmp_path) is None
    assert list(tmp_path.iterdir()) == []


def test_progress_curves_pick_a_success_and_a_failure(runs):
    run_dir, result = runs["progress"]
    records = [r for r in pf.read_records(run_dir) if r["model"] == "dworldeval"]
    picked = pf.pick_curves(result, records)
    # the best policy (bc-cnn@2400, all real successes) gives the success; it has no failure, so the next best
    # (bc-cnn@600) gives its first failed episode by key
    assert [(r["policy"], r["episode"], r["success"]) for r in picked] == [
        ("bc-cnn@2400", "pick-v3/seed-0001", True), ("bc-cnn@600", "pick-v3/seed-0002", False)]
    assert picked[0]["progress"] == SUCCESS_CURVE and picked[1]["real_progress"] == REAL_FAILURE_CURVE


def test_progress_curves_find_the_run_dir(runs, tmp_path):
    run_dir, result = runs["progress"]
    report = run_dir / "report_probe"
    report.mkdir(exist_ok=True)
    assert pf.find_run_dir(result, report) == run_dir.resolve()  # <run_dir>/<out>: the parent holds the run
    assert pf.progress_curves(result, report) == report / pf.PROGRESS_CURVES_FIGURE
    other = make_run(tmp_path / "other", "progress")  # same layout, another run: not taken for this one
    result2 = RunResult.from_json({**other.to_json(), "created": "2026-03-01T00:00:00+00:00"})
    assert pf.find_run_dir(result2, run_dir / "report_probe") is None
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    with pytest.warns(UserWarning, match="progress_curves: no run directory"):
        assert pf.progress_curves(result, elsewhere) is None


def test_torn_last_line_skipped(runs, tmp_path):
    run_dir, _ = runs["progress"]
    d = tmp_path / "torn"
    d.mkdir()
    text = (run_dir / "episodes.jsonl").read_text()
    (d / "episodes.jsonl").write_text(text + '{"model": "dworld')
    assert len(pf.read_records(d)) == len(text.splitlines())


# ---------------------------------------------------------------- build_report

@pytest.mark.parametrize("suite", list(MODELS))
def test_build_report_for_each_suite(runs, suite):
    run_dir, result = runs[suite]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the default layout finds episodes.jsonl: no warning
        html = build_report(run_dir)
    out = run_dir / "report"
    assert html == out / "report.html" and html.is_file()
    tables = tables_for(result)
    for t in tables:
        for ext in ("md", "tex", "csv"):
            assert (out / f"{t.name}.{ext}").is_file()
    expected = {"policy-eval": [pf.RANKING_FIGURE], "policy-replay": [],
                "progress": [pf.REAL_VS_AUTO_FIGURE, pf.PROGRESS_CURVES_FIGURE]}[suite]
    md = (out / "report.md").read_text()
    page = html.read_text()
    for name in expected:
        assert_png(out / name)
        assert f"]({name})" in md and name in page
    assert md.index(tables[0].title) < md.index(tables[-1].title)  # main table first
    assert not any("nan" in ln.lower() for ln in md.splitlines() if ln.startswith("|"))


def test_every_model_is_also_ranked_by_the_one_common_judge(runs):
    import metrics

    result = runs["policy-eval"][1]
    t = table(tables_for(result), "policy_ranking_common_judge")
    assert [r.key for g in t.groups for r in g.rows] == ["oracle", "copy-last", "dworldeval", "toy"]
    assert {r.labels[1] for g in t.groups for r in g.rows} == {CLASSIFIER}  # one judge for every row
    assert CLASSIFIER in t.title
    # the oracle under the judge: its one false positive on real frames costs r its 1.0
    real = [sum(REAL[p]) / 4 for p in ORDERED]
    oracle = [sum(judged("oracle", p, i, s) for i, s in enumerate(REAL[p])) / 4 for p in ORDERED]
    r_oracle = cell(t, row_of(t, "oracle"), "pearson_r").value
    assert r_oracle == pytest.approx(metrics.pearson_r(real, oracle)) and r_oracle < 1.0
    # dworldeval's frames fool the judge into success everywhere: r undefined under the judge, while its own
    # progress token ranks the policies well (the table above)
    assert math.isnan(cell(t, row_of(t, "dworldeval"), "pearson_r").value)
    assert any(n.startswith("Pearson r of dworldeval: undefined") and "1.000 for every policy" in n
               for n in t.footnotes)
    assert not any(n.startswith("Judge:") for n in t.footnotes)  # one judge: the table's own note names it
    own = table(tables_for(result), "policy_ranking")
    assert cell(own, row_of(own, "dworldeval"), "pearson_r").value > 0.9
    # the models the judge already decides for have the same numbers in both tables
    for key in ("copy-last", "toy"):
        for col in ("pearson_r", "mmrv", "mmrv_sign"):
            a, b = cell(own, row_of(own, key), col).value, cell(t, row_of(t, key), col).value
            assert a == b or (math.isnan(a) and math.isnan(b))
    s = table(tables_for(result), "policy_success")
    assert [c.key for c in s.value_columns if c.key.startswith("judged_")] == ["judged_oracle", "judged_dworldeval"]
    row = next(r for g in s.groups for r in g.rows if r.labels[0] == "bc-cnn@150")
    assert cell(s, row, "judged_dworldeval").value == 1.0 and cell(s, row, "judged_oracle").value == 0.25


def test_replay_table_measures_the_common_judge_on_imagined_frames(runs):
    result = runs["policy-replay"][1]
    t = table(tables_for(result), "policy_replay")
    pairs = {m: [(bool(s), judged(m, p, i, s)) for p, ss in REPLAY_REAL.items() for i, s in enumerate(ss)]
             for m in MODELS["policy-replay"]}
    for key, got in pairs.items():
        row = row_of(t, key)
        tp = sum(1 for real, said in got if real and said)
        assert cell(t, row, "judge_accuracy").value == pytest.approx(sum(real == said for real, said in got) / 16)
        said_yes, real_yes = sum(s for _, s in got), sum(r for r, _ in got)
        prec = cell(t, row, "judge_precision")
        assert (prec.n, cell(t, row, "judge_recall").n) == (said_yes, real_yes)
        if said_yes:
            assert prec.value == pytest.approx(tp / said_yes)
        assert cell(t, row, "judge_recall").value == pytest.approx(tp / real_yes)
        assert cell(t, row, "judge_specificity").value == pytest.approx(
            sum(1 for real, said in got if not real and not said) / (16 - real_yes))
    assert cell(t, row_of(t, "oracle"), "judge_accuracy").value == pytest.approx(15 / 16)
    # the judge's one false positive on the oracle's frames is a real failure whose run ended at progress .2; the
    # progress columns are descriptive, never bolded
    fp = cell(t, row_of(t, "oracle"), "final_progress_false_positive")
    assert (fp.n, fp.value, fp.higher_is_better) == (1, pytest.approx(REAL_FAILURE_CURVE[-1]), None)
    copy_last = cell(t, row_of(t, "copy-last"), "final_progress_true_negative")  # calls nothing successful
    assert copy_last.n == sum(1 for ss in REPLAY_REAL.values() for s in ss if not s)
    assert copy_last.value == pytest.approx(REAL_FAILURE_CURVE[-1])
