"""The summary: one line per environment and method at the paper's eps, and the generated verdict: which
defenses lie above the SAC row trained alike at the paper's training budget, by their CIs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tirl.errors import UsageError
from tirl.presets import preset
from tirl.report.results import Cell, NATURAL, PER_STATE_WORST, Results, Setting, paired_worst
from tirl.report.rows import (Cells, Rows, SUPERSEDED, by_method, every_attack, mark, row_runs, sac_references,
                              superseded_note)
from tirl.report.tables import Block, Heading, Intervals, Table, cell_digits
from tirl.stats import MIN_CI_SEEDS, separated
from tirl.table import digits_for, seed_score


@dataclass
class Summary:
    """One environment's summary at the paper's eps: per method its clean return, paper-protocol Averages,
    worst of all (white-box), and what that worst comes from; rows by method label, per-run values."""

    env: str
    eps: float
    episodes: int
    rows: Rows
    steps: dict[str, int]
    worst_from: dict[str, str]
    references: dict[str, str]
    budgets: set[float]
    superseded: dict[str, set[str]]


def summary_setting(env: str, threat: str, complete: dict[Setting, Any]) -> Setting | None:
    """The paper-protocol setting of env under threat at its preset eps, with the most episodes (None if not run)."""
    try:
        eps = preset(env).attack_eps
    except UsageError:
        return None
    found = [s for s in complete if (s.env, s.threat, s.eps) == (env, threat, eps) and s.paper_protocol]
    return max(found, key=lambda s: s.episodes, default=None)


def summaries(results: Results, cells: dict[Setting, dict[str, dict[str, Cell]]],
              complete: dict[Setting, dict[str, dict[str, float]]]) -> dict[str, Summary]:
    """Per environment with a paper-protocol table at its preset eps: the summary lines."""
    out = {}
    for env in sorted({s.env for s in complete}):
        gray, white = summary_setting(env, "gray", complete), summary_setting(env, "white", complete)
        if gray is None and white is None:
            continue
        per_run: dict[str, dict[str, float]] = {}
        worst_from: dict[str, set[str]] = {}
        stale: dict[str, set[str]] = {}
        for threat, setting in (("gray", gray), ("white", white)):
            attacks = every_attack(results, cells[setting], complete[setting]) if setting else {}
            for run, row in complete.get(setting, {}).items():
                mine, full, method = per_run.setdefault(run, {}), cells[setting][run], results.runs[run]["method"]
                mine.setdefault(NATURAL, row[NATURAL])
                mine[f"average-{threat}"] = row["average"]
                if any(full[c].superseded for c in row if c in full):
                    stale.setdefault(method, set()).add(f"average-{threat}")
                if threat == "white":  # per episode the lowest return over every attack, the per-state worst-of too
                    mine["worst-of-all-white"] = paired_worst(full, attacks[run])
                    per_state = [c for c in PER_STATE_WORST if c in attacks[run]]
                    with_them = f" ({', '.join(per_state)} among them)" if per_state else ""
                    worst_from.setdefault(method, set()).add(f"paired, {len(attacks[run])} attacks{with_them}")
                    if any(full[c].superseded for c in attacks[run]):
                        stale.setdefault(method, set()).add("worst-of-all-white")
        rows = by_method(results, per_run)
        runs = row_runs(results, per_run)
        budgets = {float(c.split("@")[1]) for s in (gray, white) if s for row in cells[s].values() for c in row
                   if "@" in c}
        out[env] = Summary(env, (gray or white).eps, max(s.episodes for s in (gray, white) if s), rows,
                           {m: results.runs[hs[0]]["config"]["steps"] for m, hs in runs.items()},
                           {m: " / ".join(sorted(v)) for m, v in worst_from.items()},
                           sac_references(results, per_run), budgets, stale)
    return out


def clears(values: list[float] | None, reference: list[float] | None, intervals: Intervals) -> str:
    """Whether a row's CI lies above its SAC row's: yes, no, or why it cannot say."""
    if values is None or reference is None:
        return "–"
    ours, theirs = intervals.of(values), intervals.of(reference)
    if ours is None or theirs is None:
        fewest = min(len(values), len(reference))
        return f"n/a ({fewest} seed{'s' if fewest > 1 else ''})"
    return "yes" if separated(ours, theirs) else "no"


def summary_cells(summary: Summary, intervals: Intervals) -> Cells:
    """The summary lines as table cells: numbers as mean ± std, words for the rest."""
    out: Cells = {}
    for method, cells in summary.rows.items():
        n = max(len(v) for v in cells.values())
        row = {"seeds": {"text": str(n)}, "steps": {"text": f"{summary.steps[method]:.0e}".replace("e+0", "e")}}
        row.update({c: dict(zip(("mean", "std"), seed_score(v))) for c, v in cells.items()})
        if method in summary.worst_from:
            row["worst-of-all-from"] = {"text": summary.worst_from[method]}
        sac = summary.references.get(method)
        if sac is not None and sac != method:
            verdicts = {what: clears(cells.get(c), summary.rows[sac].get(c), intervals)
                        for what, c in (("average", "average-gray"), ("worst", "worst-of-all-white"))}
            alike = len(set(verdicts.values())) == 1 and "n/a" in verdicts["average"]
            text = verdicts["average"] if alike else ", ".join(f"{k}: {v}" for k, v in verdicts.items())
            row["clears-sac"] = {"text": text}
        out[method] = row
    return mark(out, summary.superseded)


SUMMARY_COLUMNS = ["seeds", "steps", NATURAL, "average-gray", "average-white", "worst-of-all-white",
                   "worst-of-all-from", "clears-sac"]
SUMMARY_TITLE = "Summary (at each environment's paper eps, the paper's PGD settings; mean ± std over seeds)"
SUMMARY_NOTE = ("Average: Natural and the paper's five attacks, as the paper. Worst of all: white-box, the per-state "
                "worst-of attack where it was run (the lowest of its judges where several ran), else per episode the "
                "lowest return over every attack run (adaptive ones included), averaged. CI above SAC's: whether the 95% CI of the gray-box Average "
                "and of Worst of all lies wholly above the SAC row trained alike.")
VERDICT_TITLE = "Verdict at the paper's training budget"
VERDICT_NOTE = ("Per environment, each defense trained for the paper's steps against the SAC row trained alike: "
                "above SAC where its 95% CI (in brackets) lies wholly above SAC's, on the paper's protocol (gray-box "
                f"Average) and on Worst of all (white-box); rows of fewer than {MIN_CI_SEEDS} seeds (theirs or SAC's) "
                "have no CI and cannot say (over two or three seeds the CI is their range: two seeds a side lie apart "
                "by chance 1 time in 6, three 1 in 20).")
MEASURES = (("the paper's protocol", "average-gray"), ("Worst of all", "worst-of-all-white"))


def with_ci(summary: Summary, method: str, column: str, intervals: Intervals, digits: int) -> str:
    """A row's label (less the paper's steps, which every verdict row has) and mean with its 95% CI."""
    values = summary.rows[method][column]
    budget = f"steps={preset(summary.env).train_steps}"
    label = method.replace(f", {budget}", "").replace(f" ({budget})", "").replace(f"({budget}, ", "(")
    low, high = intervals.of(values)
    stale = SUPERSEDED if column in summary.superseded.get(method, ()) else ""
    return f"{label} {float(np.mean(values)):.{digits}f}{stale} [{low:.{digits}f}, {high:.{digits}f}]"


def verdict_clause(summary: Summary, defenses: list[str], column: str, intervals: Intervals, digits: int) -> str:
    """On one measure: the defenses above their SAC rows, of how many judged (each with its CI and SAC's), else
    none of how many, with the best of them; and how many rows have too few seeds for a CI."""
    have = [m for m in defenses if column in summary.rows[m] and column in summary.rows[summary.references[m]]]
    said = {m: clears(summary.rows[m][column], summary.rows[summary.references[m]][column], intervals) for m in have}
    judged = [m for m in have if said[m] in ("yes", "no")]
    few, fewer = len(have) - len(judged), f"fewer than {MIN_CI_SEEDS} seeds"
    if not judged:
        return f"{few} defense{'s' if few != 1 else ''} of {fewer}, no CI" if few else "not run"

    def against(m: str) -> str:
        return f"{with_ci(summary, m, column, intervals, digits)} against " \
               f"{with_ci(summary, summary.references[m], column, intervals, digits)}"

    above = [m for m in judged if said[m] == "yes"]
    if above:
        text = f"above SAC, {len(above)} of {len(judged)}: " + "; ".join(against(m) for m in above)
    else:
        best = max(judged, key=lambda m: float(np.mean(summary.rows[m][column])))
        text = f"none of {len(judged)} above SAC (best: {against(best)})"
    return text + (f"; {few} more of {fewer}" if few else "")


def verdict_line(summary: Summary, intervals: Intervals) -> str:
    """One environment's verdict: at the paper's training steps, which defenses beat SAC by each measure."""
    budget, whose = preset(summary.env).train_steps, "the paper's" if preset(summary.env).in_paper else "its preset's"
    steps = f"{budget:.0e}".replace("e+0", "e")
    defenses = [m for m in summary.rows if summary.steps[m] == budget and summary.references.get(m) not in (None, m)]
    if not defenses:
        longest = f"{max(summary.steps.values()):.0e}".replace("e+0", "e")
        return f"- **{summary.env}**: no defense at {whose} {steps} steps with a SAC row beside it yet " \
               f"(the longest rows here: {longest} steps)."
    digits = digits_for({m: {c: (float(np.mean(v)), 0.0) for c, v in row.items()} for m, row in summary.rows.items()})
    clauses = [f"by {name}, {verdict_clause(summary, defenses, column, intervals, digits)}" for name, column in MEASURES]
    return f"- **{summary.env}** at {whose} {steps} steps: " + "; ".join(clauses) + "."


def verdict_blocks(summaries: dict[str, Summary], intervals: Intervals) -> list[Block]:
    """The verdict heading, its note and one line per environment (a Markdown list)."""
    lines = [verdict_line(summary, intervals) for summary in summaries.values()]
    return [Heading(VERDICT_TITLE, 3), Heading(VERDICT_NOTE, 0), Heading("\n".join(lines), 0)] if lines else []


def summary_blocks(results: Results, summaries: dict[str, Summary], intervals: Intervals) -> list[Block]:
    """The summary section: the verdict, then per environment its summary table."""
    verdict = verdict_blocks(summaries, intervals)
    blocks: list[Block] = [Heading(SUMMARY_TITLE, 2), *verdict]
    if results.excluded:
        blocks.append(Heading(excluded_note(results), 0))
    for env, summary in summaries.items():
        budget = (f"; RS and PA-AD at {', '.join(f'{b:g}' for b in sorted(summary.budgets))} of their training "
                  f"budget where the full one was not run" if summary.budgets else "")
        title = f"{env}, eps = {summary.eps:g}, {summary.episodes} episodes{budget}"
        cells = summary_cells(summary, intervals)
        columns = [c for c in SUMMARY_COLUMNS if any(c in row for row in cells.values())]
        digits = cell_digits(cells)
        blocks += [Heading(title, 3), Table("summary", title, "", cells, columns, digits)]
    if summaries:
        stale = any(s.superseded for s in summaries.values())
        blocks[1 + len(verdict):1 + len(verdict)] = [Heading(SUMMARY_NOTE, 0)] + [Heading(superseded_note(), 0)] * stale
    return blocks


def excluded_note(results: Results) -> str:
    attacks = sorted({e["attack"] for e in results.excluded})
    return (f"Left out: {len(results.excluded)} gray-box cells of white-box-only attacks ({', '.join(attacks)}) in "
            "the database; they score through the agent's own T, so they have no gray-box form.")
