"""The report table of the ``judge-imagined`` suite (``harness.suites.judge_imagined``): the success judge on each
model's imagined frames of the test split, before and after its calibration on the train split, and the test
split's success rate as the simulator, the judge, the calibrated judge and the Rogan–Gladen correction say."""

from __future__ import annotations

from harness.results import RunResult
from reports.table import Table, ValueColumn
from metrics.judging import RATES
from reports.tables import METHOD, Filler, arrow, make_table, method_groups

HEADERS = {name: name.capitalize() for name in RATES}
ESTIMATES = (("simulator", "Simulator (truth)"), ("judge", "Judge"), ("judge, calibrated", "Judge, calibrated"),
             ("judge, Rogan-Gladen", "Judge, Rogan–Gladen"))


def judge_imagined_tables(result: RunResult) -> list[Table]:
    fillers = [Filler(ValueColumn(f"{name}_{cal}", f"{header} ({arrow(result, 'judge_' + name)})", group),
                      f"judge_{name}", {"split": "test", "calibration": cal})
               for cal, group in (("none", "The judge on imagined frames (test)"),
                                  ("platt", "Calibrated on the train split (test)"))
               for name, header in HEADERS.items()]
    fillers += [Filler(ValueColumn(f"rate_{key}", shown, "Test success rate"), "success_rate",
                       {"split": "test", "estimate": key}) for key, shown in ESTIMATES]
    notes = ["Not in the paper: a diagnostic of this harness. Every model imagines each episode open loop from the "
             "real o_0 on its ground-truth chunks; the success judge reads the final imagined third-person frame, "
             "and the truth is the simulator's flag at the rollout's last imagined step. The oracle's frames are the "
             "simulator's, so its row is the judge on real frames: the ceiling of every other row. Precision: over "
             "the rollouts the judge calls successful; recall (sensitivity): over the real successes; specificity: "
             "over the real failures; bootstrap 95% intervals over those rollouts.",
             "Calibrated: Platt scaling of the judge's probability, sigmoid(a · logit(p) + b), fitted per model by "
             "maximum likelihood on the train split's imagined frames of that model (so its prior is the data's), "
             "then thresholded at 0.5 on the test split.",
             "Test success rate: the share of test rollouts that succeed by the simulator, by the judge, by the "
             "calibrated judge, and the judge's rate q corrected by Rogan–Gladen, (q + Sp − 1) / (Se + Sp − 1) with "
             "the judge's sensitivity and specificity on the train split's imagined frames (no interval; blank "
             "where Se + Sp ≤ 1, a judge no better than chance on this model's frames)."]
    return [make_table(result, "judge_imagined", "The success judge on imagined frames (not in the paper)",
                       [METHOD], [f.column for f in fillers], method_groups(result, fillers), "", notes)]
