"""Report generator: the paper's tables (Markdown, LaTeX, CSV), plots and report.html.

``build_report(run_dir)`` writes ``<run_dir>/report/``; ``tables_for(result)`` gives the ``Table`` objects a
suite's results make (reports/tables.py), which ``to_markdown`` / ``to_latex`` / ``to_csv`` render.
"""

from reports.build import build_report
from reports.errors import ReportError
from reports.render import to_csv, to_html, to_latex, to_markdown
from reports.table import Table
from reports.tables import tables_for, tables_over_platforms

__all__ = ["build_report", "tables_for", "tables_over_platforms", "Table", "ReportError", "to_markdown", "to_latex",
           "to_csv", "to_html"]
