"""Table cells and blocks: mean ± std over seeds, rliable's CIs, IQMs and probabilities of improvement, and the
Table and Heading blocks a report is made of.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from tirl.report.results import WORST_PAIRED
from tirl.report.rows import Cells, Rows, columns_of
from tirl.stats import MIN_CI_SEEDS, improvement_probability, iqm_cis, mean_cis, separated
from tirl.table import digits_for, format_score, seed_score

TRAIN_COST = "train_h"
REPORT_LABELS = {TRAIN_COST: "Train (h / 1e6 steps)", "steps": "Steps", "seeds": "Seeds",
                 "average-gray": "Average (gray-box)", "average-white": "Average (white-box)",
                 "worst-of-all-white": "Worst of all (white-box)", "worst-of-all-from": "Worst of all from",
                 "clears-sac": "CI above SAC's", "iqm:average": "Average: IQM [95% CI]",
                 "iqm:worst-paired": "Worst (paired): IQM [95% CI]", "poi:average": "Average: P(> SAC)",
                 "poi:worst-paired": "Worst (paired): P(> SAC)", "before": "Before the fix", "after": "After",
                 "revision": "Revision"}


class Intervals:
    """The 95% CIs of the mean (and IQMs) of every cell of MIN_CI_SEEDS seeds or more of a report, computed in one
    bootstrap per seed count (fast; each cell's CI depends on its own values alone, so it is the same in every
    table and every report)."""

    def __init__(self, samples: Iterable[tuple[float, ...]]):
        unique = sorted({tuple(s) for s in samples if len(s) >= MIN_CI_SEEDS})
        self.mean: dict[tuple[float, ...], tuple[float, float]] = {}
        self.iqm: dict[tuple[float, ...], tuple[float, float, float]] = {}
        for n in sorted({len(s) for s in unique}):
            group = [s for s in unique if len(s) == n]
            self.mean.update(zip(group, mean_cis(group)))
            self.iqm.update(zip(group, iqm_cis(group)))

    def of(self, values: list[float]) -> tuple[float, float] | None:
        return self.mean.get(tuple(values))


def score_cells(rows: Rows) -> Cells:
    """Mean and std over seeds per cell (std NaN for a single seed), with its seed count where fewer of the row's
    seeds have it."""
    out: Cells = {}
    for method, cells in rows.items():
        n = max(map(len, cells.values()))
        out[method] = {c: {**dict(zip(("mean", "std"), seed_score(v))), **({"seeds": len(v)} if len(v) < n else {})}
                       for c, v in cells.items()}
    return out


def ci_cells(rows: Rows, intervals: Intervals) -> Cells:
    return {m: {c: {"low": ci[0], "high": ci[1]} for c, v in cells.items() if (ci := intervals.of(v)) is not None}
            for m, cells in rows.items()}


def separated_best(rows: Rows, intervals: Intervals) -> set[tuple[str, str]]:
    """(method, column) of each column's best mean whose CI lies above every other row's CI (the mean of a row
    with too few seeds for a CI counts as a point)."""
    bold = set()
    for column in columns_of(rows):
        means = {m: float(np.mean(cells[column])) for m, cells in rows.items() if column in cells}
        best = max(means, key=means.get) if len(means) > 1 else None
        ci = intervals.of(rows[best][column]) if best else None
        others = [intervals.of(rows[m][column]) or (means[m], means[m]) for m in means if m != best]
        if ci is not None and all(separated(ci, other) for other in others):
            bold.add((best, column))
    return bold


def stats_cells(rows: Rows, references: dict[str, str], intervals: Intervals) -> Cells:
    """Per row: the IQM [95% CI] of Average and Worst (paired), and the probability of improvement over its SAC row."""
    out: Cells = {}
    for method, cells in rows.items():
        row = out.setdefault(method, {})
        for column in ("average", WORST_PAIRED):
            if (iqm := intervals.iqm.get(tuple(cells[column]))) is not None:
                row[f"iqm:{column}"] = dict(zip(("iqm", "low", "high"), iqm))
            sac = references.get(method)
            if sac is not None and sac != method:
                row[f"poi:{column}"] = {"p": improvement_probability(cells[column], rows[sac][column])}
    return out


@dataclass
class Table:
    """One table of the report: its section and setting, the sentence above it, rows of named numbers."""

    section: str
    title: str
    note: str
    cells: Cells
    columns: list[str]
    digits: int
    bold: set[tuple[str, str]] = field(default_factory=set)


@dataclass
class Heading:
    text: str
    level: int


Block = Table | Heading


def cell_digits(cells: Cells) -> int:
    """The decimals a table's numbers take (tirl.table.digits_for), from its cells' means."""
    return digits_for({m: {c: (s["mean"], 0.0) for c, s in row.items() if "mean" in s} for m, row in cells.items()})


def format_cell(cell: dict[str, Any], digits: int) -> str:
    """mean ± std, [low, high], IQM [low, high], a probability, or text; with its mark, if any."""
    if "mark" in cell:
        return format_cell({k: v for k, v in cell.items() if k != "mark"}, digits) + cell["mark"]
    if "text" in cell:
        return cell["text"]
    if "p" in cell:
        return f"{cell['p']:.2f}"
    if "iqm" in cell:
        return f"{cell['iqm']:.{digits}f} [{cell['low']:.{digits}f}, {cell['high']:.{digits}f}]"
    if "low" in cell:
        return f"[{cell['low']:.{digits}f}, {cell['high']:.{digits}f}]"
    seeds = f" ({cell['seeds']} seed{'s' if cell['seeds'] > 1 else ''})" if "seeds" in cell else ""
    return format_score((cell["mean"], cell.get("std", math.nan)), digits) + seeds


def quoted_cells(rows: dict[str, dict[str, tuple[float, float]]]) -> Cells:
    return {m: {c: {"mean": s[0], "std": s[1]} for c, s in cells.items()} for m, cells in rows.items()}
