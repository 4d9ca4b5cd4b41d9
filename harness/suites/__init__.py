"""The suites (``harness run --suite NAME``), one module each, behind the same ``Registry`` as the models.

| suite | paper | what |
|---|---|---|
| ``controllability`` | Table 1 | LPIPS, ΔLPIPS on D_succ / D_fail, third-person view, open loop |
| ``consistency`` | Tables 2, 5 | round-trip LPIPS for H ∈ {5, 10, 15, 20}, views averaged; no-memory ablation |
| ``shuffle`` | Table 6, App. B figure | aligned vs shuffled actions; ΔLPIPS (and r, MMRV) against p |
| ``fidelity`` | Table 4 | LPIPS, ΔLPIPS per view |
| ``sensitivity`` | (not in the paper) | one chunk from real frames under own / other / no-op / inverse actions |
| ``policy-eval`` | Fig. 6 | learned policies in closed loop on imagined frames: real vs imagined success, r, MMRV |
| ``policy-replay`` | (not in the paper) | policies' simulator actions replayed open loop: confusion matrix, accuracy |
| ``progress`` | Fig. 5 | Real vs Auto success per policy checkpoint, predicted progress curves |
| ``judge-imagined`` | (not in the paper) | the success judge on each model's imagined frames: accuracy, calibration |

This registry is the one list of suites: ``harness run --suite``, ``results.json`` and the reports read it (each
``Suite`` names its own report tables), so a suite of another package registers through the entry-point group
``harness.suites`` with no change here (``examples/my_suite/``).
"""

from __future__ import annotations

from harness.registry import Registry
from harness.suites.base import RolloutOutput, RolloutRequest, Suite, SuiteContext

SUITES: Registry[Suite] = Registry(
    "suite", base_cls=Suite, entry_point_group="harness.suites",
    builtins={
        "controllability": "harness.suites.controllability:ControllabilitySuite",
        "consistency": "harness.suites.consistency:ConsistencySuite",
        "shuffle": "harness.suites.shuffle:ShuffleSuite",
        "fidelity": "harness.suites.fidelity:FidelitySuite",
        "sensitivity": "harness.suites.sensitivity:SensitivitySuite",
        "policy-eval": "harness.suites.policy_eval:PolicyEvalSuite",
        "policy-replay": "harness.suites.policy_eval:PolicyReplaySuite",
        "progress": "harness.suites.policy_eval:ProgressSuite",
        "judge-imagined": "harness.suites.judge_imagined:JudgeImaginedSuite",
    },
)

__all__ = ["SUITES", "RolloutOutput", "RolloutRequest", "Suite", "SuiteContext"]
