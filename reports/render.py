"""Renderers of a ``Table``: Markdown, LaTeX (booktabs, the paper's layout), CSV (every cell's n and interval),
and an HTML fragment for report.html. All four read the same Table, and the same bold flags (``best_flags``).

Cell text: Markdown and HTML show ``0.215 ±0.012 (n=63)`` (± the half-width of the bootstrap 95% interval);
LaTeX shows the value only, as the paper does; CSV has value, ci_low, ci_high, n, excluded for every cell
(one row per cell, written through a pandas frame: ``table_frame``).
NaN (an empty aggregate, n = 0) is "—" (``---`` in LaTeX), never 0. A blank cell is not part of that row's
source (e.g. a horizon the paper did not report).
"""

from __future__ import annotations

import html
import math

from reports.table import Cell, RowGroup, Table, best_flags, block_starts, column_groups, label_spans, DECIMALS

DASH = "—"


def number(x: float) -> str:
    s = f"{x:.{DECIMALS}f}"
    return s[1:] if s.startswith("-") and float(s) == 0 else s  # no "-0.000"


def cell_parts(cell: Cell | None) -> tuple[str, str]:
    """(value text, interval-and-n text) for Markdown and HTML."""
    if cell is None:
        return "", ""
    n = "" if cell.n is None else f"(n={cell.n})"
    if cell.is_nan:
        return DASH, n
    pm = f"±{number(cell.half_width)}" if cell.has_interval else ""
    return _value_text(cell), " ".join(p for p in (pm, n) if p)


def _value_text(cell: Cell) -> str:
    if cell.integer:
        return str(int(round(cell.value)))
    if cell.p_value and cell.value < 10 ** -DECIMALS:
        return f"<{10 ** -DECIMALS:.{DECIMALS}f}"
    return number(cell.value)


def value_header(table: Table, index: int) -> str:
    c = table.value_columns[index]
    return c.header if c.group is None else f"{c.group}: {c.header}"


# ---------------------------------------------------------------- Markdown

def _md_escape(s: str) -> str:
    return s.replace("|", "\\|")


def _md_rows(table: Table, groups: list[RowGroup], with_bold: bool) -> list[str]:
    lines = []
    for g in groups:
        flags = best_flags(g) if with_bold else None
        for i, (row, spans) in enumerate(zip(g.rows, label_spans(g))):
            labels = [_md_escape(t) if s else "" for t, s in zip(row.labels, spans)]
            values = []
            for c, cell in enumerate(row.cells):
                v, extra = cell_parts(cell)
                if flags and flags[i][c]:
                    v = f"**{v}**"
                values.append(" ".join(p for p in (v, extra) if p))
            lines.append("| " + " | ".join(labels + values) + " |")
    return lines


def _md_table(table: Table, groups: list[RowGroup], with_bold: bool) -> list[str]:
    headers = [c.header for c in table.label_columns] + [value_header(table, i)
                                                         for i in range(len(table.value_columns))]
    align = [":---"] * len(table.label_columns) + ["---:"] * len(table.value_columns)
    return ["| " + " | ".join(_md_escape(h) for h in headers) + " |", "| " + " | ".join(align) + " |",
            *_md_rows(table, groups, with_bold)]


def to_markdown(table: Table, heading_level: int = 2) -> str:
    out = [f"{'#' * heading_level} {table.title}", ""]
    out += [f"- {line}" for line in table.provenance] + [""]
    for w in table.warnings:
        out += [f"> **WARNING:** {w}", ""]
    out += _md_table(table, table.groups, with_bold=True) + [""]
    for ref in table.references:
        out += [f"**{ref.title}**  ", f"Source: {ref.source}", ""]
        out += _md_table(table, ref.groups, with_bold=False) + [""]
    notes = ["Cells: value ±half-width of the bootstrap 95% interval (n = items averaged); "
             f"{DASH}: no data (n = 0); paper values have no interval or n."] + table.footnotes
    out += ["Notes:"] + [f"- {n}" for n in notes]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- LaTeX

_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
_LATEX_UNICODE = {"Δ": r"$\Delta$", "↓": r"$\downarrow$", "↑": r"$\uparrow$", "²": r"$^2$", "±": r"$\pm$",
                  "—": "---", "–": "--", "×": r"$\times$", "∈": r"$\in$", "≠": r"$\neq$", "π": r"$\pi$",
                  "ô": r"$\hat{o}$", "≤": r"$\leq$", "≥": r"$\geq$", "·": r"$\cdot$",
                  "ρ": r"$\rho$", "τ": r"$\tau$", "<": r"$<$", ">": r"$>$"}


def latex_text(s: str) -> str:
    """Plain text (with the few Unicode symbols the tables use) as LaTeX source."""
    return "".join(_LATEX_SPECIAL.get(ch) or _LATEX_UNICODE.get(ch) or ch for ch in s)


def _tex_cell(cell: Cell | None, bold: bool) -> str:
    if cell is None:
        return ""
    if cell.is_nan:
        return "---"
    v = latex_text(_value_text(cell))
    return rf"\textbf{{{v}}}" if bold else v


def _tex_header(table: Table) -> list[str]:
    runs = column_groups(table.value_columns)
    n_labels = len(table.label_columns)
    if all(g is None for g, _, _ in runs):
        return [" & ".join(latex_text(h) for h in [c.header for c in table.label_columns]
                           + [c.header for c in table.value_columns]) + r" \\"]
    top = [rf"\multirow{{2}}{{*}}{{{latex_text(c.header)}}}" for c in table.label_columns]
    bottom = [""] * n_labels
    rules = []
    for group, start, count in runs:
        cols = table.value_columns[start:start + count]
        if group is None:
            top += [rf"\multirow{{2}}{{*}}{{{latex_text(c.header)}}}" for c in cols]
            bottom += [""] * count
        else:
            top.append(rf"\multicolumn{{{count}}}{{c}}{{{latex_text(group)}}}")
            bottom += [latex_text(c.header) for c in cols]
            first = n_labels + start + 1
            rules.append(rf"\cmidrule(lr){{{first}-{first + count - 1}}}")
    return [" & ".join(top) + r" \\", " ".join(rules), " & ".join(bottom) + r" \\"]


def _tex_groups(table: Table, groups: list[RowGroup], with_bold: bool) -> list[str]:
    lines = []
    for gi, g in enumerate(groups):
        if gi:
            lines.append(r"\midrule")
        flags = best_flags(g) if with_bold else None
        starts = block_starts(g)
        for i, (row, spans) in enumerate(zip(g.rows, label_spans(g))):
            if i in starts:
                lines.append(rf"\cmidrule(lr){{{starts[i] + 1}-{table.n_columns}}}")
            labels = ["" if s == 0 else latex_text(t) if s == 1 else rf"\multirow{{{s}}}{{*}}{{{latex_text(t)}}}"
                      for t, s in zip(row.labels, spans)]
            cells = [_tex_cell(c, bool(flags and flags[i][k])) for k, c in enumerate(row.cells)]
            line = " & ".join(labels + cells) + r" \\"
            lines.append("{}" + line if line.startswith("[") else line)  # else read as the \\[skip] before it
    return lines


def to_latex(table: Table) -> str:
    caption = " ".join([rf"\textbf{{{latex_text(table.title)}.}}"]
                       + [rf"\textbf{{Warning:}} {latex_text(w)}" for w in table.warnings]
                       + [latex_text(p) for p in table.provenance])
    spec = "l" * len(table.label_columns) + "c" * len(table.value_columns)
    out = [f"% {table.name}: generated by reports (dworldeval-harness) from results.json; "
           r"needs \usepackage{booktabs,multirow}.",
           r"\begin{table}[t]", r"\centering", r"\small", rf"\caption{{{caption}}}",
           rf"\label{{tab:harness-{table.name.replace('_', '-')}}}", rf"\begin{{tabular}}{{{spec}}}", r"\toprule",
           *_tex_header(table), r"\midrule", *_tex_groups(table, table.groups, with_bold=True)]
    for ref in table.references:
        out += [r"\midrule", rf"\multicolumn{{{table.n_columns}}}{{l}}{{\textit{{{latex_text(ref.title)}}}}} \\",
                r"\midrule", *_tex_groups(table, ref.groups, with_bold=False)]
    out += [r"\bottomrule", r"\end{tabular}", r"\par\smallskip", r"{\footnotesize"]
    notes = [f"Values only; intervals and n are in {table.name}.csv. — : no data (n = 0)."]
    notes += [f"{ref.title}: {ref.source}." for ref in table.references] + table.footnotes
    out += [latex_text(n) + r"\par" for n in notes]
    out += ["}", r"\end{table}"]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- CSV

def _csv_num(x: float) -> str:
    return "NaN" if math.isnan(x) else f"{x:.6f}"


def table_frame(table: Table):
    """The table as a pandas DataFrame, one row per non-blank cell, every field text as the CSV writes it.

    Columns: table, block (measured | paper reference), source, model, one per label column, column (the value
    column's key), value, ci_low, ci_high, n, excluded (empty for paper cells), higher_is_better, bold.
    """
    import pandas as pd

    header = ["table", "block", "source", "model", *[c.key for c in table.label_columns], "column", "value",
              "ci_low", "ci_high", "n", "excluded", "higher_is_better", "bold"]
    rows = []
    blocks = [("measured", "this run", table.groups, True)]
    blocks += [("paper reference", ref.source, ref.groups, False) for ref in table.references]
    for block, source, groups, with_bold in blocks:
        for g in groups:
            flags = best_flags(g) if with_bold else None
            for i, row in enumerate(g.rows):
                for k, cell in enumerate(row.cells):
                    if cell is None:
                        continue
                    paper = cell.n is None
                    hib = "" if cell.higher_is_better is None else str(cell.higher_is_better).lower()
                    rows.append([table.name, block, source, row.key, *row.labels, table.value_columns[k].key,
                                 _csv_num(cell.value), "" if paper else _csv_num(cell.ci_low),
                                 "" if paper else _csv_num(cell.ci_high), "" if paper else str(cell.n),
                                 "" if paper else str(cell.excluded), hib, str(bool(flags and flags[i][k])).lower()])
    # text columns: the numbers keep the 6 decimals and "NaN" above, whatever pandas would make of floats
    return pd.DataFrame(rows, columns=header, dtype=object)


def to_csv(table: Table) -> str:
    """The table's CSV: ``table_frame`` written by pandas (minimal quoting, "\\n" line ends)."""
    return table_frame(table).to_csv(index=False, lineterminator="\n")


# ---------------------------------------------------------------- HTML fragment

def _h(s: str) -> str:
    return html.escape(s, quote=True)


def _html_header(table: Table) -> list[str]:
    runs = column_groups(table.value_columns)
    two = any(g is not None for g, _, _ in runs)
    rs = ' rowspan="2"' if two else ""
    top = [f'<th class="label"{rs}>{_h(c.header)}</th>' for c in table.label_columns]
    bottom = []
    for group, start, count in runs:
        cols = table.value_columns[start:start + count]
        if group is None:
            top += [f"<th{rs}>{_h(c.header)}</th>" for c in cols]
        else:
            top.append(f'<th colspan="{count}" class="group">{_h(group)}</th>')
            bottom += [f"<th>{_h(c.header)}</th>" for c in cols]
    rows = ["<tr>" + "".join(top) + "</tr>"] + (["<tr>" + "".join(bottom) + "</tr>"] if two else [])
    return ["<thead>", *rows, "</thead>"]


def _rowspan(span: int) -> str:
    return f' rowspan="{span}"' if span > 1 else ""


def _html_groups(groups: list[RowGroup], with_bold: bool, css: str) -> list[str]:
    out = []
    for g in groups:
        out.append(f'<tbody class="{css}">')
        flags = best_flags(g) if with_bold else None
        starts = block_starts(g)
        for i, (row, spans) in enumerate(zip(g.rows, label_spans(g))):
            tds = [f'<td class="label"{_rowspan(s)}>{_h(t)}</td>' for t, s in zip(row.labels, spans) if s]
            for k, cell in enumerate(row.cells):
                v, extra = cell_parts(cell)
                v = f"<b>{_h(v)}</b>" if flags and flags[i][k] else _h(v)
                tip = "" if cell is None or not cell.has_interval else \
                    f' title="95% interval [{number(cell.ci_low)}, {number(cell.ci_high)}]"'
                tds.append(f'<td class="num"{tip}>{v}{f" <small>{_h(extra)}</small>" if extra else ""}</td>')
            cls = ' class="block-start"' if i in starts else ""
            out.append(f"<tr{cls}>" + "".join(tds) + "</tr>")
        out.append("</tbody>")
    return out


def to_html(table: Table) -> str:
    caption = [f"<strong>{_h(table.title)}</strong>"] + [_h(p) for p in table.provenance]
    # the box scrolls, not the page, when a table is wider than it (controllability_all_metrics at 1280 px)
    out = ['<div class="table-scroll">',
           f'<table class="report-table" id="{_h(table.name)}">', "<caption>" + "<br>".join(caption) + "</caption>",
           *_html_header(table), *_html_groups(table.groups, True, "measured")]
    for ref in table.references:
        out += ['<tbody class="reference-title">',
                f'<tr><th colspan="{table.n_columns}">{_h(ref.title)}<br><small>Source: {_h(ref.source)}'
                "</small></th></tr>", "</tbody>", *_html_groups(ref.groups, False, "reference")]
    out += ["</table>", "</div>"]
    out += [f'<p class="warning"><strong>WARNING:</strong> {_h(w)}</p>' for w in table.warnings]
    notes = ["Cells: value ±half-width of the bootstrap 95% interval (n = items averaged; hover a cell for the "
             f"interval); {DASH}: no data (n = 0)."] + table.footnotes
    out += ['<ul class="notes">', *[f"<li>{_h(n)}</li>" for n in notes], "</ul>"]
    return "\n".join(out) + "\n"
