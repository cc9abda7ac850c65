"""The report as blocks: everything the tables show computed once (Report), then per setting the score, CI,
statistics and beyond-paper tables, the cost and certificate tables, and the cells recomputed after a fix.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tirl.attacks import PAPER_ATTACKS
from tirl.experiments.store import EVAL_KEY
from tirl.paper import COLUMNS as PAPER_COLUMNS, PAPER, protocol
from tirl.report.results import Cell, NATURAL, Results, Setting, WORST, column_key, family, method_order, run_cells
from tirl.report.rows import (Cells, Rows, beyond_cells, by_method, columns_of, mark, paper_cells, sac_references,
                              search_cells, seeds_label, superseded_columns, superseded_note)
from tirl.report.summary import Summary, summaries, summary_blocks
from tirl.report.tables import (Block, Heading, Intervals, TRAIN_COST, Table, cell_digits, ci_cells, format_cell,
                                quoted_cells, score_cells, separated_best, stats_cells)
from tirl.stats import MIN_CI_SEEDS
from tirl.table import LABELS, ORDER, bold_cells, column_rank, digits_for

SCORE_TITLE = ("Results (mean ± std over seeds; bold: the column's best, where its 95% CI lies above every other "
               "row's)")
COLUMNS_NOTE = ("Average: Natural and the paper's five attacks (a learned attack at its full budget where every "
                "seed of the row has it). Worst: the lowest of the attacks' means. Worst (paired): per episode, the "
                "lowest return over the attacks (all arms play the same episode seeds), averaged; never above Worst. "
                "Both over the attack columns every seed of the row has; a cell only some seeds have names them.")
CI_NOTE = "95% CI of the mean over seeds (percentile bootstrap, 2000 resamples, the same draws for every cell):"
STATS_NOTE = ("IQM over seeds with its 95% CI, and the probability that a seed of the row beats a seed of its SAC "
              "row (rliable's probability of improvement; SAC: the SAC row trained alike):")
BEYOND_NOTE = ("Beyond the paper (white-box by nature: they score through the agent's own T). Worst: the paper's "
               "attacks, from above; Worst of all: per episode, the lowest return over every attack run, averaged:")
SEARCH_NOTE = ("None of the paper's attacks ran in this setting: the attacks that did, and Worst of all: per episode, "
               "the lowest return over them, averaged:")
CERTIFIED_TITLE = "Certified steps (exact BDR/VQ certificates along clean evaluation episodes)"
CERTIFIED_SMOOTHED_TITLE = ("Certified steps and returns (exact BDR/VQ certificates along clean evaluation episodes; "
                            "the certified return of the Gaussian-smoothed policy)")
UNGUARANTEED = "†"
SMOOTHED_NOTE = ("Certified return: a lower bound, holding with the confidence named, on the expected return of "
                 "the run's policy smoothed by N(0, sigma^2 I) noise on the standardized state, under any attack "
                 "of l_inf budget eps per step (Kumar et al. 2022, tirl.smoothing); Smoothed clean return: that "
                 "policy's mean return without attack, over the same episodes.")
UNGUARANTEED_NOTE = (f"{UNGUARANTEED}: no per-step reward floor is known for the environment "
                     "(tirl.smoothing.REWARD_FLOOR), so the bound takes the smallest observed return as the floor: "
                     "not a guarantee.")


@dataclass
class Report:
    """Everything the tables show, computed once: per setting the complete runs' cells and the beyond-paper
    cells, the summary lines, and the CIs of every multi-seed cell."""

    results: Results
    cells: dict[Setting, dict[str, dict[str, Cell]]]
    complete: dict[Setting, dict[str, dict[str, float]]]
    beyond: dict[Setting, dict[str, dict[str, float]]]
    searched: dict[Setting, dict[str, dict[str, float]]]
    summary: dict[str, "Summary"]
    intervals: Intervals

    @classmethod
    def of(cls, results: Results) -> "Report":
        cells = run_cells(results)
        complete = {s: c for s, per_run in cells.items() if (c := paper_cells(results, per_run))}
        beyond = {s: b for s, per_run in cells.items() if (b := beyond_cells(results, per_run))}
        searched = {s: c for s, per_run in cells.items() if (c := search_cells(results, per_run))}
        summary = summaries(results, cells, complete)
        tables = [by_method(results, t) for t in (*complete.values(), *beyond.values(), *searched.values())]
        tables += [s.rows for s in summary.values()]
        samples = [tuple(v) for rows in tables for row in rows.values() for v in row.values()]
        return cls(results, cells, complete, beyond, searched, summary, Intervals(samples))


def setting_blocks(report: Report, setting: Setting, paper: bool) -> list[Block]:
    """One setting: its score table, the paper's beside it, CIs, rliable statistics, and the beyond-paper table."""
    results, intervals, title = report.results, report.intervals, setting.heading
    base = by_method(results, report.complete[setting])
    label = {m: seeds_label(m, len(cells[NATURAL])) for m, cells in base.items()}
    rows = {label[m]: cells for m, cells in base.items()}
    columns = columns_of(rows)
    stale = superseded_columns(results, report.cells[setting])
    scores = mark(score_cells(rows), stale, label)
    digits = cell_digits(scores)
    blocks: list[Block] = [Heading(title, 3), Table("results", title, superseded_note() if stale else "", scores,
                                                     columns, digits, separated_best(rows, intervals))]
    families = {family(c) for c in columns}
    quotable = [c for c in ORDER if (c in PAPER_COLUMNS and c in families) or c in ("average", WORST)]
    scope = "" if set(PAPER_ATTACKS) <= families else "; its Average and Worst over all its attacks"
    for quoted in PAPER.get((setting.env, setting.threat, setting.eps), []) if paper and setting.paper_protocol else []:
        note = f"The paper, {quoted.name} ({protocol(setting.env)}; its numbers, not ours{scope}):"
        blocks.append(Table("paper", title, note, quoted_cells(quoted.rows), quotable, digits,
                            bold_cells(quoted.rows, quotable)))
    if any(len(cells[NATURAL]) >= MIN_CI_SEEDS for cells in rows.values()):
        references = {label[m]: label[s] for m, s in sac_references(results, report.complete[setting]).items()}
        stats = stats_cells(rows, references, intervals)
        blocks += [Table("ci", title, CI_NOTE, ci_cells(rows, intervals), columns, digits),
                   Table("statistics", title, STATS_NOTE, stats, columns_of(stats), digits)]
    if setting in report.beyond:
        beyond = by_method(results, report.beyond[setting])
        named = {m: seeds_label(m, len(cells[WORST])) for m, cells in beyond.items()}
        found = {named[m]: cells for m, cells in beyond.items()}
        blocks.append(Table("beyond", title, BEYOND_NOTE, mark(score_cells(found), stale, named), columns_of(found),
                            digits, separated_best(found, intervals)))
    return blocks


def search_blocks(report: Report, setting: Setting) -> list[Block]:
    """A setting where only attacks beyond the paper's ran: their table, with its CIs where rows have seeds."""
    rows = {seeds_label(m, len(cells[NATURAL])): cells
            for m, cells in by_method(report.results, report.searched[setting]).items()}
    scores = score_cells(rows)
    digits = cell_digits(scores)
    blocks: list[Block] = [Heading(setting.heading, 3), Table("search", setting.heading, SEARCH_NOTE, scores,
                                                               columns_of(rows), digits,
                                                               separated_best(rows, report.intervals))]
    if any(len(cells[NATURAL]) >= MIN_CI_SEEDS for cells in rows.values()):
        blocks.append(Table("ci", setting.heading, CI_NOTE, ci_cells(rows, report.intervals), columns_of(rows),
                            digits))
    return blocks


def report_blocks(results: Results, paper: bool = False, summary_only: bool = False) -> list[Block]:
    """The report as headings and tables: the summary, then (unless summary_only) every setting's tables, the
    cost tables and the certificates."""
    report = Report.of(results)
    blocks = summary_blocks(results, report.summary, report.intervals)
    if summary_only:
        return blocks
    blocks += [Heading(SCORE_TITLE, 2), Heading(COLUMNS_NOTE, 0)]
    for setting in sorted({*report.complete, *report.searched}, key=list(report.cells).index):
        blocks += setting_blocks(report, setting, paper) if setting in report.complete else search_blocks(report, setting)
    blocks.append(Heading("Computational cost (training hours per 1e6 steps; evaluation seconds per 50 episodes)", 2))
    for env, rows in cost_rows(results).items():
        blocks += [Heading(env, 3), Table("cost", env, "", score_cells(rows), columns_of_cost(rows), 2)]
    return blocks + certificate_blocks(results) + recomputed_blocks(results)


RECOMPUTED_TITLE = "Recomputed after a fix to the attack (before and after)"
RECOMPUTED_NOTE = ("Cells a grid rerun replaced because a later fix changed them (tirl.revisions): the mean return "
                   "as stored before, and as the fixed attack gives it on the same run and episodes.")


def recomputed_blocks(results: Results) -> list[Block]:
    """Per environment, every replaced cell's mean before and after (where the cell is still in the database)."""
    current = {tuple(e[k] for k in EVAL_KEY): e for e in results.evaluations}
    rows: dict[str, Cells] = {}
    for old in results.replaced:
        new = current.get(tuple(old[k] for k in EVAL_KEY))
        if new is None:
            continue
        run = results.runs[old["run"]]
        label = f"{run['method']}, {LABELS.get(old['attack'], old['attack'])} ({old['threat']}-box, eps {old['eps']:g}, " \
                f"{old['episodes']} episodes)"
        rows.setdefault(run["env"], {})[label] = {"before": {"mean": old["mean"], "std": math.nan},
                                                  "after": {"mean": new["mean"], "std": math.nan},
                                                  "revision": {"text": f"{old['revision'] or 0} to {new['revision']}"}}
    blocks: list[Block] = [Heading(RECOMPUTED_TITLE, 2), Heading(RECOMPUTED_NOTE, 0)] if rows else []
    for env, cells in sorted(rows.items()):
        digits = cell_digits(cells)
        blocks += [Heading(env, 3), Table("recomputed", env, "", dict(sorted(cells.items())),
                                          ["before", "after", "revision"], digits)]
    return blocks


def certificate_blocks(results: Results) -> list[Block]:
    """The certificates' heading and one table per env: certified-step fractions, then (where some run has one)
    each smoothed setting's certified return beside the smoothed policy's clean mean."""
    tables = certificate_tables(results)
    smoothed = any(t.smoothed for t in tables.values())
    blocks: list[Block] = [Heading(CERTIFIED_SMOOTHED_TITLE if smoothed else CERTIFIED_TITLE, 2)] if tables else []
    for env, t in tables.items():
        label = {m: seeds_label(m, max(map(len, cells.values()))) for m, cells in t.rows.items()}
        cells = returns_as_text(score_cells({label[m]: c for m, c in t.rows.items()}), t.smoothed,
                                {(label[m], c) for m, c in t.unguaranteed})
        note = " ".join(text for text, shown in ((SMOOTHED_NOTE, t.smoothed), (UNGUARANTEED_NOTE, t.unguaranteed))
                        if shown)
        blocks += [Heading(env, 3), Table("certificates", env, note, cells, t.columns, 3)]
    return blocks


def cost_rows(results: Results) -> dict[str, Rows]:
    """Per env: method -> training hours per 1e6 steps, and per attack evaluation seconds per 50 episodes (at the
    attack's own settings: a stronger PGD, say 50 steps, is another cost, left out rather than averaged in)."""
    per_run: dict[str, dict[str, dict[str, list[float]]]] = {}
    for h, r in sorted(results.runs.items()):
        if r["steps_per_s"]:
            per_run.setdefault(r["env"], {}).setdefault(h, {})[TRAIN_COST] = [1e6 / r["steps_per_s"] / 3600]
    for e in (e for e in results.evaluations if not json.loads(e["options"]).get("attack_options")):
        env = results.runs[e["run"]]["env"]
        column = column_key(e["attack"], json.loads(e["options"]))
        per_run.setdefault(env, {}).setdefault(e["run"], {}).setdefault(column, []).append(
            e["wall_s"] / e["episodes"] * 50)
    out: dict[str, Rows] = {}
    for env in sorted(per_run):
        rows: Rows = {}
        for run in sorted(per_run[env], key=lambda h: (method_order(results.runs[h]["method"], results), h)):
            row = rows.setdefault(results.runs[run]["method"], {})
            for column, values in per_run[env][run].items():
                row.setdefault(column, []).append(float(np.mean(values)))
        out[env] = rows
    return out


@dataclass
class Certificates:
    """One environment's certificate table: method rows, its columns (the exact ones, then the smoothed ones,
    each clean mean before its certified returns), the smoothed columns, and the (method, column) cells whose
    return floor is no guarantee."""

    rows: Rows
    columns: list[str]
    smoothed: list[str]
    unguaranteed: set[tuple[str, str]]


def certificate_tables(results: Results) -> dict[str, Certificates]:
    """Per env: method -> the fraction of clean steps certified at each eps and the median certified eps of a
    state (exact BDR/VQ certificates), and per (sigma, alpha, eps, episodes) the smoothed policy's certified
    return and clean mean (tirl.smoothing)."""
    per_env: dict[str, dict[str, dict[str, float]]] = {}
    smoothed: dict[str, list[str]] = {}
    unguaranteed: dict[str, set[tuple[str, str]]] = {}
    exact = [c for c in results.certificates if c.get("sigma") is None]
    for c in sorted(exact, key=lambda c: (c["eps"], c["episodes"])):
        cells = per_env.setdefault(results.runs[c["run"]]["env"], {}).setdefault(c["run"], {})
        cells[f"certified fraction (eps {c['eps']:g}, {c['episodes']} episodes)"] = c["certified"]
        cells["median certified eps"] = json.loads(c["radius"])["quantiles"]["0.5"]
    exact_columns = {env: columns_of(per_run) for env, per_run in per_env.items()}
    rest = [c for c in results.certificates if c.get("sigma") is not None]
    for c in sorted(rest, key=lambda c: (c["sigma"], c["alpha"], c["eps"], c["episodes"])):
        run = results.runs[c["run"]]
        cells = per_env.setdefault(run["env"], {}).setdefault(c["run"], {})
        clean, certified = f"Smoothed clean return (sigma {c['sigma']:g}, {c['episodes']} episodes)", certified_column(c)
        cells.update({clean: c["mean"], certified: c["certified_return"]})
        order = smoothed.setdefault(run["env"], [])
        order += [column for column in (clean, certified) if column not in order]
        if not c["floor_known"]:
            unguaranteed.setdefault(run["env"], set()).add((run["method"], certified))
    return {env: Certificates(by_method(results, per_run), exact_columns.get(env, []) + smoothed.get(env, []),
                              smoothed.get(env, []), unguaranteed.get(env, set()))
            for env, per_run in sorted(per_env.items())}


def certified_column(c: dict[str, Any]) -> str:
    """"Certified return (sigma 0.2, 95%, eps 0.3, 100 episodes)": the setting and confidence 1 - alpha."""
    return (f"Certified return (sigma {c['sigma']:g}, {100 * (1 - c['alpha']):g}%, eps {c['eps']:g}, "
            f"{c['episodes']} episodes)")


def returns_as_text(cells: Cells, columns: list[str], unguaranteed: set[tuple[str, str]]) -> Cells:
    """The cells of the return columns written with a return's digits (those of the score tables), marked
    UNGUARANTEED where a seed's return floor is only its smallest observed return."""
    digits = digits_for({m: {c: (v["mean"], v["std"]) for c, v in row.items() if c in columns}
                         for m, row in cells.items()})
    def text(m: str, c: str, v: dict[str, Any]) -> str:
        return format_cell(v, digits) + (f" {UNGUARANTEED}" if (m, c) in unguaranteed else "")

    return {m: {c: {**v, "text": text(m, c, v)} if c in columns else v for c, v in row.items()}
            for m, row in cells.items()}


def columns_of_cost(rows: Rows) -> list[str]:
    present = {c for cells in rows.values() for c in cells}
    return ([TRAIN_COST] if TRAIN_COST in present else []) + sorted(present - {TRAIN_COST}, key=column_rank)
