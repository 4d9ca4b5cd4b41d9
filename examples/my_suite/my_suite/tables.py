"""The report table of the ``final-frame`` suite, built with the harness's table helpers (``reports.tables``)."""

from __future__ import annotations

from harness.results import RunResult
from reports.table import Table, ValueColumn
from reports.tables import METHOD, Filler, arrow, make_table, method_groups


def final_frame_tables(result: RunResult) -> list[Table]:
    fillers = [Filler(ValueColumn(metric, f"{header} ({arrow(result, metric)})", "Final frame"), metric,
                      {"frame": "final"})
               for metric, header in (("lpips", "LPIPS"), ("psnr", "PSNR"))]
    view = result.dataset.get("third_person_view", "?")
    return [make_table(result, "final_frame", "Drift at the end of an imagined rollout", [METHOD],
                       [f.column for f in fillers], method_groups(result, fillers), "",
                       [f"Imagined vs real frame after the last ground-truth chunk, view {view}. PSNR in dB."])]
