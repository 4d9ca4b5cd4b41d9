"""report.html: the same Table objects as the .md / .tex / .csv files (rendered by ``render.to_html``), the
figures embedded, and a link to every file the report wrote. Self-contained: inline CSS, relative links."""

from __future__ import annotations

import html

from harness.results import RunResult
from reports.render import to_html
from reports.table import Table

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
table.report-table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
table.report-table caption { caption-side: top; text-align: left; padding-bottom: 0.5em; color: #444; }
table.report-table th, table.report-table td { padding: 0.25em 0.6em; }
table.report-table thead { border-top: 2px solid #222; border-bottom: 1px solid #222; }
table.report-table tbody { border-top: 1px solid #222; }
table.report-table tbody:last-child { border-bottom: 2px solid #222; }
table.report-table tr.block-start td { border-top: 1px dashed #999; }
table.report-table td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.report-table td.label { text-align: left; vertical-align: top; }
table.report-table small { color: #777; }
tbody.reference-title th { text-align: left; font-style: italic; background: #f2f2f2; font-weight: normal; }
tbody.reference td { color: #555; background: #fafafa; font-style: italic; }
p.warning { background: #fff3cd; border: 1px solid #d39e00; padding: 0.5em 1em; }
ul.notes { font-size: 0.85em; color: #444; }
figure img { max-width: 100%; border: 1px solid #ddd; }
"""


def _h(s: str) -> str:
    return html.escape(s, quote=True)


def _link(href: str, text: str | None = None) -> str:
    return f'<a href="{_h(href)}">{_h(text or href)}</a>'


def report_page(result: RunResult, tables: list[Table], figures: list[tuple[str, str]], files: list[str],
                results_link: str) -> str:
    """``figures``: (png file name, caption); ``files``: every file written beside report.html (relative names)."""
    title = f"dWorldEval harness report: {result.suite}"
    first = tables[0] if tables else None
    out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">', f"<title>{_h(title)}</title>",
           f"<style>{STYLE}</style>", "</head>", "<body>", f"<h1>{_h(title)}</h1>"]
    if first:
        out += ["<ul>", *[f"<li>{_h(p)}</li>" for p in first.provenance], "</ul>"]
        out += [f'<p class="warning"><strong>WARNING:</strong> {_h(w)}</p>' for w in first.warnings]
    out += ["<p>Input: " + _link(results_link, "results.json") + ". All Markdown tables: "
            + _link("report.md") + ".</p>", "<h2>Tables</h2>"]
    for t in tables:
        links = " · ".join(_link(f"{t.name}.{ext}", ext) for ext in ("md", "tex", "csv"))
        out += [f'<h3 id="h-{_h(t.name)}">{_h(t.title)}</h3>', f"<p>{_h(t.name)}: {links}</p>", to_html(t)]
    if figures:
        out.append("<h2>Figures</h2>")
        for png, caption in figures:
            out += ["<figure>", f'<a href="{_h(png)}"><img src="{_h(png)}" alt="{_h(caption)}"></a>',
                    f"<figcaption>{_h(caption)} ({_link(png)})</figcaption>", "</figure>"]
    out += ["<h2>Files</h2>", "<ul>", *[f"<li>{_link(f)}</li>" for f in files], "</ul>", "</body>", "</html>"]
    return "\n".join(out) + "\n"
