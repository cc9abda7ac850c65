"""The report's blocks as Markdown, LaTeX, JSON or CSV text, written atomically beside its plots."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from tirl.report.blocks import report_blocks
from tirl.report.figures import ablation_plots, training_plots
from tirl.report.results import Results
from tirl.report.tables import Block, Heading, REPORT_LABELS, Table, format_cell
from tirl.table import column_label, markdown_table


def label_of(column: str) -> str:
    return REPORT_LABELS.get(column) or column_label(column)


def latex_escape(text: str) -> str:
    for plain, tex in (("\\", r"\textbackslash{}"), ("_", r"\_"), ("&", r"\&"), ("%", r"\%"), ("±", r"$\pm$"),
                       ("≥", r"$\geq$"), ("†", r"$\dagger$")):
        text = text.replace(plain, tex)
    return text


def latex_table(t: Table) -> str:
    """A table as a LaTeX tabular (booktabs)."""
    header = " & ".join(["Method", *(latex_escape(label_of(c)) for c in t.columns)])
    lines = [r"\begin{tabular}{l" + "r" * len(t.columns) + "}", r"\toprule", header + r" \\", r"\midrule"]
    for method, cells in t.cells.items():
        text = [latex_escape(format_cell(cells[c], t.digits)) if c in cells else "--" for c in t.columns]
        text = [rf"\textbf{{{x}}}" if (method, c) in t.bold else x for x, c in zip(text, t.columns)]
        lines.append(" & ".join([latex_escape(method), *text]) + r" \\")
    return "\n".join([*lines, r"\bottomrule", r"\end{tabular}"])


def markdown(t: Table) -> str:
    labelled = {m: {label_of(c): s for c, s in cells.items()} for m, cells in t.cells.items()}
    bold = {(m, label_of(c)) for m, c in t.bold}
    return markdown_table(labelled, [label_of(c) for c in t.columns], t.digits, format_cell, bold=bold)


def render_text(blocks: list[Block], fmt_name: str) -> str:
    """Markdown or LaTeX: headings (level 0: a paragraph), each table under its note."""
    parts = []
    for block in blocks:
        if isinstance(block, Heading):
            parts.append(text_heading(block, fmt_name))
            continue
        if block.note:
            parts.append(block.note if fmt_name == "md" else rf"\par {latex_escape(block.note)}\par")
        parts.append(markdown(block) if fmt_name == "md" else latex_table(block))
    return "\n\n".join(parts) + "\n"


def text_heading(h: Heading, fmt_name: str) -> str:
    if fmt_name == "md":
        return "#" * h.level + " " + h.text if h.level else h.text
    if h.level == 0:
        return rf"\par {latex_escape(h.text)}\par"
    return ("\\section*{" if h.level == 2 else "\\subsection*{") + latex_escape(h.text) + "}"


def json_tables(blocks: list[Block]) -> list[dict[str, Any]]:
    """Every table as a dict: section, title, note, columns (key and label), rows (method, cells of numbers)."""
    return [{"section": t.section, "title": t.title, "note": t.note,
             "columns": [{"key": c, "label": label_of(c)} for c in t.columns],
             "rows": [{"method": m, "cells": {c: clean(cells[c]) for c in t.columns if c in cells},
                       "bold": [c for c in t.columns if (m, c) in t.bold]} for m, cells in t.cells.items()]}
            for t in blocks if isinstance(t, Table)]


def clean(cell: dict[str, Any]) -> dict[str, Any]:
    """A cell for JSON: NaN (an undefined std) as null."""
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in cell.items()}


CSV_FIELDS = ("section", "title", "method", "column", "label", "mean", "std", "low", "high", "iqm", "p", "text", "mark",
              "bold")


def csv_text(blocks: list[Block]) -> str:
    """Every table cell as one CSV line (long format), headed by CSV_FIELDS."""
    out = io.StringIO()
    writer = csv.DictWriter(out, CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for t in json_tables(blocks):
        for row in t["rows"]:
            for c in t["columns"]:
                if c["key"] in row["cells"]:
                    writer.writerow({"section": t["section"], "title": t["title"], "method": row["method"],
                                     "column": c["key"], "label": c["label"], "bold": c["key"] in row["bold"],
                                     **row["cells"][c["key"]]})
    return out.getvalue()


FORMATS = ("md", "latex", "json", "csv")


def render(results: Results, fmt_name: str = "md", paper: bool = False, summary: bool = False) -> str:
    """The whole report (or, with summary, its summary alone) as Markdown, LaTeX, JSON or CSV text; with paper,
    the paper's table under each of ours."""
    blocks = report_blocks(results, paper, summary)
    if fmt_name == "json":
        return json.dumps(json_tables(blocks), indent=1) + "\n"
    if fmt_name == "csv":
        return csv_text(blocks)
    return render_text(blocks, fmt_name)


SUFFIX = {"md": "md", "latex": "tex", "json": "json", "csv": "csv"}


def write_report(results: Results, text: str, fmt_name: str, out: Path) -> list[Path]:
    """report.md (.tex, .json, .csv), and the PNG plots, in out."""
    from tirl.checkpoint import atomic_write

    out.mkdir(parents=True, exist_ok=True)
    path = out / f"report.{SUFFIX[fmt_name]}"
    atomic_write(path, lambda f: f.write(text.encode()))
    return [path, *ablation_plots(results, out), *training_plots(results, out)]
