"""``judge-imagined`` (not in the paper): the success judge measured on each model's imagined frames, calibrated
for them, and the success rate it implies with and without the Rogan–Gladen correction.

The judge is trained on real frames (``harness judge``: accuracy .95 on the final real test frames at quick), but a
model's imagined frames are another distribution: blurred, shifted, with ghosts. Here every model imagines the
dataset's episodes open loop from the real o_0 on their ground-truth chunks, and the judge reads the final
imagined third-person frame of each; the truth of each rollout is the simulator's flag at its last imagined step.

At most ``[eval] judge_episodes_per_task`` episodes of every task in each split (successful and failed ones
in turn, each by id; 0: all).

- **train** split: where the judge is calibrated for the model: Platt scaling of its probability,
  ``sigmoid(a · logit(p) + b)`` fitted by maximum likelihood (so the prior is the data's), and its sensitivity and
  specificity at the 0.5 threshold, which the Rogan–Gladen correction uses;
- **test** split: where it is measured, before and after calibration: accuracy, precision, recall, specificity;
  and the test split's success rate as the simulator says, as the raw judge says, as the calibrated judge says,
  and the raw rate corrected by Rogan–Gladen with the train split's sensitivity and specificity.

Every model is judged this way, the oracle included (its frames are the simulator's: the judge's own accuracy on
real frames, the ceiling of every other row). Progress models are judged too; their own progress token is not
read here.
"""

from __future__ import annotations

import math

import numpy as np

from harness.judges import SUCCESS_THRESHOLD
from harness.results import MetricValue
from harness.suites.base import RolloutRequest, Suite, capped, ground_truth_chunks
from harness.suites.controllability import score_open_loop
from harness.suites.scoring import mean_metric, real_success_at_end
from metrics.judging import apply_platt, confusion_masks, confusion_rates, fit_platt, rogan_gladen

SPLITS = ("train", "test")


class JudgeImaginedSuite(Suite):
    name = "judge-imagined"
    report_tables = "reports.judge_tables:judge_imagined_tables"
    uses_imagined_success = True
    judges_every_model = True
    reads_train_split = True

    def requests(self, ctx):
        out = []
        for split in SPLITS:
            for ref in per_task(capped(ctx.reader.episodes(split=split), ctx.eval.max_episodes),
                                ctx.eval.judge_episodes_per_task):
                chunks = ground_truth_chunks(ctx.reader.load_episode(ref, views=()), ctx.eval.chunk)
                if len(chunks):
                    out.append(RolloutRequest(key=f"{split}/{ref.episode_id}", ref=ref, chunks=chunks,
                                              labels={"split": split}))
        return out

    def score(self, ctx, requests, outputs, episodes):
        return score_open_loop(ctx, requests, outputs, episodes, views=())  # no frames scored: the judge reads them

    def aggregate(self, ctx, records, has_imagined_success):
        return judge_on_imagined(records, ctx.eval.bootstrap_resamples, ctx.eval.seed)


def per_task(refs: list, k: int) -> list:
    """``k`` episodes of every task of ``refs``, all when ``k`` is 0: taken by id from its successful and its failed
    episodes in turn (the rest from one kind when the other runs out), so that a capped split still has both
    outcomes, which the calibration and the specificity need; the first k by id would be the expert episodes
    alone in a split that lists them first."""
    if k == 0:
        return refs
    by_task: dict[str, tuple[list, list]] = {}
    for ref in sorted(refs, key=lambda r: r.episode_id):
        by_task.setdefault(ref.task, ([], []))[0 if ref.success else 1].append(ref)
    out = []
    for task in sorted(by_task):
        succeeded, failed = by_task[task]
        taken = []
        while len(taken) < k and (succeeded or failed):
            for kind in (succeeded, failed):
                if kind and len(taken) < k:
                    taken.append(kind.pop(0))
        out += sorted(taken, key=lambda r: r.episode_id)
    return out


def judge_on_imagined(records: list[dict], resamples: int, seed: int) -> dict[str, MetricValue]:
    """The entries of one model's records (``success_probability`` from the judge, ``real_success_at_end``)."""
    out: dict[str, MetricValue] = {}
    by_split = {s: [r for r in records if r.get("split") == s and "success_probability" in r] for s in SPLITS}
    truth = {s: np.array([real_success_at_end(r) for r in rs], bool) for s, rs in by_split.items()}
    prob = {s: np.array([r["success_probability"] for r in rs], float) for s, rs in by_split.items()}
    raw = {s: prob[s] >= SUCCESS_THRESHOLD for s in SPLITS}

    def confusion_entries(split: str, said: np.ndarray, labels: dict) -> None:
        for name, (hit, among) in confusion_masks(truth[split], said).items():
            out[f"judge_{name}_{split}_{labels['calibration']}"] = mean_metric(
                f"judge_{name}", hit[among].astype(float), {"split": split, **labels}, resamples, seed)

    for split in SPLITS:
        confusion_entries(split, raw[split], {"calibration": "none"})
    # Platt scaling on the train split; undefined when its rollouts are all of one outcome
    try:
        a, b = fit_platt(prob["train"], truth["train"])
    except ValueError:
        a = b = math.nan
    calibrated = apply_platt(prob["test"], a, b) >= SUCCESS_THRESHOLD if math.isfinite(a) else None
    fit = {"calibration": "platt", "a": _json(a), "b": _json(b), "fitted_on": "train",
           "n_fit": int(truth["train"].size)}
    if calibrated is not None:
        confusion_entries("test", calibrated, fit)
    # the test split's success rate four ways
    train = confusion_rates(truth["train"], raw["train"]) if truth["train"].size else {}
    rates = {"simulator": truth["test"], "judge": raw["test"]}
    if calibrated is not None:
        rates["judge, calibrated"] = calibrated
    for estimate, v in rates.items():
        out[f"success_rate_test_{estimate}"] = mean_metric("success_rate", v.astype(float),
                                                           {"split": "test", "estimate": estimate}, resamples, seed)
    corrected = rogan_gladen(float(raw["test"].mean()) if raw["test"].size else math.nan,
                             train.get("recall", math.nan), train.get("specificity", math.nan))
    out["success_rate_test_rogan-gladen"] = MetricValue(
        "success_rate", corrected, corrected, corrected, int(truth["test"].size), True,
        {"split": "test", "estimate": "judge, Rogan-Gladen", "sensitivity": _json(train.get("recall", math.nan)),
         "specificity": _json(train.get("specificity", math.nan)), "from": "train"})
    return out


def _json(x: float) -> float | None:
    """A label value JSON can hold: None for NaN."""
    return None if x is None or math.isnan(x) else float(x)
