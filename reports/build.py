"""``build_report(run_dir)``: a run directory's tables, figures and report.html, written to ``<run_dir>/report/``.

Output for the same results.json (and rollout files) is byte-identical: no timestamps of its own, models and
entries in results.json order, so the golden tests can compare the .md / .tex / .csv files.
"""

from __future__ import annotations

import os
from pathlib import Path

from harness.results import PLATFORMS, RunResult, platform_runs
from reports.errors import ReportError
from reports.render import to_csv, to_latex, to_markdown
from reports.table import Table
from reports.tables import tables_for, tables_over_platforms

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


def _write_tables(out: Path, tables: list[Table]) -> list[Path]:
    """Every table as ``<name>.md`` / ``.tex`` / ``.csv`` in ``out``."""
    files: list[Path] = []
    for t in tables:
        files += [_write(out / f"{t.name}.md", to_markdown(t)), _write(out / f"{t.name}.tex", to_latex(t)),
                  _write(out / f"{t.name}.csv", to_csv(t))]
    return files


def build_report(run_dir: str | Path, out_dir: str | Path | None = None) -> Path:
    """Write every table as ``<name>.md/.tex/.csv``, report.md, the PNGs and report.html; return report.html.

    Raises ``ResultsError`` for a results.json off the schema and ``ReportError`` for a listed rollout file
    that is missing or malformed (checked before anything is written).
    """
    from harness.registry import import_target
    from harness.suites import SUITES
    from reports.figures import load_rollouts, write_rollout_strips  # matplotlib: lazy

    run_dir = Path(run_dir)
    if (run_dir / PLATFORMS).exists():
        return build_platforms_report(run_dir, out_dir)
    result = RunResult.load(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / REPORT_DIR
    tables = tables_for(result)
    rollouts = load_rollouts(result, run_dir)
    videos = [(Path(os.path.relpath(run_dir / rel, out)).as_posix(), caption)  # in the run dir, beside rollouts/
              for rel, caption in listed_videos(result, run_dir)]
    out.mkdir(parents=True, exist_ok=True)

    files = _write_tables(out, tables)
    figures: list[tuple[str, str]] = []
    import inspect

    for target, caption in SUITES.get(result.suite).report_figures:  # the suite's own figures, then the strips
        figure = import_target(target, f"suite {result.suite!r} report_figures")
        # a figure drawn from the per-rollout records takes the run directory too (the report may be elsewhere)
        takes_run_dir = "run_dir" in inspect.signature(figure).parameters
        png = figure(result, out, run_dir=run_dir) if takes_run_dir else figure(result, out)
        if png:
            figures.append((png.name, caption))
    for png in write_rollout_strips(result, rollouts, out):
        figures.append((png.name, f"Rollouts of {png.stem.removeprefix('rollouts_')}: ground truth above the "
                                  "imagined rollout"))
    files += [out / png for png, _ in figures]
    files.append(_write(out / REPORT_MD, report_markdown(result, tables, figures)))

    from reports.html import report_page

    results_link = Path(os.path.relpath(run_dir / "results.json", out)).as_posix()
    page = report_page(result, tables, figures, [f.name for f in files], results_link, videos=videos)
    return _write(out / REPORT_HTML, page)


def listed_videos(result: RunResult, run_dir: str | Path) -> list[tuple[str, str]]:
    """(video path relative to ``run_dir``, caption) of every video the rollouts entries name, in their order
    (the runner writes them: ``harness.videos``). A listed video that is missing raises ``ReportError`` naming it."""
    from harness.suites.strips import VERDICT_TEXT
    from harness.videos import GROUND_TRUTH, column_label

    run_dir = Path(run_dir)
    seen: dict[str, str] = {}
    models: dict[str, list[str]] = {}
    for entry in result.rollouts:
        rel = entry.get("video")
        if not rel:
            continue
        models.setdefault(rel, []).append(column_label(result, str(entry.get("model"))))
        if rel in seen:
            continue
        if not (run_dir / rel).is_file():
            raise ReportError(f"rollout video {rel} (episode {entry.get('episode_id', '?')!r}) is listed in "
                              f"results.json but does not exist: {run_dir / rel}")
        what = ", ".join(p for p in (entry.get("task"), VERDICT_TEXT.get(entry.get("verdict"), entry.get("verdict")))
                         if p)
        seen[rel] = f"Episode {entry.get('episode_id', '?')}" + (f" ({what})" if what else "")
    return [(rel, f"{caption}: {GROUND_TRUTH} beside {', '.join(models[rel])}") for rel, caption in seen.items()]


def build_platforms_report(run_dir: str | Path, out_dir: str | Path | None = None) -> Path:
    """The suite's tables over every platform of a multi-platform run (``Suite.platform_tables``; Table 4: one
    row group per platform).

    Each platform's own run directory keeps its full report (rollout strips included); this one links to them.
    """
    from reports.html import report_page

    run_dir = Path(run_dir)
    dirs = platform_runs(run_dir)
    results = [RunResult.load(d) for d in dirs]
    tables = tables_over_platforms(results)
    out = Path(out_dir) if out_dir is not None else run_dir / REPORT_DIR
    out.mkdir(parents=True, exist_ok=True)
    files = _write_tables(out, tables)
    files.append(_write(out / REPORT_MD, report_markdown(results[0], tables, [])))
    names = [f.name for f in files] + [Path(os.path.relpath(d / REPORT_DIR / REPORT_HTML, out)).as_posix()
                                       for d in dirs if (d / REPORT_DIR / REPORT_HTML).exists()]
    results_link = Path(os.path.relpath(dirs[0] / "results.json", out)).as_posix()
    return _write(out / REPORT_HTML, report_page(results[0], tables, [], names, results_link))
