"""The one table model every report table is built as, and rendered from (Markdown, LaTeX, CSV, HTML).

A ``Table`` is label columns (text: Method, Dataset, Viewpoint, ...) followed by value columns (numbers), an
optional spanning header per run of value columns (the paper's ``\\multicolumn`` + ``\\cmidrule``), measured
row groups and paper-reference blocks. Layout terms, as the paper's tables use them::

    group  -- rows between two \\midrule  (Table 1: baselines | models; Table 4: one platform)
    block  -- rows between two \\cmidrule inside a group, and the scope of "bold = best" (Table 4: one view)

Bold is computed here, once, for every renderer: the best value per column within a block, among rows that
``contends`` (world models under test). The oracle / copy-last rows and every paper row never contend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator

from harness.results import MetricValue

DECIMALS = 3  # every numeric cell shows 3 decimals, as the paper's tables do


@dataclass(frozen=True)
class Cell:
    """One number: a measured aggregate (value, 95% interval, n) or a paper value (no interval, no n)."""

    value: float
    ci_low: float = math.nan
    ci_high: float = math.nan
    n: int | None = None  # None: a paper number (the paper gives no n); 0: an empty aggregate (value NaN)
    excluded: int = 0
    higher_is_better: bool | None = None
    integer: bool = False  # a count (a confusion matrix cell): shown without decimals
    p_value: bool = False  # a p-value: "<0.001" below what 3 decimals show

    @classmethod
    def measured(cls, m: MetricValue) -> "Cell":
        return cls(value=m.value, ci_low=m.ci_low, ci_high=m.ci_high, n=m.n, excluded=m.excluded,
                   higher_is_better=m.higher_is_better)

    @classmethod
    def paper(cls, value: float) -> "Cell":
        return cls(value=float(value))

    @property
    def is_nan(self) -> bool:
        return math.isnan(self.value)

    @property
    def has_interval(self) -> bool:
        return not (math.isnan(self.ci_low) or math.isnan(self.ci_high))

    @property
    def half_width(self) -> float:
        return (self.ci_high - self.ci_low) / 2


@dataclass(frozen=True)
class LabelColumn:
    key: str  # CSV column name
    header: str


@dataclass(frozen=True)
class ValueColumn:
    key: str  # CSV "column" value; the key paper_reference.toml names
    header: str
    group: str | None = None  # spanning header over consecutive columns with the same group


@dataclass
class Row:
    labels: tuple[str, ...]
    cells: tuple[Cell | None, ...]  # one per value column; None = not part of this row's source (blank)
    contends: bool = True  # False: baseline rows (oracle, copy-last) and paper rows are never bolded
    key: str = ""  # the model key in results.json ("" for a paper row): the CSV's model column


@dataclass
class RowGroup:
    blocks: list[list[Row]]

    @classmethod
    def of(cls, rows: list[Row]) -> "RowGroup":
        return cls(blocks=[rows])

    @property
    def rows(self) -> list[Row]:
        return [r for b in self.blocks for r in b]


@dataclass
class ReferenceBlock:
    """The paper's published numbers for this table: shown apart, labelled, never measured, never bolded."""

    title: str  # "Paper reference: Table 1 (LIBERO; not measured by this harness)"
    source: str  # "dWorldEval paper Table 1 (tab:wm_lpips; LIBERO, 256², 8B model)"
    groups: list[RowGroup]


@dataclass
class Table:
    name: str  # file stem: <name>.md / .tex / .csv
    title: str
    provenance: list[str]  # what produced the numbers: platform, profile, backbone, dataset, git, created
    label_columns: list[LabelColumn]
    value_columns: list[ValueColumn]
    groups: list[RowGroup]
    references: list[ReferenceBlock] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    footnotes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        for row in self.all_rows():
            assert len(row.labels) == len(self.label_columns), (self.name, row.labels)
            assert len(row.cells) == len(self.value_columns), (self.name, row.labels)

    def all_rows(self) -> Iterator[Row]:
        for g in self.groups:
            yield from g.rows
        for ref in self.references:
            for g in ref.groups:
                yield from g.rows

    @property
    def n_columns(self) -> int:
        return len(self.label_columns) + len(self.value_columns)


def column_groups(columns: list[ValueColumn]) -> list[tuple[str | None, int, int]]:
    """Runs of consecutive value columns sharing a spanning header: (group, first index, count)."""
    runs: list[tuple[str | None, int, int]] = []
    for i, c in enumerate(columns):
        if runs and c.group is not None and runs[-1][0] == c.group:
            g, start, count = runs[-1]
            runs[-1] = (g, start, count + 1)
        else:
            runs.append((c.group, i, 1))
    return runs


def best_flags(group: RowGroup) -> list[list[bool]]:
    """Per row of ``group.rows``, per value column: is this cell the best of its block (ties all bold)?

    Compared at the displayed precision, among contending rows with a value (at least two); a column whose cells
    disagree on the direction (or have none, as paper cells) gets no bold.
    """
    flags: list[list[bool]] = []
    for block in group.blocks:
        block_flags = [[False] * len(r.cells) for r in block]
        n_cols = len(block[0].cells) if block else 0
        for c in range(n_cols):
            cands = [(i, r.cells[c]) for i, r in enumerate(block)
                     if r.contends and r.cells[c] is not None and not r.cells[c].is_nan]
            directions = {cell.higher_is_better for _, cell in cands}
            if len(cands) < 2 or len(directions) != 1 or None in directions:
                continue  # a lone value is not "best" of anything; mixed or unknown direction: no bold
            rounded = [(i, round(cell.value, DECIMALS)) for i, cell in cands]
            target = (max if directions.pop() else min)(v for _, v in rounded)
            for i, v in rounded:
                block_flags[i][c] = v == target
        flags.extend(block_flags)
    return flags


def label_spans(group: RowGroup) -> list[list[int]]:
    """Per row, per label column: rows a label cell spans (``\\multirow`` / ``rowspan``); 0 = covered above.

    A label merges with the rows below while they share it and every label to its left (so a Viewpoint never
    merges across two Datasets); the last label column never merges (it names the row).
    """
    rows = group.rows
    n_labels = len(rows[0].labels) if rows else 0
    spans = [[1] * n_labels for _ in rows]
    for j in range(n_labels - 1):
        i = 0
        while i < len(rows):
            k = i + 1
            while k < len(rows) and rows[k].labels[: j + 1] == rows[i].labels[: j + 1]:
                spans[k][j] = 0
                k += 1
            spans[i][j] = k - i
            i = k
    return spans


def block_starts(group: RowGroup) -> dict[int, int]:
    """Row index (in ``group.rows``) where a block after the first begins -> the first label column that changes.

    The renderers draw a partial rule (``\\cmidrule``) there, from that column to the last.
    """
    out: dict[int, int] = {}
    index = 0
    prev: Row | None = None
    for block in group.blocks:
        if prev is not None and block:
            first = block[0]
            changed = next((j for j, (a, b) in enumerate(zip(prev.labels, first.labels)) if a != b),
                           len(first.labels) - 1)
            out[index] = changed
        index += len(block)
        if block:
            prev = block[-1]
    return out
