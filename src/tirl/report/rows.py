"""What a table holds: a setting's complete runs with their Averages and Worsts, the beyond-paper and search
columns, runs grouped into method rows, and the marks on cells a later attack fix supersedes.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from tirl.attacks import PAPER_ATTACKS
from tirl.report.results import (Cell, NATURAL, Results, WORST, WORST_OF, WORST_OF_ALL, WORST_PAIRED, base_method,
                                 family, flat, method_order, paired_worst)
from tirl.revisions import FIXES
from tirl.table import LABELS, column_rank

Rows = dict[str, dict[str, list[float]]]  # method -> column -> one value per run
Cells = dict[str, dict[str, dict[str, float]]]  # method -> column -> named numbers ({"mean", "std"}, ...)
SUPERSEDED = "‡"
DERIVED = ("average", WORST, WORST_PAIRED, WORST_OF_ALL)  # the columns built on a row's attack columns


def superseded_note() -> str:
    """The line under a table with superseded cells: what the mark means, and the fixes."""
    fixes = "; ".join(f"{LABELS.get(a, a)}: {fix.what}" for a, fs in FIXES.items() for fix in fs)
    return (f"{SUPERSEDED}: computed before a fix to its attack and not rerun since (tirl.revisions: "
            f"{fixes}), and the Averages and Worsts built on such cells.")


def superseded_columns(results: Results, per_run: dict[str, dict[str, Cell]]) -> dict[str, set[str]]:
    """Method label -> its columns with a superseded cell in any of its runs, and the derived columns with them."""
    out: dict[str, set[str]] = {}
    for run, row in per_run.items():
        stale = {c for c, cell in row.items() if cell.superseded}
        if stale:
            out.setdefault(results.runs[run]["method"], set()).update(stale | set(DERIVED))
    return out


def mark(cells: Cells, stale: dict[str, set[str]], label: dict[str, str] | None = None) -> Cells:
    """The cells with the superseded mark on each (method, column) of stale (methods renamed by label)."""
    for method, columns in stale.items():
        row = cells.get((label or {}).get(method, method), {})
        for column in columns & row.keys():
            row[column] = {**row[column], "mark": SUPERSEDED}
    return cells


def paper_cells(results: Results, per_run: dict[str, dict[str, Cell]]) -> dict[str, dict[str, float]]:
    """The runs of one setting that are complete: with their natural return and every paper attack any run has
    there, at some budget (a grid stopped half-way shows its finished runs); plus worst-of where it was run,
    and their Average, Worst and Worst (paired) over the attack columns every run of their row has (so a
    row's seeds average alike; a column only some of them have is shown, and says so)."""
    families = {family(c) for row in per_run.values() for c in row if family(c) in PAPER_ATTACKS}
    complete = [run for run, row in per_run.items()
                if NATURAL in row and families and {family(c) for c in row if family(c) in PAPER_ATTACKS} == families]
    out = {}
    for runs in row_runs(results, complete).values():
        common = set.intersection(*(set(per_run[r]) for r in runs))
        for run in runs:
            row = per_run[run]
            own = sorted((c for c in row if family(c) in PAPER_ATTACKS), key=column_rank)
            shared = [c for c in own if c in common]
            basis = shared if {family(c) for c in shared} == families else own
            protocol_cells = [row[NATURAL].mean] + [row[full_or_best(a, basis)].mean for a in sorted(families)]
            cells = {c: row[c].mean for c in [NATURAL, *own, *([WORST_OF] if WORST_OF in row else [])]}
            cells.update({"average": float(np.mean(protocol_cells)), WORST: min(row[a].mean for a in basis),
                          WORST_PAIRED: paired_worst(row, basis)})
            out[run] = cells
    return out


def full_or_best(attack: str, columns: list[str]) -> str:
    """The column of attack the paper protocol's Average uses: its full budget, else the largest budget run."""
    mine = [c for c in columns if family(c) == attack]
    return attack if attack in mine else max(mine, key=lambda c: float(c.split("@")[1]))


def every_attack(results: Results, per_run: dict[str, dict[str, Cell]], runs: Iterable[str]) -> dict[str, list[str]]:
    """Run -> its columns of the attacks every run of its row has, at whatever budgets it ran them (Worst of all
    pairs over these): a seed whose learned attacks ran at another budget than its row's others keeps them."""
    out = {}
    for group in row_runs(results, runs).values():
        common = set.intersection(*({family(c) for c in per_run[r]} for r in group)) - {NATURAL}
        out.update({run: sorted((c for c in per_run[run] if family(c) in common), key=column_rank) for run in group})
    return out


def beyond_cells(results: Results, per_run: dict[str, dict[str, Cell]]) -> dict[str, dict[str, float]]:
    """The complete runs with an attack beyond the paper's five (worst-of aside, which has its column in the
    main table): those attacks' means, the paper attacks' Worst, and Worst of all (paired, every attack)."""
    complete = paper_cells(results, per_run)
    attacks = every_attack(results, per_run, complete)
    out = {}
    for run, cells in complete.items():
        row = per_run[run]
        shown = [c for c in row if c not in (NATURAL, WORST_OF) and family(c) not in PAPER_ATTACKS]
        if shown:
            out[run] = {**{c: row[c].mean for c in shown}, WORST: cells[WORST],
                        WORST_OF_ALL: paired_worst(row, attacks[run])}
    return out


def search_cells(results: Results, per_run: dict[str, dict[str, Cell]]) -> dict[str, dict[str, float]]:
    """Where no run of a setting met a paper attack: the runs with their natural return and attacks beyond the
    paper's, those attacks' means and Worst of all (paired over the attacks every run of the row has)."""
    if any(family(c) in PAPER_ATTACKS for row in per_run.values() for c in row):
        return {}
    runs = [run for run, row in per_run.items() if NATURAL in row and len(row) > 1]
    attacks = every_attack(results, per_run, runs)
    return {run: {**{c: cell.mean for c, cell in per_run[run].items()},
                  WORST_OF_ALL: paired_worst(per_run[run], attacks[run])} for run in runs if attacks[run]}


def row_runs(results: Results, runs: Iterable[str]) -> dict[str, list[str]]:
    """Method row label -> its runs, rows in the paper's order."""
    out: dict[str, list[str]] = {}
    for run in sorted(runs, key=lambda h: (method_order(results.runs[h]["method"], results), h)):
        out.setdefault(results.runs[run]["method"], []).append(run)
    return out


def by_method(results: Results, per_run: dict[str, dict[str, float]]) -> Rows:
    """Runs' cells grouped into method rows (paper order), one value per run in each column."""
    rows: Rows = {}
    for method, runs in row_runs(results, per_run).items():
        row = rows.setdefault(method, {})
        for run in runs:
            for column, value in per_run[run].items():
                row.setdefault(column, []).append(value)
    return rows


def sac_references(results: Results, runs: Iterable[str]) -> dict[str, str]:
    """Method row -> the SAC row trained alike (the same values of the settings SAC's rows differ in: steps,
    norm_freeze, ...), for the rows that have one; a SAC row is its own reference."""
    rows = row_runs(results, runs)
    flats = {h: flat(results.runs[h]["config"]) for hs in rows.values() for h in hs}
    sac = {m: hs for m, hs in rows.items() if all(base_method(results.runs[h]) == "SAC" for h in hs)}
    keys = sorted({k for hs in sac.values() for h in hs for k in flats[h]
                   if any(flats[g].get(k) != flats[h][k] for gs in sac.values() for g in gs)})
    alike = {tuple(flats[hs[0]].get(k) for k in keys): m for m, hs in sac.items()}
    return {m: alike[key] for m, hs in rows.items() if (key := tuple(flats[hs[0]].get(k) for k in keys)) in alike}


def columns_of(rows: Rows) -> list[str]:
    present = {c for cells in rows.values() for c in cells}
    return sorted(present, key=column_rank)


def seeds_label(label: str, n: int) -> str:
    """A row label with its number of seeds: "SAC (3 seeds)", "SAC-TIRL-BDR (bin_width=0.1, 3 seeds)"."""
    seeds = f"{n} seed{'s' if n > 1 else ''}"
    return f"{label[:-1]}, {seeds})" if label.endswith(")") else f"{label} ({seeds})"
