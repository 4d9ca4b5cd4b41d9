"""``build_report(run_dir)``: a run directory's tables, figures and report.html, written to ``<run_dir>/report/``.

Output for the same results.json (and rollout files) is byte-identical: no timestamps of its own, models and
entries in results.json order, so the golden tests can compare the .md / .tex / .csv files.
"""

from __future__ import annotations

import os
from pathlib import Path

from harness.results import RunResult
from reports.render import to_csv, to_latex, to_markdown
from reports.table import Table
from reports.tables import tables_for

REPORT_DIR = "report"  # <run_dir>/report/
REPORT_HTML = "report.html"
REPORT_MD = "report.md"


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8", newline="\n")
    return path


def report_markdown(result: RunResult, tables: list[Table], figures: list[tuple[str, str]]) -> str:
    out = [f"# dWorldEval harness report: {result.suite}", ""]
    for t in tables:
        out.append(to_markdown(t, heading_level=2))
    if figures:
        out += ["## Figures", ""]
        out += [f"![{caption}]({png})\n" for png, caption in figures]
    return "\n".join(out).rstrip("\n") + "\n"


def build_report(run_dir: str | Path, out_dir: str | Path | None = None) -> Path:
    """Write every table as ``<name>.md/.tex/.csv``, report.md, the PNGs and report.html; return report.html.

    Raises ``ResultsError`` for a results.json off the schema and ``ReportError`` for a listed rollout file
    that is missing or malformed (checked before anything is written).
    """
    from reports.figures import load_rollouts, write_corruption_figure, write_rollout_strips  # matplotlib: lazy

    run_dir = Path(run_dir)
    result = RunResult.load(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / REPORT_DIR
    tables = tables_for(result)
    rollouts = load_rollouts(result, run_dir)
    out.mkdir(parents=True, exist_ok=True)

    files: list[Path] = []
    for t in tables:
        files += [_write(out / f"{t.name}.md", to_markdown(t)), _write(out / f"{t.name}.tex", to_latex(t)),
                  _write(out / f"{t.name}.csv", to_csv(t))]
    figures: list[tuple[str, str]] = []
    corruption = write_corruption_figure(result, out) if result.suite == "shuffle" else None
    if corruption:
        figures.append((corruption.name, "Action corruption tests: ΔLPIPS and Pearson r against the swap "
                                         "probability p (paper Fig. ablate_action_corruption)"))
    for png in write_rollout_strips(result, rollouts, out):
        figures.append((png.name, f"Rollouts of {png.stem.removeprefix('rollouts_')}: ground truth above the "
                                  "imagined rollout"))
    files += [out / png for png, _ in figures]
    files.append(_write(out / REPORT_MD, report_markdown(result, tables, figures)))

    from reports.html import report_page

    results_link = Path(os.path.relpath(run_dir / "results.json", out)).as_posix()
    page = report_page(result, tables, figures, [f.name for f in files], results_link)
    return _write(out / REPORT_HTML, page)
