"""The report tables of the policy-evaluation suites (``harness.suites.policy_eval``), built from a ``RunResult``.

    policy-eval    policy_ranking (Fig. 6: Pearson r and MMRV per model), policy_success (real vs imagined success
                   per policy), progress_real_vs_auto (Fig. 5b, where a model decides success by its progress token)
    policy-replay  policy_replay (accuracy and confusion counts per model, r and MMRV), policy_success
    progress       progress_real_vs_auto (Fig. 5b), progress_ranking (r and MMRV of the progress models)

Entries are selected by ``metric`` and ``labels`` (``find_metric``): ``real_success`` / ``imagined_success`` with
``{"policy": id}``, the ranking statistics with ``{"over": "policies"}``, each with ``"estimator": None`` (the
model's own estimate: no such label) or ``"estimator": "common-judge"`` (the one success judge's verdicts), the
per-policy timings, and in replay runs ``replay_accuracy``, the ``confusion`` counts (``{"real": ...,
"imagined": ...}``) and the common judge's ``judge_*`` entries. Every row names what
decided its model's imagined success (``ModelResult.progress_judge``). The paper shows Figs. 5 and 6 as plots; the
few numbers its text states are the reference blocks of ``policy_ranking`` (paper_reference.toml).
"""

from __future__ import annotations

import math
from typing import Callable

from harness.judges import PROGRESS_TOKEN_JUDGE
from harness.policy_eval.runner import MODEL_VERDICT_JUDGE
from harness.results import MetricValue, ModelResult, RunResult
from harness.suites.policy_eval import COMMON_JUDGE, FINAL_PROGRESS_BY_VERDICT, policy_sort_key
from reports.table import Cell, LabelColumn, Row, RowGroup, Table, ValueColumn
from reports.tables import (BASELINE_ROLES, JUDGE, METHOD, find_metric, from_scratch_note, judge_description,
                            ordered_keys, provenance, reference_blocks)

POLICY = LabelColumn("policy", "Policy")
#: the entries of the model's own estimate (no ``estimator`` label), and those of the common judge
RANKING = {"over": "policies", "estimator": None}
JUDGED_RANKING = {"over": "policies", "estimator": COMMON_JUDGE}
#: the confusion entries' labels, in the order the columns show them (real, imagined)
CONFUSION = (("success", "success"), ("success", "failure"), ("failure", "success"), ("failure", "failure"))


# ---------------------------------------------------------------- policies

def policy_family(policy_id: str) -> str:
    key = policy_sort_key(policy_id)
    return key[1] if key[0] == 0 else "state-based"


def policy_ids(result: RunResult) -> list[str]:
    """Every policy the run ranked (``result.policies`` and the policies its entries name), ordered."""
    found = set(result.policies)
    for mr in result.models.values():
        for m in mr.metrics.values():
            if m.metric in ("real_success", "imagined_success") and "policy" in m.labels:
                found.add(str(m.labels["policy"]))
    return sorted(found, key=policy_sort_key)


def real_rates(result: RunResult) -> dict[str, MetricValue]:
    """Policy -> its real success entry, from the first model (baselines first) that has one: every model's real
    rates come from the same simulator runs (the policy's real store)."""
    out: dict[str, MetricValue] = {}
    for key in ordered_keys(result):
        for p in policy_ids(result):
            if p not in out and (m := find_metric(result.models[key], "real_success", {"policy": p})):
                out[p] = m
    return out


def real_rates_disagree(result: RunResult) -> list[str]:
    """Policies whose real success entries differ between models (should not happen: one note per policy)."""
    out = []
    for p in policy_ids(result):
        seen = {(round(m.value, 6), m.n) for mr in result.models.values()
                if (m := find_metric(mr, "real_success", {"policy": p})) and not math.isnan(m.value)}
        if len(seen) > 1:
            out.append(p)
    return out


def imagined_rate(model: ModelResult, policy: str, estimator: str | None = None) -> MetricValue | None:
    """A policy's imagined success rate under the model's own estimate, or ``estimator=COMMON_JUDGE``'s."""
    return find_metric(model, "imagined_success", {"policy": policy, "estimator": estimator})


def common_judge_name(result: RunResult) -> str | None:
    """The name of the judge that judged every model's rollouts (None when the run has no such entries)."""
    for mr in result.models.values():
        for m in mr.metrics.values():
            if m.labels.get("estimator") == COMMON_JUDGE:
                return str(m.labels.get("judge", "success judge"))
    return None


def progress_token_keys(result: RunResult) -> list[str]:
    """The models whose imagined success is their progress token at the final step (the paper's Auto)."""
    return [k for k in ordered_keys(result) if result.models[k].progress_judge == PROGRESS_TOKEN_JUDGE]


# ---------------------------------------------------------------- cells, text

def stat_cell(m: MetricValue) -> Cell:
    """A bootstrap aggregate: value, 95% interval, n, direction (bold where it is best)."""
    return Cell.measured(m)


def plain_cell(m: MetricValue) -> Cell:
    """A number with no interval that is never bolded (seconds, the real rates beside imagined ones)."""
    return Cell(value=m.value, n=m.n, higher_is_better=None, integer=True)


def interval_cell(m: MetricValue) -> Cell:
    """A bootstrap aggregate shown with its interval, never bolded (rows that are policies, not rivals)."""
    return Cell(value=m.value, ci_low=m.ci_low, ci_high=m.ci_high, n=m.n, higher_is_better=None)


def count_cell(m: MetricValue) -> Cell:
    """A count (confusion matrix): the value, n = all episodes, no interval, never bolded."""
    return Cell(value=m.value, n=m.n, higher_is_better=None, integer=True)


def fmt(x: float) -> str:
    return "—" if math.isnan(x) else f"{x:.3f}"


def judge_text(name: str) -> str:
    """What a judge named ``name`` (``ModelResult.progress_judge``) is, for a table's note."""
    if name == MODEL_VERDICT_JUDGE:
        return ("the model's own success output after the final chunk (the oracle's: the simulator's success "
                "flag).")
    if name == PROGRESS_TOKEN_JUDGE:
        return ("the model's progress token: the rollout succeeds when the progress it predicts after the final "
                "chunk is 1.0 (Sec. 4.2.3, the paper's Auto).")
    return judge_description(name)


def judge_note(result: RunResult, keys: list[str]) -> str | None:
    judges = []
    for k in keys:
        j = result.models[k].progress_judge
        if j and j not in judges:
            judges.append(j)
    if not judges:
        return None
    return ("Judge: what decided a model's imagined success. " + " ".join(f"{j}: {judge_text(j)}" for j in judges))


#: the reference rows' roles in a ranking (the video tables' "floor" oracle is the ceiling here)
POLICY_ROLES = {"oracle": "ceiling: the simulator itself", "copy-last": "no-dynamics baseline",
                "tokenized-oracle": "exact dynamics, seen through the model's tokens",
                "vae-oracle": "exact dynamics, seen through the baselines' VAE"}


def model_label(model: ModelResult) -> str:
    role = POLICY_ROLES.get(model.adapter) or BASELINE_ROLES.get(model.adapter)
    return f"{model.display_name} ({role})" if role else model.display_name


def judge_name(model: ModelResult) -> str:
    return model.progress_judge or "—"


def undefined_r_reason(result: RunResult, model: ModelResult, estimator: str | None = None) -> str:
    """Why a model's Pearson r is NaN: which of its per-policy rates is constant."""
    real = real_rates(result)
    pairs = [(real[p].value, im.value) for p in policy_ids(result)
             if p in real and (im := imagined_rate(model, p, estimator))]
    if len(pairs) < 2:
        return f"fewer than two policies have real and imagined rates ({len(pairs)})"
    reals, imagined = {round(r, 9) for r, _ in pairs}, {round(s, 9) for _, s in pairs}
    if len(imagined) == 1:
        return (f"its imagined success rate is {fmt(pairs[0][1])} for every policy, so the correlation has no "
                "value")
    if len(reals) == 1:
        return f"the real success rate is {fmt(pairs[0][0])} for every policy, so the correlation has no value"
    return "the rates leave the correlation undefined"


def undefined_r_notes(result: RunResult, keys: list[str], estimator: str | None = None) -> list[str]:
    out = []
    for k in keys:
        m = find_metric(result.models[k], "pearson_r", {"over": "policies", "estimator": estimator})
        if m is not None and math.isnan(m.value):
            mr = result.models[k]
            out.append(f"Pearson r of {model_label(mr)}: undefined (constant): "
                       f"{undefined_r_reason(result, mr, estimator)} (— in the table, NaN in the CSV; its MMRV is "
                       "still defined).")
    return out


#: a row whose imagined successes number fewer than this many a policy is said to rest on few events: its r
#: and permutation p move a lot with one episode more or less (a row of 12 policies with 11 successes in 360
#: episodes read r = .66, p = .006 while the common judge called none of them successful)
FEW_SUCCESSES_PER_POLICY = 1


def few_successes_notes(result: RunResult, keys: list[str], estimator: str | None = None) -> list[str]:
    """Rows whose defined r rests on fewer imagined successes than ``FEW_SUCCESSES_PER_POLICY`` a policy."""
    out = []
    policies = policy_ids(result)
    for k in keys:
        mr = result.models[k]
        r = find_metric(mr, "pearson_r", {"over": "policies", "estimator": estimator})
        rates = [m for p in policies if (m := imagined_rate(mr, p, estimator)) is not None]
        if r is None or math.isnan(r.value) or not rates:
            continue
        successes = round(sum(m.value * m.n for m in rates))
        episodes = sum(m.n for m in rates)
        if successes < FEW_SUCCESSES_PER_POLICY * len(rates):
            out.append(f"Pearson r of {model_label(mr)} rests on {successes} imagined successes in {episodes} "
                       f"episodes (fewer than {FEW_SUCCESSES_PER_POLICY} a policy): one episode more or less moves "
                       "it, and its permutation p, a lot.")
    return out


BASELINE_NOTES = {
    "oracle": "the simulator itself as the world model: the policy acts on simulator frames and the simulator's "
              "success flag decides (the ceiling: imagined equals real up to the simulator's nondeterminism)",
    "copy-last": "repeats o_0 whatever the actions, so the policy sees a frozen scene and the judge sees o_0 (the "
                 "no-dynamics baseline: its imagined success cannot depend on the policy)",
}


#: the closed-loop reference rows (``[policies] explaining_rows``): what each one is
EXPLAINING_NOTES = {
    "tokenized-oracle": "the simulator executes the policy's actions, and the policy sees its frames encoded and "
                        "decoded by dworldeval's own tokenizer; the simulator's flag decides",
    "vae-oracle": "the same through the baselines' shared VAE",
}
EXPLAINING = ("Their gap to the oracle is what the model's representation alone does to the policy (observation "
              "shift, dynamics exact); the model's gap to them is its dynamics. A \"w/o memory\" row is the model "
              "without its history frames (Fig. 6 b-d).")


def policy_notes(result: RunResult, keys: list[str], bold: str | None, estimator: str | None = None) -> list[str]:
    """The notes every policy table carries: bold, judges, the reference rows, undefined r, skipped models
    (``estimator``: the table's rates are the common judge's, not each model's own)."""
    notes = [f"Bold: {bold}; baseline and paper rows are never bolded." if bold else
             "No bold: the rows are policies, not world models competing with each other."]
    if estimator is None and (j := judge_note(result, keys)) is not None:
        notes.append(j)
    adapters = {result.models[k].adapter for k in keys}
    for adapter, text in BASELINE_NOTES.items():
        notes.append(f"{adapter}: {text}." if adapter in adapters else
                     f"No {adapter} row: this run did not include the {adapter} adapter, which {text}.")
    if coded := sorted(adapters & set(EXPLAINING_NOTES)):
        notes.append(" ".join(f"{adapter}: {EXPLAINING_NOTES[adapter]}." for adapter in coded) + " " + EXPLAINING)
    if (scratch := from_scratch_note(result, keys)) is not None:
        notes.append(scratch)
    notes += undefined_r_notes(result, keys, estimator)
    notes += few_successes_notes(result, keys, estimator)
    if bad := real_rates_disagree(result):
        notes.append("Real success differs between the models' entries for " + ", ".join(bad) + "; the first "
                     "model's (baselines first) is shown (the real rates should come from one simulator store).")
    notes += [f"Not run in this suite: {name} ({why})." for name, why in sorted(result.skipped_models.items())]
    return notes


def policy_provenance(result: RunResult) -> list[str]:
    """``provenance`` plus what was ranked: the policies and how each was evaluated."""
    lines = provenance(result)
    policies = policy_ids(result)
    cfg = result.config.get("policies") or {}
    how = []
    if "episodes_per_task" in cfg:
        how.append(f"{cfg['episodes_per_task']} test seeds per task")
    if "max_steps" in cfg:
        how.append(f"up to {cfg['max_steps']} steps")
    if "chunk" in result.config:
        how.append(f"chunks of Δ = {result.config['chunk']}")
    executor = result.config.get("executor")
    if isinstance(executor, dict) and executor.get("executor"):
        how.append(f"executor {executor['executor']}")
    lines.append(f"Policies ({len(policies)}): {', '.join(policies) or 'none'}"
                 + (f"; evaluated on {', '.join(how)}." if how else "."))
    return lines


def policy_warnings(result: RunResult) -> list[str]:
    if "random" not in result.metric_backbone:
        return []
    alexnet = [p for p in policy_ids(result)
               if (result.policies.get(p) or {}).get("architecture", policy_family(p)).startswith("alexnet")]
    if not alexnet:
        return []
    return [f"metric backbone {result.metric_backbone}: the AlexNet trunk is randomly initialised (pretrained "
            f"weights were unavailable), so the policies on its features ({', '.join(alexnet)}) are not the ones a "
            "run on lpips[alex] ranks; compare their rates only with runs on the same backbone."]


def make_policy_table(result: RunResult, name: str, title: str, label_columns: list[LabelColumn],
                      value_columns: list[ValueColumn], groups: list[RowGroup], notes: list[str],
                      keys: list[str], bold: str | None, estimator: str | None = None) -> Table:
    references = reference_blocks(name, label_columns, value_columns)
    footnotes = list(notes) + policy_notes(result, keys, bold, estimator)
    cells = [c for g in groups for r in g.rows for c in r.cells]
    cells += [c for ref in references for g in ref.groups for r in g.rows for c in r.cells]
    if any(c is None for c in cells):
        footnotes.append("Blank cell: not part of that row's source (not measured in this run, or not reported "
                         "by the paper).")
    return Table(name=name, title=title, provenance=policy_provenance(result), label_columns=label_columns,
                 value_columns=value_columns, groups=groups, references=references,
                 warnings=policy_warnings(result), footnotes=footnotes)


# ---------------------------------------------------------------- one row per model

Column = tuple[ValueColumn, str, dict, Callable[[MetricValue], Cell]]


def model_groups(result: RunResult, keys: list[str], columns: list[Column],
                 judge_label: Callable[[ModelResult], str] | None = None) -> list[RowGroup]:
    """One row per model (Method, Judge: ``judge_label``, by default what decided the model's imagined success),
    the baselines' group first (a \\midrule between, as Table 1)."""
    rows = []
    for k in keys:
        mr = result.models[k]
        entries = [find_metric(mr, metric, labels) for _, metric, labels, _ in columns]
        if all(e is None for e in entries):
            continue  # no policy-evaluation entries (e.g. a model of another suite's file)
        cells = tuple(None if e is None else make(e) for e, (_, _, _, make) in zip(entries, columns))
        rows.append(Row((model_label(mr), (judge_label or judge_name)(mr)), cells,
                        contends=mr.adapter not in BASELINE_ROLES, key=k))
    baselines, models = [r for r in rows if not r.contends], [r for r in rows if r.contends]
    return [RowGroup.of(rs) for rs in (baselines, models) if rs]


def arrow_of(result: RunResult, metric: str, default: bool) -> str:
    for mr in result.models.values():
        for m in mr.metrics.values():
            if m.metric == metric:
                return "↑" if m.higher_is_better else "↓"
    return "↑" if default else "↓"


def ranking_columns(result: RunResult, labels: dict = RANKING) -> list[Column]:
    """r with its bootstrap and Fisher-z intervals, permutation p and leave-one-run-out range; ρ, τ; MMRV under
    both conventions (docs/metrics.md#ranking-over-few-policies); of the entries with ``labels`` (the model's own
    estimate, or ``JUDGED_RANKING``)."""
    def col(key, metric, header, make, group="Across policies"):
        return (ValueColumn(key, header, group), metric, labels, make)

    a = lambda metric, default: arrow_of(result, metric, default)  # noqa: E731
    return [col("pearson_r", "pearson_r", f"Pearson r ({a('pearson_r', True)})", stat_cell),
            col("pearson_r_fisher_z", "pearson_r_fisher_z", "r, Fisher-z interval", interval_cell),
            col("permutation_p", "permutation_p", "r's permutation p (↓)", p_value_cell),
            col("r_loro_min", "pearson_r_leave_one_run_out", "r, one run left out: min", range_end_cell("low")),
            col("r_loro_max", "pearson_r_leave_one_run_out", "r, one run left out: max", range_end_cell("high")),
            col("spearman_rho", "spearman_rho", f"Spearman ρ ({a('spearman_rho', True)})", stat_cell),
            col("kendall_tau", "kendall_tau", f"Kendall τ ({a('kendall_tau', True)})", stat_cell),
            col("mmrv", "mmrv", f"MMRV, ties count ({a('mmrv', False)})", stat_cell),
            col("mmrv_sign", "mmrv_sign", f"MMRV, ties never count ({a('mmrv_sign', False)})", stat_cell)]


def p_value_cell(m: MetricValue) -> Cell:
    """A permutation p-value: no interval, never bolded, shown as "<0.001" below that."""
    return Cell(value=m.value, n=m.n, higher_is_better=None, p_value=True)


def range_end_cell(end: str) -> Callable[[MetricValue], Cell]:
    """One end of a range stored as an entry's interval (leave-one-run-out: ``ci_low`` min, ``ci_high`` max)."""
    def make(m: MetricValue) -> Cell:
        return Cell(value=m.ci_low if end == "low" else m.ci_high, n=int(m.labels.get("runs", m.n)),
                    higher_is_better=None)
    return make


def timing_columns() -> list[Column]:
    return [(ValueColumn("imagined_seconds", "Imagined", "Seconds per policy"), "imagined_seconds_per_policy", {},
             plain_cell),
            (ValueColumn("simulator_seconds", "Simulator", "Seconds per policy"), "simulator_seconds_per_policy", {},
             plain_cell)]


#: what the ranking columns are (every table that has them), and the timing columns (the ranking tables)
RANKING_NOTE = ("Pearson r, Spearman ρ, Kendall τ-b and MMRV (mean maximum rank violation, SIMPLER) compare the "
                "policies' real success rates with their imagined ones (n = policies); their ± are bootstrap 95% "
                "intervals over policies. Beside r: its Fisher-z 95% interval, its permutation p (the share of all "
                "pairings of imagined with real rates whose r is at least the observed one: exact up to 10 "
                "policies), and the smallest and largest r with the policies of one training run left out (n = "
                "runs; snapshots of one run are not independent). MMRV, ties count: SIMPLER's code, a pair tied on "
                "one side only is a violation; MMRV, ties never count: SIMPLER's paper equation, under which a "
                "constant estimator scores 0 (docs/metrics.md).")
TIMING_NOTE = ("Seconds per policy: mean wall-clock time to evaluate one policy on all evaluation episodes, imagined "
               "by this model (its jobs' time, the success judge included where one decides) against the "
               "simulator's own run of the policy.")


def sampled_p_notes(result: RunResult, keys: list[str]) -> list[str]:
    """Say where a permutation p was sampled, not enumerated (more policies than ``EXACT_PERMUTATION_MAX``)."""
    from metrics.ranking import EXACT_PERMUTATION_MAX, PERMUTATION_SAMPLES

    sampled = [model_label(result.models[k]) for k in keys
               for labels in (RANKING, JUDGED_RANKING)
               if (m := find_metric(result.models[k], "permutation_p", labels)) and m.labels.get("exact") is False]
    sampled = list(dict.fromkeys(sampled))
    if not sampled:
        return []
    return [f"Permutation p of {', '.join(sampled)}: sampled ({PERMUTATION_SAMPLES:,} random pairings and the "
            f"observed one), since more than {EXACT_PERMUTATION_MAX} policies make enumerating them all too long."]


def ranking_table(result: RunResult, name: str, title: str, notes: list[str]) -> Table:
    keys = ordered_keys(result)
    notes = [*notes, *sampled_p_notes(result, keys)]
    columns = ranking_columns(result) + timing_columns()
    return make_policy_table(result, name, title, [METHOD, JUDGE], [c[0] for c in columns],
                             model_groups(result, keys, columns), [f"{RANKING_NOTE} {TIMING_NOTE}", *notes], keys,
                             "best Pearson r and MMRV among the world models under test")


def common_judge_ranking_table(result: RunResult, name: str) -> Table | None:
    """The same ranking with every model's rollouts judged by the one success judge (None without such entries)."""
    judge = common_judge_name(result)
    if judge is None:
        return None
    keys = ordered_keys(result)
    columns = ranking_columns(result, JUDGED_RANKING)
    notes = [RANKING_NOTE,
             f"Every model's imagined rollouts judged alike: the success judge ({judge}) on the final imagined "
             "third-person frame decides imagined success for every row, whatever the model's own estimate (its own "
             "success output or progress token, in the table above), so the rows can be compared with each other. "
             "The judge's accuracy on each model's imagined frames is in the policy-replay suite's table"
             + (", and on the closed-loop frames of the rows with the simulator's dynamics in "
                "policy_judge_closed_loop below." if simulated_judge_keys(result) else "."),
             *sampled_p_notes(result, keys)]
    return make_policy_table(result, name, f"Policy ranking, every model judged by the one success judge ({judge})",
                             [METHOD, JUDGE], [c[0] for c in columns],
                             model_groups(result, keys, columns, judge_label=lambda mr: judge), notes, keys,
                             "best Pearson r and MMRV among the world models under test", estimator=COMMON_JUDGE)


FIG6_NOTE = ("Paper Fig. 6 is a set of scatter plots (real vs imagined success per policy): its values are not "
             "tabulated in the paper. The reference blocks hold only the numbers its text states (Sec. 4.3: MMRV of "
             "dWorldEval in panel a, Pearson r in panels b-d); the text gives the baselines' MMRV only as \"up to "
             "0.039\", which is no row.")


# ---------------------------------------------------------------- one row per policy

def policy_groups(result: RunResult, fill: Callable[[str], tuple[Cell | None, ...] | None]) -> list[RowGroup]:
    """One row per policy, one block per family (a \\cmidrule between): ``bc-cnn@150, @600, @2400 | ...``."""
    blocks: list[list[Row]] = []
    family = None
    for p in policy_ids(result):
        cells = fill(p)
        if cells is None or all(c is None for c in cells):
            continue
        if not blocks or policy_family(p) != family:
            blocks.append([])
            family = policy_family(p)
        blocks[-1].append(Row((p,), cells, contends=False, key=""))
    return [RowGroup(blocks=blocks)] if blocks else []


def success_table(result: RunResult) -> Table:
    """Real vs each model's imagined success rate per policy (bootstrap intervals over episodes)."""
    keys = [k for k in ordered_keys(result) if any(imagined_rate(result.models[k], p) for p in policy_ids(result))]
    judge = common_judge_name(result)
    # the common judge's rates of the models it does not already decide for
    judged = [k for k in keys if judge is not None and judge_name(result.models[k]) != judge
              and any(imagined_rate(result.models[k], p, COMMON_JUDGE) for p in policy_ids(result))]
    columns = [ValueColumn("real", "Real (simulator)", "Success rate")]
    columns += [ValueColumn(f"imagined_{k}", f"{result.models[k].display_name} ({judge_name(result.models[k])})",
                            "Imagined success rate") for k in keys]
    columns += [ValueColumn(f"judged_{k}", f"{result.models[k].display_name} ({judge})",
                            "Imagined success rate, the common judge") for k in judged]

    notes = ["Per policy: the share of evaluation episodes that succeed in the simulator (Real) and in each model's "
             "imagined rollouts (column header: model (judge)); intervals are bootstrap 95% intervals over episodes. "
             "Policies ordered by family, then training updates (alexnet-mlp, bc-cnn, bc-cnn-small, then any "
             "state-based policy); one block per family."]
    if judged:
        notes.append(f"Imagined success rate, the common judge: the same rollouts judged by the success judge "
                     f"({judge}) instead of the model's own estimate, for the models whose own estimate is another.")
    return make_policy_table(result, "policy_success", "Real vs imagined success per policy", [POLICY], columns,
                             policy_groups(result, real_then_imagined(result, keys, judged)), notes, keys, None)


def real_then_imagined(result: RunResult, keys: list[str], judged: list[str] = ()
                        ) -> Callable[[str], tuple[Cell | None, ...]]:
    """A policy's row cells: its real rate, then each model's imagined rate (None where a model has none), then
    the common judge's rate of each model in ``judged``."""
    real = real_rates(result)

    def fill(p: str) -> tuple[Cell | None, ...]:
        cells = [interval_cell(real[p]) if p in real else None]
        cells += [None if (m := imagined_rate(result.models[k], p)) is None else interval_cell(m) for k in keys]
        cells += [None if (m := imagined_rate(result.models[k], p, COMMON_JUDGE)) is None else interval_cell(m)
                  for k in judged]
        return tuple(cells)

    return fill


def real_vs_auto_table(result: RunResult) -> Table:
    """Paper Fig. 5b as a table: Real and Auto (the progress token's verdict) per policy checkpoint."""
    keys = progress_token_keys(result)
    auto = {k: f"Auto (imag.): {result.models[k].display_name}" if len(keys) > 1 else "Auto (imag.)" for k in keys}
    columns = [ValueColumn("real", "Real")] + [ValueColumn(f"auto_{k}", auto[k]) for k in keys]

    notes = ["Real: the policy's success rate in the simulator; Auto (imag.): the share of its imagined closed-loop "
             "rollouts whose progress token after the final chunk is 1.0 (Sec. 4.2.3); bootstrap 95% intervals over "
             "episodes. The paper's Human (imag.) estimator (manual grading of the final imagined frame) is not "
             "measured by this harness.",
             "Paper Fig. 5b (checkpoints of π0 on LIBERO suites) is a bar plot only: not tabulated in the paper, so "
             "there are no paper numbers to compare with."]
    if not keys:
        notes.append("No Auto column: no model of this run decides success by its progress token (models with a "
                     "progress output: dWorldEval).")
    return make_policy_table(result, "progress_real_vs_auto", "Real vs Auto success per policy checkpoint (paper "
                             "Fig. 5b layout)", [POLICY], columns, policy_groups(result, real_then_imagined(result, keys)),
                             notes, keys, None)


# ---------------------------------------------------------------- the suites' builders

def policy_eval_tables(result: RunResult) -> list[Table]:
    """policy-eval: the ranking (Fig. 6), real vs imagined per policy, and Fig. 5b where a model has a progress
    token."""
    tables = [ranking_table(result, "policy_ranking", "Policy ranking (paper Fig. 6)",
                            ["Closed loop (Sec. 3.1, policy evaluation via imagination): each policy acts on the "
                             "model's imagined frames, chunk by chunk, from the real o_0 of every evaluation episode "
                             "up to its horizon.", FIG6_NOTE]),
              success_table(result)]
    if (judged := common_judge_ranking_table(result, "policy_ranking_common_judge")) is not None:
        tables.insert(1, judged)
    if (simulated := simulated_judge_table(result)) is not None:
        tables.append(simulated)
    if progress_token_keys(result):
        tables.append(real_vs_auto_table(result))
    return tables


def judge_columns(result: RunResult, labels: dict) -> list[Column]:
    """The common judge against each imagined rollout's truth: accuracy, precision, recall, specificity; then the
    simulator's mean final progress of its false positives and of its true negatives (near-misses or not)."""
    group = "The common judge on imagined frames"
    columns: list[Column] = [(ValueColumn(key, f"{header} ({arrow_of(result, key, True)})", group), key, labels,
                              stat_cell)
                             for key, header in (("judge_accuracy", "Accuracy"), ("judge_precision", "Precision"),
                                                 ("judge_recall", "Recall"), ("judge_specificity", "Specificity"))]
    columns += [(ValueColumn(f"final_progress_{cell}", header, "Final progress (simulator) of the true failures it "
                             "calls"), FINAL_PROGRESS_BY_VERDICT, {**labels, "judged": judged}, interval_cell)
                for cell, judged, header in (("false_positive", "success", "success (false positives)"),
                                             ("true_negative", "failure", "failure (true negatives)"))]
    return columns


JUDGE_COLUMNS_NOTE = ("Accuracy over all rollouts, precision over those it calls successful, recall (sensitivity) "
                      "over the true successes, specificity over the true failures, with bootstrap 95% intervals and "
                      "n = the rollouts each averages. Final progress: the simulator's progress label at the last "
                      "step, averaged over the true failures the judge calls successful (its false positives) and "
                      "over those it calls failed; false positives near 1 are near-misses, the look of a success "
                      "that the task's predicate does not grant. Where the better policies produce more of them, "
                      "a judged r can rise while the judge is wrong.")


def simulated_judge_keys(result: RunResult) -> list[str]:
    """The rows with the common judge scored against their own simulator flag (closed loop, truth known)."""
    return [k for k in ordered_keys(result)
            if find_metric(result.models[k], "judge_accuracy", {"truth": "simulator"}) is not None]


def simulated_judge_table(result: RunResult) -> Table | None:
    """policy-eval: the common judge measured on the closed-loop frames of the rows whose dynamics are the
    simulator's (None when no row has such entries)."""
    judge = common_judge_name(result)
    keys = simulated_judge_keys(result)
    if judge is None or not keys:
        return None
    columns = judge_columns(result, {"estimator": COMMON_JUDGE, "truth": "simulator"})
    notes = [f"The common judge ({judge}) in the closed loop itself, where the truth of each imagined rollout is "
             "known: these rows' dynamics are the simulator's (the oracle; the reference rows that show the policy "
             "the simulator's frames through a model's representation), so each rollout's own simulator flag is "
             "its truth and the judge reads the very frames it is scored on. " + JUDGE_COLUMNS_NOTE]
    return make_policy_table(result, "policy_judge_closed_loop", "The common judge on closed-loop frames whose "
                             "truth is known (not in the paper)", [METHOD, JUDGE], [c[0] for c in columns],
                             model_groups(result, keys, columns, judge_label=lambda mr: judge), notes, keys, None,
                             estimator=COMMON_JUDGE)


def policy_replay_tables(result: RunResult) -> list[Table]:
    """policy-replay: per model accuracy, confusion counts, r and MMRV; real vs imagined per policy."""
    keys = ordered_keys(result)
    columns: list[Column] = [(ValueColumn("accuracy", f"Accuracy ({arrow_of(result, 'replay_accuracy', True)})"),
                              "replay_accuracy", {}, stat_cell)]
    columns += [(ValueColumn(f"real_{r}_imagined_{i}", f"{r}, {i}", "Episodes (real, imagined)"), "confusion",
                 {"real": r, "imagined": i}, count_cell) for r, i in CONFUSION]
    columns += ranking_columns(result)
    judge = common_judge_name(result)
    # the entries against the real verdict only (no truth label), not a closed-loop row's
    columns += judge_columns(result, {"estimator": COMMON_JUDGE, "truth": None})
    notes = ["Not in the paper: a diagnostic of this harness. The actions each policy took in the simulator are fed "
             "to the model open loop from the same o_0; its imagined success is compared with the real one episode "
             "by episode. Accuracy: share of episodes where they agree (bootstrap 95% interval over episodes). "
             "Episodes: counts of the confusion matrix over every policy's episodes (n = all episodes); "
             "(success, failure) is a false negative of the model, (failure, success) a false positive.",
             RANKING_NOTE + " State-based policies (expert, noise-*) can be "
             "replayed, so they are ranked here too (a run of their own each).",
             f"The common judge on imagined frames: the success judge ({judge or 'none in this run'}) on each "
             "model's final imagined frame, against the truth of each rollout (the simulator's verdict on the same "
             "actions). " + JUDGE_COLUMNS_NOTE + " Its accuracy on real frames (the oracle's row) is the ceiling; "
             "a model whose row falls far below it is ranked mostly by the judge's errors on its frames."]
    notes += sampled_p_notes(result, keys)
    main = make_policy_table(result, "policy_replay", "Replay agreement: imagined vs real success per episode "
                             "(not in the paper)", [METHOD, JUDGE], [c[0] for c in columns],
                             model_groups(result, keys, columns), notes, keys,
                             "best accuracy, Pearson r and MMRV among the world models under test")
    return [main, success_table(result)]


def progress_tables(result: RunResult) -> list[Table]:
    """progress: Fig. 5b (Real vs Auto per checkpoint), then r and MMRV of the progress models."""
    ranking = ranking_table(result, "progress_ranking", "Policy ranking of the progress models (supplementary)",
                            ["The progress suite is policy-eval for the models with a progress output (closed loop "
                             "on imagined frames)."])
    return [real_vs_auto_table(result), ranking]
