"""Policy evaluation through imagination (Sec. 4.2.3, Figs. 5 and 6): rank policies by imagined rollouts.

Three suites share one engine (``harness.policy_eval.runner``; ``docs/protocols.md#policy-evaluation``):

- ``policy-eval`` (Fig. 6): every learned policy acts on the world model's imagined frames, chunk by chunk, from
  the real o_0 of each evaluation episode up to its horizon (closed loop). Imagined success: the model's own
  verdict (the oracle: the simulator's flag), else its progress token at the final step, else the success judge
  on the final imagined frame; every row names which. Per policy real vs imagined success with bootstrap
  intervals over episodes; Pearson r and MMRV across policies with bootstrap intervals over policies.
- ``policy-replay`` (a diagnostic the paper does not have): the actions each policy took in the simulator, fed
  open loop; imagined success compared with real success episode by episode (confusion matrix, accuracy). Any
  policy can be replayed, state-based ones too (``expert``, ``noise-1.0``).
- ``progress`` (Fig. 5): ``policy-eval`` for the models with a progress output: Real vs Auto success per policy
  checkpoint (5b) and the predicted progress curve of a success and a failure rollout (5a).

These suites have no open-loop requests: the runner drives them, and only ``aggregate`` is shared with the
others. Records (episodes.jsonl, one per model, policy and episode) carry ``policy``, ``episode``, ``success``
(real), ``imagined_success``, ``success_judge``, ``progress`` (models with one) and ``success_probability``
(judged models).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

import metrics
from metrics import higher_is_better
from metrics.ranking import MMRV_METRIC
from harness.results import MetricValue
from harness.suites.base import Suite
from harness.suites.scoring import mean_metric


class ClosedLoopSuite(Suite, abstract=True):
    """A suite over policies rather than dataset episodes (``harness.policy_eval.runner`` runs it)."""

    #: the imagined rollouts: ``"closed-loop"`` (the policy acts on imagined frames) or ``"replay"``
    mode: ClassVar[str] = "closed-loop"
    #: policies that act on images only (closed loop) or any policy (replay)
    learned_policies_only: ClassVar[bool] = True
    #: whether the rows that explain a closed-loop failure run too (``[policies] explaining_rows``): each model's
    #: reference rows in the closed loop and its no-memory variant (``harness.policy_eval.runner.closed_loop_rows``)
    runs_reference_rows: ClassVar[bool] = False
    uses_imagined_success = True

    def requests(self, ctx):
        raise NotImplementedError(f"suite {self.name}: runs through harness.policy_eval.runner, not open-loop requests")

    def score(self, ctx, requests, outputs, episodes):
        raise NotImplementedError(f"suite {self.name}: runs through harness.policy_eval.runner")

    def aggregate(self, ctx, records, has_imagined_success):
        return ranking_metrics(records, ctx.eval.bootstrap_resamples, ctx.eval.seed)


def policy_sort_key(policy: str) -> tuple:
    """Learned policies by family, then update count; state-based specs after them, by name."""
    from harness.policies.learned import is_learned_policy_id, parse_policy_id

    return (0, *parse_policy_id(policy)) if is_learned_policy_id(policy) else (1, policy, 0)


def policy_order(records: list[dict]) -> list[str]:
    return sorted({r["policy"] for r in records}, key=policy_sort_key)


#: the ``estimator`` label of the entries computed from the common judge's verdicts (the model's own estimate's
#: entries carry no such label)
COMMON_JUDGE = "common-judge"


def ranking_metrics(records: list[dict], resamples: int, seed: int) -> dict[str, MetricValue]:
    """Per policy real and imagined success rates (bootstrap over episodes), then the agreement of the two across
    policies (docs/metrics.md#ranking-over-few-policies): Pearson r, Spearman ρ, Kendall τ and MMRV under both
    conventions with bootstrap intervals over policies; r's Fisher-z interval, its permutation p and its range
    with one training run left out (``policy_run``). Once from the model's own estimate (``imagined_success``),
    and, where the records have it, once more from the common judge's verdicts (``common_judge_success``):
    the same keys with ``@common-judge`` appended and labels ``{"estimator": "common-judge"}``."""
    out = _ranking(records, "imagined_success", {}, "", resamples, seed)
    if (judge := common_judge_labels(records)) is not None:
        out.update(_ranking(records, "common_judge_success", judge, f"@{COMMON_JUDGE}", resamples, seed,
                            with_real=False))
    return out


def common_judge_labels(records: list[dict]) -> dict | None:
    """The labels of the entries computed from the common judge's verdicts, or None when some record has no such
    verdict (a model's records from before the common judge)."""
    if not records or not all("common_judge_success" in r for r in records):
        return None
    return {"estimator": COMMON_JUDGE, "judge": records[0].get("common_judge", "success judge")}


def _ranking(records: list[dict], field: str, extra: dict, suffix: str, resamples: int, seed: int,
             with_real: bool = True) -> dict[str, MetricValue]:
    out: dict[str, MetricValue] = {}
    real_rates, imagined_rates, runs = [], [], []
    for policy in policy_order(records):
        mine = [r for r in records if r["policy"] == policy]
        real = np.array([float(r["success"]) for r in mine])
        imagined = np.array([float(r[field]) for r in mine])
        labels = {"policy": policy}
        if with_real:
            out[f"real_success_{policy}"] = mean_metric("real_success", real, labels, resamples, seed)
        out[f"imagined_success_{policy}{suffix}"] = mean_metric("imagined_success", imagined, {**labels, **extra},
                                                                resamples, seed)
        real_rates.append(real.mean())
        imagined_rates.append(imagined.mean())
        runs.append(policy_run(policy))
    over = {"over": "policies", **extra}
    for name, fn in RANKING_STATISTICS:
        agg = metrics.bootstrap_paired(fn, real_rates, imagined_rates, n_resamples=resamples, seed=seed)
        labels = {**over, "convention": conv} if (conv := MMRV_CONVENTION_OF.get(name)) else dict(over)
        out[name + suffix] = MetricValue(name, agg.value, agg.ci_low, agg.ci_high, agg.n, higher_is_better(name),
                                         labels)
    n = len(real_rates)
    r = out["pearson_r" + suffix].value
    lo, hi = metrics.fisher_z_interval(r, n)
    out["pearson_r_fisher_z" + suffix] = MetricValue("pearson_r_fisher_z", r, lo, hi, n,
                                                     higher_is_better("pearson_r_fisher_z"), dict(over))
    p, exact = metrics.permutation_p(real_rates, imagined_rates, "greater", seed=seed)
    out["permutation_p" + suffix] = MetricValue("permutation_p", p, p, p, n, higher_is_better("permutation_p"),
                                                {**over, "alternative": "r > 0", "exact": exact})
    lo, hi, per_run = metrics.leave_one_run_out(metrics.pearson_r, real_rates, imagined_rates, runs)
    out["pearson_r_leave_one_run_out" + suffix] = MetricValue(
        "pearson_r_leave_one_run_out", r, lo, hi, n, higher_is_better("pearson_r_leave_one_run_out"),
        {**over, "runs": len(set(runs)), "without": {k: (None if math.isnan(v) else v) for k, v in per_run.items()}})
    return out


def policy_run(policy: str) -> str:
    """The training run a policy comes from: a learned policy's family (its snapshots share one run); a
    state-based policy (expert, noise-1.0) is a run of its own."""
    from harness.policies.learned import is_learned_policy_id, parse_policy_id

    return parse_policy_id(policy)[0] if is_learned_policy_id(policy) else policy


#: the agreement statistics with a bootstrap interval over policies, by the metric name results.json writes
RANKING_STATISTICS = (("pearson_r", metrics.pearson_r), ("spearman_rho", metrics.spearman_rho),
                      ("kendall_tau", metrics.kendall_tau), ("mmrv", metrics.mmrv), ("mmrv_sign", metrics.mmrv_sign))
MMRV_CONVENTION_OF = {metric: conv for conv, metric in MMRV_METRIC.items()}


def replay_metrics(records: list[dict], resamples: int, seed: int) -> dict[str, MetricValue]:
    """Episode by episode agreement of imagined with real success: accuracy (bootstrap over episodes) and the
    confusion matrix (counts), overall; the ranking metrics over policies as well."""
    out = ranking_metrics(records, resamples, seed)
    real = np.array([bool(r["success"]) for r in records])
    imagined = np.array([bool(r["imagined_success"]) for r in records])
    out["replay_accuracy"] = mean_metric("replay_accuracy", (real == imagined).astype(float), {}, resamples, seed)
    for rs in (True, False):
        for im in (True, False):
            n = int(np.sum((real == rs) & (imagined == im)))
            key = f"confusion_real-{'success' if rs else 'failure'}_imagined-{'success' if im else 'failure'}"
            out[key] = MetricValue("confusion", float(n), float(n), float(n), int(len(records)), True,
                                   {"real": "success" if rs else "failure",
                                    "imagined": "success" if im else "failure"})
    if (judge := common_judge_labels(records)) is not None:
        out.update(judge_on_imagined_frames(records, judge, resamples, seed))
    return out


def judge_on_imagined_frames(records: list[dict], labels: dict, resamples: int, seed: int, truth: str = "success",
                             truth_progress: str = "real_progress") -> dict[str, MetricValue]:
    """The common judge measured on this model's imagined final frames against the truth of each rollout:
    accuracy, precision (true successes among the rollouts it calls successful), recall or sensitivity (called
    successful among the true successes) and specificity (called failed among the true failures), each with a
    bootstrap interval over the rollouts it averages. The judge's accuracy on real frames says nothing about
    imagined ones; these numbers do.

    ``truth``: the record field that holds each rollout's true outcome. In replay the rollout took the simulator
    run's actions, so its truth is the real verdict (``success``); in the closed loop it is known only where the
    dynamics are the simulator's (``imagined_success`` of a reference row, :func:`judge_on_simulated_closed_loop`).
    Where the records carry the simulator's progress (``truth_progress``), the mean final progress of the rollouts
    the judge calls successful wrongly and of those it calls failed rightly says whether its false positives are
    near-misses (close to 1) or blind errors (as low as its true negatives)."""
    from metrics.judging import confusion_masks

    real = [bool(r[truth]) for r in records]
    said = [bool(r["common_judge_success"]) for r in records]
    out = {f"judge_{name}": mean_metric(f"judge_{name}", hit[among].astype(float), labels, resamples, seed)
           for name, (hit, among) in confusion_masks(real, said).items()}
    if records and all(r.get(truth_progress) for r in records):
        final = np.array([float(r[truth_progress][-1]) for r in records])
        real_a, said_a = np.array(real), np.array(said)
        for cell, judged, among in (("false_positive", "success", ~real_a & said_a),
                                    ("true_negative", "failure", ~real_a & ~said_a)):
            out[f"final_progress_{cell}"] = mean_metric(
                FINAL_PROGRESS_BY_VERDICT, final[among], {**labels, "true_outcome": "failure", "judged": judged},
                resamples, seed)
    return out


#: the metric of :func:`judge_on_imagined_frames`'s near-miss diagnostic (descriptive; metrics.directions says so)
FINAL_PROGRESS_BY_VERDICT = "final_progress_by_verdict"


def judge_on_simulated_closed_loop(records: list[dict], labels: dict, resamples: int, seed: int
                                   ) -> dict[str, MetricValue]:
    """The common judge on the closed-loop frames of a row whose dynamics are the simulator's (the oracle, the
    reference rows that see its frames through a model's representation): each imagined rollout's own verdict
    (``imagined_success``, the simulator's flag of that very rollout) is its truth, so the judge is measured in
    the closed loop itself, on the frames it judges there, not only in replay."""
    return judge_on_imagined_frames(records, {**labels, "truth": "simulator"}, resamples, seed,
                                    truth="imagined_success", truth_progress="progress")


class PolicyEvalSuite(ClosedLoopSuite):
    name = "policy-eval"
    runs_reference_rows = True
    runs_no_memory_variant = True  # Fig. 6's w/o history, when [policies] explaining_rows is on
    paper_tables = ("Fig. 6",)
    report_tables = "reports.policy_tables:policy_eval_tables"
    report_figures = (("reports.policy_figures:ranking_scatter", "Real vs imagined success per policy (Fig. 6)"),
                      # the progress models' Fig. 5 from the same rollouts (drawn only when the run has one)
                      ("reports.policy_figures:real_vs_auto", "Real vs Auto success per policy checkpoint (Fig. 5b)"),
                      ("reports.policy_figures:progress_curves",
                       "Predicted progress of a success and a failure rollout (Fig. 5a)"))


class PolicyReplaySuite(ClosedLoopSuite):
    name = "policy-replay"
    mode = "replay"
    learned_policies_only = False
    report_tables = "reports.policy_tables:policy_replay_tables"

    def aggregate(self, ctx, records, has_imagined_success):
        return replay_metrics(records, ctx.eval.bootstrap_resamples, ctx.eval.seed)


class ProgressSuite(ClosedLoopSuite):
    name = "progress"
    paper_tables = ("Fig. 5",)
    need_progress = True
    report_tables = "reports.policy_tables:progress_tables"
    report_figures = (("reports.policy_figures:real_vs_auto", "Real vs Auto success per policy checkpoint (Fig. 5b)"),
                      ("reports.policy_figures:progress_curves",
                       "Predicted progress of a success and a failure rollout (Fig. 5a)"))
