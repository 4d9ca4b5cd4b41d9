"""The report of ``harness reproduce``: every step's tables (each beside its paper reference block, as in the
step's own report) and figures on one page, with each step's wall time and a link to its full report.

The tables are built again from each step's results.json by the same builders (``tables_for``,
``tables_over_platforms``), so they are the same objects as in the step's own report; figures are the PNGs of
the step's report, linked, not copied. A step that failed or has no results yet says so in its section.
"""

from __future__ import annotations

import os
from pathlib import Path

from harness.reproduce import step_work_seconds
from harness.results import PLATFORMS, platform_runs
from reports.build import REPORT_DIR, REPORT_HTML, build_report
from reports.html import STYLE, _h, _link, trunk_line
from reports.render import to_html, to_markdown
from reports.table import Cell, LabelColumn, Row, RowGroup, Table, ValueColumn


def _step_tables(run_dir: Path):
    from harness.results import RunResult
    from reports.tables import tables_for, tables_over_platforms

    if (run_dir / PLATFORMS).exists():
        results = [RunResult.load(d) for d in platform_runs(run_dir) if (d / "results.json").exists()]
        return results[0] if results else None, tables_over_platforms(results) if results else []
    result = RunResult.load(run_dir)
    return result, tables_for(result)


def _row_cost_table(steps: list[tuple[str, str, Path, dict]]) -> Table | None:
    """Minutes each row's rollouts took in each finished step (its ``row_seconds`` in reproduce.json): where the
    reproduction's time went. None when no step has them (a log written before they were kept)."""
    costs = {name: entry["row_seconds"] for name, _, _, entry in steps if entry.get("row_seconds")}
    if not costs:
        return None
    rows = [Row(labels=(row,), cells=tuple(Cell(c[row] / 60) if row in c else None for c in costs.values()),
                contends=False, key=row)
            for row in dict.fromkeys(k for c in costs.values() for k in c)]
    return Table(name="row_cost", title="What each row cost (minutes)",
                 provenance=["Each row's rollouts, the minutes they took to imagine, summed over them: on the "
                             "workers (with several workers the wall time is about this over their number), or, "
                             "for a row derived from another row's rollouts, to derive them; simulator: the "
                             "policies' real runs as recorded when they were first run (they are cached and shared "
                             "by the policy steps, so a later step may not have paid them again); blank: the row "
                             "did not run in that step, or the step has not finished"],
                 label_columns=[LabelColumn("row", "row")],
                 value_columns=[ValueColumn(name, name) for name in costs], groups=[RowGroup.of(rows)])


def build_combined_report(out: Path, steps: list[tuple[str, str, Path, dict]]) -> Path:
    """``steps``: (name, what it regenerates, run directory, its reproduce.json entry); returns report.html."""
    out = Path(out)
    report_dir = out / REPORT_DIR
    report_dir.mkdir(parents=True, exist_ok=True)
    title = "dWorldEval harness: reproduction"
    page = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">', f"<title>{_h(title)}</title>",
            f"<style>{STYLE}</style>", "</head>", "<body>", f"<h1>{_h(title)}</h1>", "<ul>"]
    md = [f"# {title}", ""]
    total = sum(step_work_seconds(e) for _, _, _, e in steps)
    page.append(f"<li>steps: {len(steps)}; measured wall time, each step's calls that computed it, summed: "
                f"{total / 60:.1f} min</li>")
    page.append("</ul>")
    page.append("<table class=\"report-table\"><thead><tr><th>step</th><th>regenerates</th><th>status</th>"
                "<th>wall time</th><th>report</th></tr></thead><tbody>")
    sections = []
    for name, regenerates, run_dir, entry in steps:
        status = entry.get("status", "not run")
        minutes = step_work_seconds(entry) / 60
        own = run_dir / REPORT_DIR / REPORT_HTML
        link = _link(Path(os.path.relpath(own, report_dir)).as_posix(), "full report") if own.exists() else "–"
        page.append(f"<tr><td>{_h(name)}</td><td>{_h(regenerates)}</td><td>{_h(status)}</td>"
                    f"<td class=\"num\">{minutes:.1f} min</td><td>{link}</td></tr>")
        sections += [f'<h2 id="step-{_h(name)}">{_h(name)}: {_h(regenerates)}</h2>']
        md += [f"## {name}: {regenerates}", "", f"status: {status}; wall time {minutes:.1f} min", ""]
        if status == "failed":
            sections.append(f'<p class="warning">This step failed: {_h(entry.get("error", ""))}</p>')
        has_results = (run_dir / "results.json").exists() or (run_dir / PLATFORMS).exists()
        if not has_results:
            sections.append("<p>No results yet.</p>")
            continue
        if not own.exists() and not (run_dir / PLATFORMS).exists():
            build_report(run_dir)  # a step whose own report was never built (killed before it)
        result, tables = _step_tables(run_dir)
        trunk = trunk_line(getattr(result, "metric_provenance", None)) if result is not None else None
        if trunk:
            sections.append(f"<p>{_h(trunk)}</p>")
        for t in tables:
            sections += [f"<h3>{_h(t.title)}</h3>", to_html(t)]
            md.append(to_markdown(t, heading_level=3))
        figures_dir = run_dir / REPORT_DIR
        for png in sorted(figures_dir.glob("*.png")) if figures_dir.is_dir() else []:
            if png.name.startswith("rollouts_"):
                continue  # the strips stay in the step's own report
            src = Path(os.path.relpath(png, report_dir)).as_posix()
            sections += ["<figure>", f'<a href="{_h(src)}"><img src="{_h(src)}" alt="{_h(png.stem)}"></a>',
                         f"<figcaption>{_h(png.stem)} ({_link(src)})</figcaption>", "</figure>"]
            md.append(f"![{png.stem}]({src})\n")
    page.append("</tbody></table>")
    cost = _row_cost_table(steps)
    if cost is not None:
        page += [f"<h2>{_h(cost.title)}</h2>", to_html(cost)]
        md = md[:2] + [to_markdown(cost), ""] + md[2:]
    page += sections + ["</body>", "</html>"]
    (report_dir / "report.md").write_text("\n".join(md).rstrip("\n") + "\n", encoding="utf-8")
    html_path = report_dir / REPORT_HTML
    html_path.write_text("\n".join(page) + "\n", encoding="utf-8")
    return html_path
