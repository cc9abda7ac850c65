"""Reports from the results database: a summary, the paper's Tables 2-4 with rliable statistics, cost, plots.

Per environment and evaluation setting (threat, eps, episodes, PGD options): rows = methods (runs grouped by
their config without the seed), columns = Natural, the attacks, Average (natural and the paper's five, as the
paper), Worst (the lowest attacked mean, as the robust-RL literature reports) and Worst (paired): the arms of
one setting play the same episode seeds, so per episode the lowest return over every attack run on it,
averaged; it is never above Worst. A learned attack (RS, PA-AD) run below its full training budget is a column
of its own whose header names the budget. A cell is mean +- std (ddof=0) over seeds of each run's mean return;
the 95% CIs are rliable's stratified bootstrap over seeds (tirl.stats), and a cell is bold only where its CI
lies above every other row's. Attacks that exist only white-box (they score through the agent's own T: the
adaptive searches, worst-of) get a table of their own and never enter a gray-box table; gray-box cells of them
in a database are left out, and the report says how many. The summary gives one line per environment and
method at the paper's eps. Plots: return vs eps per attack for each swept hyperparameter (the paper's bW and
K ablation figures), and training curves from evals.jsonl.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from tirl.attacks import LEARNED_ATTACKS as LEARNED, PAPER_ATTACKS, attack_class
from tirl.errors import UsageError
from tirl.experiments.store import EVAL_KEY, Store, canonical
from tirl.paper import COLUMNS as PAPER_COLUMNS, PAPER, protocol
from tirl.plots import pyplot, save_figure
from tirl.presets import preset
from tirl.revisions import FIXES, superseding
from tirl.run import TrainConfig, method_name
from tirl.stats import improvement_probability, iqm_cis, mean_cis, separated
from tirl.table import (FULL_BUDGET, LABELS, ORDER, bold_cells, column_label, column_rank, digits_for, format_score,
                        markdown_table, row_rank, seed_score)

NATURAL = "natural"
WORST, WORST_PAIRED, WORST_OF, WORST_OF_ALL = "worst", "worst-paired", "worst-of", "worst-of-all"
PER_STATE_WORST = (WORST_OF, "worst-of-lookahead")  # the per-state worst-of attacks, by either judge
BOOKKEEPING = ("seed", "eval_every", "eval_episodes", "checkpoint_every")  # do not define a method
SWEPT = {"bdr": "bin_width", "vq": "codebook_size"}  # the paper's ablation hyperparameters
TRAIN_COST = "train_h"
REPORT_LABELS = {TRAIN_COST: "Train (h / 1e6 steps)", "steps": "Steps", "seeds": "Seeds",
                 "average-gray": "Average (gray-box)", "average-white": "Average (white-box)",
                 "worst-of-all-white": "Worst of all (white-box)", "worst-of-all-from": "Worst of all from",
                 "clears-sac": "CI above SAC's", "iqm:average": "Average: IQM [95% CI]",
                 "iqm:worst-paired": "Worst (paired): IQM [95% CI]", "poi:average": "Average: P(> SAC)",
                 "poi:worst-paired": "Worst (paired): P(> SAC)", "before": "Before the fix", "after": "After",
                 "revision": "Revision"}
DEFAULT_OPTIONS = {"seed": 12_345, "max_steps": None, "attack_options": {}}
PGD_WORDS = {"steps": "{} steps", "step_size": "step size {}", "restarts": "{} restarts"}
SCORE_TITLE = ("Results (mean ± std over seeds; bold: the column's best, where its 95% CI lies above every other "
               "row's)")
COLUMNS_NOTE = ("Average: Natural and the paper's five attacks (a learned attack at its full budget where every "
                "seed of the row has it). Worst: the lowest of the attacks' means. Worst (paired): per episode, the "
                "lowest return over the attacks (all arms play the same episode seeds), averaged; never above Worst. "
                "Both over the attack columns every seed of the row has; a cell only some seeds have names them.")
CI_NOTE = "95% CI of the mean over seeds (rliable's stratified bootstrap, 2000 resamples):"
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
Rows = dict[str, dict[str, list[float]]]  # method -> column -> one value per run
Cells = dict[str, dict[str, dict[str, float]]]  # method -> column -> named numbers ({"mean", "std"}, ...)


@dataclass(frozen=True)
class Setting:
    """What one table is about: environment, threat model, eps and the evaluation settings (no attack budget:
    that is a column's)."""

    env: str
    threat: str
    eps: float
    episodes: int
    options: str

    @property
    def heading(self) -> str:
        words = option_words(json.loads(self.options))
        return f"{self.env}, {self.threat}-box, eps = {self.eps:g}, {self.episodes} episodes{words}"

    @property
    def paper_protocol(self) -> bool:
        """Evaluated as the paper: its 10-step PGD, the default seed, whole episodes."""
        return json.loads(self.options) == DEFAULT_OPTIONS


def option_words(options: dict[str, Any]) -> str:
    """The evaluation settings that depart from the paper's, in words: "; PGD: 50 steps, 2 restarts, keep-best"."""
    words = []
    pgd = options.get("attack_options") or {}
    if pgd:
        words.append("PGD: " + ", ".join(pgd_word(k, v) for k, v in sorted(pgd.items())))
    if options.get("seed", DEFAULT_OPTIONS["seed"]) != DEFAULT_OPTIONS["seed"]:
        words.append(f"evaluation seed {options['seed']}")
    if options.get("max_steps") is not None:
        words.append(f"at most {options['max_steps']} steps per episode")
    words += [f"{k.replace('_', ' ')} {v}" for k, v in sorted(options.items()) if k not in DEFAULT_OPTIONS]
    return "; " + "; ".join(words) if words else ""


def pgd_word(key: str, value: Any) -> str:
    if isinstance(value, bool):
        return key.replace("_", "-") if value else "no " + key.replace("_", "-")
    return PGD_WORDS.get(key, key.replace("_", " ") + " {}").format(value)


@dataclass(frozen=True)
class Cell:
    """One evaluation of one run: its mean return, the per-episode returns (paired across a setting's arms), and
    whether a fix to its attack made since it ran changes it (tirl.revisions)."""

    mean: float
    returns: tuple[float, ...]
    superseded: bool = False


@dataclass
class Results:
    """The finished runs (hash -> row, config decoded, with a method label), their evaluation cells, and the
    gray-box cells of white-box-only attacks left out (kept to be named)."""

    runs: dict[str, dict[str, Any]]
    evaluations: list[dict[str, Any]]
    certificates: list[dict[str, Any]] = field(default_factory=list)
    excluded: list[dict[str, Any]] = field(default_factory=list)
    replaced: list[dict[str, Any]] = field(default_factory=list)  # superseded rows a rerun replaced


def load_results(store: Store, envs: Iterable[str] | None = None, seeds: Iterable[int] | None = None) -> Results:
    """Done runs (optionally of some environments and seeds only) and their evaluations; seeds lets a
    table average the same seeds as another (a seed-matched comparison)."""
    done = [r for r in store.runs() if r["status"] == "done"]
    require_present("of ", envs, {r["env"] for r in done}, str(store.path))
    done = [r for r in done if not envs or r["env"] in envs]
    require_present("with seed ", seeds, {r["seed"] for r in done},
                    f"{store.path}{' of ' + ', '.join(envs) if envs else ''}")
    runs = {r["hash"]: {**r, "config": json.loads(r["config"]), "test_defense": None}
            for r in done if not seeds or r["seed"] in seeds}
    evaluations = [denoised(e, runs) for e in store.evaluations() if e["run"] in runs]
    for h, (label, order) in method_labels(runs).items():
        runs[h]["method"], runs[h]["order"] = label, order
    certificates = [c for c in store.certificates() if c["status"] == "done" and c["run"] in runs]
    excluded = [e for e in evaluations if e["threat"] == "gray" and white_only(e["attack"])]
    kept = [e for e in evaluations if not (e["threat"] == "gray" and white_only(e["attack"]))]
    replaced = [denoised(e, runs) for e in store.superseded_evaluations() if e["run"] in runs]
    return Results(runs, kept, certificates, excluded, replaced)


@cache
def white_only(attack: str) -> bool:
    """Whether an attack has only a white-box form: not one of the paper's five, and its class does not declare
    a gray-box one (Attack.threats); an attack no longer registered counts as white-box only."""
    if attack in PAPER_ATTACKS or attack == NATURAL:
        return False
    try:
        return "gray" not in getattr(attack_class(attack), "threats", ("white",))
    except UsageError:
        return True


def require_present(what: str, wanted: Iterable | None, present: set, where: str) -> None:
    """UsageError naming the first wanted value (env, seed) with no finished run, and the values that have one."""
    for value in wanted or ():
        if value not in present:
            listed = ", ".join(map(str, sorted(present))) or "none"
            raise UsageError(f"no finished runs {what}{value} in {where}; present: {listed}")


def denoised(evaluation: dict[str, Any], runs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """A cell evaluated with a test-time denoiser belongs to the method "run + denoiser" (SAC-TIRL-AED):
    it is filed under a run key of its own, and its options lose the denoiser so it shares the table."""
    options = json.loads(evaluation["options"])
    defense = options.pop("defense", None)
    options.pop("denoiser", None)
    if defense is None:
        return evaluation
    key = f"{evaluation['run']}+{defense}"
    runs.setdefault(key, {**runs[evaluation["run"]], "hash": key, "test_defense": defense})
    return {**evaluation, "run": key, "options": canonical(options)}


def flat(config: dict[str, Any]) -> dict[str, Any]:
    """A config as one level (sac.* nested keys prefixed), without the keys that do not define a method;
    keys a run predates read as their defaults, so old and new runs of one method share a row."""
    config = TrainConfig.from_json(config).to_json()
    out = {k: v for k, v in config.items() if k not in BOOKKEEPING and k != "sac"}
    out.update({f"sac.{k}": tuple(v) if isinstance(v, list) else v for k, v in config["sac"].items()})
    return out


def base_method(run: dict[str, Any]) -> str:
    """The paper's row label of a run (with its test-time denoiser, if any): SAC, SAC-TIRL-VQ, SAC-SA, ..."""
    return method_name(TrainConfig.from_json(run["config"]), run["test_defense"])


def trained_as(run: dict[str, Any]) -> str:
    """The method a run was trained as, whatever test-time defense it is evaluated with: SAC for SAC-TIRL-AED."""
    return method_name(TrainConfig.from_json(run["config"]), None)


def method_labels(runs: dict[str, dict[str, Any]]) -> dict[str, tuple[str, tuple]]:
    """hash -> (the paper's row label plus the config values that tell apart the runs trained alike in an env,
    with or without a test-time defense (so SAC-TIRL-AED rows name the steps their SAC rows do); a sort key:
    paper row order, then those values numerically)."""
    groups: dict[tuple, dict[str, Any]] = {}
    for r in runs.values():
        f = flat(r["config"])
        groups.setdefault((r["env"], trained_as(r), tuple(sorted(f.items()))), f)
    labels = {}
    for h, r in runs.items():
        mine, base = flat(r["config"]), base_method(r)
        rivals = [f for (env, b, _), f in groups.items() if (env, b) == (r["env"], trained_as(r))]
        differ = [k for k in mine if any(f.get(k) != mine[k] for f in rivals) and not TrainConfig.is_default(k, mine[k])]
        label = base + (f" ({', '.join(f'{k}={mine[k]}' for k in differ)})" if differ else "")
        values = tuple((0, mine[k], "") if isinstance(mine[k], (int, float)) else (1, 0, str(mine[k])) for k in differ)
        labels[h] = (label, (row_rank(label), base, values))
    return labels


def method_order(label: str, results: Results) -> tuple:
    """The sort key of a method label (see method_labels)."""
    return next(r["order"] for r in results.runs.values() if r["method"] == label)


def column_key(attack: str, options: dict[str, Any]) -> str:
    """A table column: the attack, or "robust-sarsa@0.25" for a learned attack below its full training budget."""
    budget = options.get("budget", FULL_BUDGET)
    return f"{attack}@{budget:g}" if attack in LEARNED and budget != FULL_BUDGET else attack


def family(column: str) -> str:
    """The attack a column evaluates, whatever its budget."""
    return column.split("@")[0]


def run_cells(results: Results) -> dict[Setting, dict[str, dict[str, Cell]]]:
    """Per setting: run -> column -> cell, with the run's natural return under NATURAL; an attack whose training
    has no budget counts once, at the full budget where it was run at several (the same arm)."""
    cells: dict[tuple, Cell] = {}
    for e in sorted(results.evaluations, key=lambda e: json.loads(e["options"]).get("budget", FULL_BUDGET)):
        options = json.loads(e["options"])
        rest = canonical({k: v for k, v in options.items() if k != "budget"})
        key = (e["run"], column_key(e["attack"], options), e["threat"], e["eps"], e["episodes"], rest)
        run = results.runs[e["run"]]
        has_t = run["defense"] != "none" or run["test_defense"] is not None
        cells[key] = Cell(e["mean"], tuple(e["returns"]),
                          bool(superseding(e["attack"], e.get("revision"), e["threat"], has_t)))
    tables: dict[Setting, dict[str, dict[str, Cell]]] = {}
    for (run, column, threat, eps, episodes, options), cell in sorted(cells.items(), key=lambda kv: kv[0]):
        if column != NATURAL:
            setting = Setting(results.runs[run]["env"], threat, eps, episodes, options)
            tables.setdefault(setting, {}).setdefault(run, {})[column] = cell
    for setting, per_run in tables.items():
        for run, row in per_run.items():
            natural = cells.get((run, NATURAL, "none", 0.0, setting.episodes, setting.options))
            if natural is not None:
                row[NATURAL] = natural
    return {s: tables[s] for s in sorted(tables, key=lambda s: (s.env, s.threat, s.eps, s.episodes, s.options))}


def paired_worst(row: dict[str, Cell], columns: Iterable[str]) -> float:
    """Per episode the lowest return over the columns' attacks (the same episode seeds), averaged over episodes."""
    returns = np.array([row[c].returns for c in columns], dtype=float)
    return float(returns.min(axis=0).mean())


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
    """Run -> the attack columns every run of its row has (Worst of all pairs over these)."""
    out = {}
    for group in row_runs(results, runs).values():
        common = set.intersection(*(set(per_run[r]) for r in group)) - {NATURAL}
        out.update({run: sorted(common, key=column_rank) for run in group})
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


class Intervals:
    """The 95% CIs of the mean (and IQMs) of every multi-seed cell of a report, computed in one rliable call per
    seed count (one bootstrap over a matrix of all cells: fast, and the same cell gets the same CI in every table)."""

    def __init__(self, samples: Iterable[tuple[float, ...]]):
        unique = sorted({tuple(s) for s in samples if len(s) > 1})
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
    """(method, column) of each column's best mean whose CI lies above every other row's CI (a single seed's
    value counts as a point)."""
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
                if threat == "white":
                    worst_of = [c for c in PER_STATE_WORST if c in attacks[run]]
                    mine["worst-of-all-white"] = (min(full[c].mean for c in worst_of) if worst_of
                                                  else paired_worst(full, attacks[run]))
                    source = " or ".join(worst_of) if worst_of else f"paired, {len(attacks[run])} attacks"
                    worst_from.setdefault(method, set()).add(source)
                    if any(full[c].superseded for c in worst_of or attacks[run]):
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
        return "n/a (1 seed)"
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
                "worst-of attack where it was run (the lower of its two judges where both ran), else per episode the "
                "lowest return over every attack run (adaptive ones included), averaged. CI above SAC's: whether the 95% CI of the gray-box Average "
                "and of Worst of all lies wholly above the SAC row trained alike.")


VERDICT_TITLE = "Verdict at the paper's training budget"
VERDICT_NOTE = ("Per environment, each defense trained for the paper's steps against the SAC row trained alike: "
                "above SAC where its 95% CI (in brackets) lies wholly above SAC's, on the paper's protocol (gray-box "
                "Average) and on Worst of all (white-box); rows of one seed have no CI and cannot say.")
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
    """On one measure: every defense above its SAC row, each with its CI and SAC's, else none of how many, with
    the best of them; and how many rows have one seed (no CI)."""
    have = [m for m in defenses if column in summary.rows[m] and column in summary.rows[summary.references[m]]]
    said = {m: clears(summary.rows[m][column], summary.rows[summary.references[m]][column], intervals) for m in have}
    judged = [m for m in have if said[m] in ("yes", "no")]
    single = len(have) - len(judged)
    if not judged:
        return f"{single} defense{'s' if single != 1 else ''} of one seed, no CI" if single else "not run"

    def against(m: str) -> str:
        return f"{with_ci(summary, m, column, intervals, digits)} against " \
               f"{with_ci(summary, summary.references[m], column, intervals, digits)}"

    above = [m for m in judged if said[m] == "yes"]
    if above:
        text = "above SAC: " + "; ".join(against(m) for m in above)
    else:
        best = max(judged, key=lambda m: float(np.mean(summary.rows[m][column])))
        text = f"none of {len(judged)} above SAC (best: {against(best)})"
    return text + (f"; {single} more of one seed" if single else "")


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


def verdict_blocks(report: Report) -> list[Block]:
    """The verdict heading, its note and one line per environment (a Markdown list)."""
    lines = [verdict_line(summary, report.intervals) for summary in report.summary.values()]
    return [Heading(VERDICT_TITLE, 3), Heading(VERDICT_NOTE, 0), Heading("\n".join(lines), 0)] if lines else []


def summary_blocks(report: Report) -> list[Block]:
    verdict = verdict_blocks(report)
    blocks: list[Block] = [Heading(SUMMARY_TITLE, 2), *verdict]
    if report.results.excluded:
        blocks.append(Heading(excluded_note(report.results), 0))
    for env, summary in report.summary.items():
        budget = (f"; RS and PA-AD at {', '.join(f'{b:g}' for b in sorted(summary.budgets))} of their training "
                  f"budget where the full one was not run" if summary.budgets else "")
        title = f"{env}, eps = {summary.eps:g}, {summary.episodes} episodes{budget}"
        cells = summary_cells(summary, report.intervals)
        columns = [c for c in SUMMARY_COLUMNS if any(c in row for row in cells.values())]
        digits = cell_digits(cells)
        blocks += [Heading(title, 3), Table("summary", title, "", cells, columns, digits)]
    if report.summary:
        stale = any(s.superseded for s in report.summary.values())
        blocks[1 + len(verdict):1 + len(verdict)] = [Heading(SUMMARY_NOTE, 0)] + [Heading(superseded_note(), 0)] * stale
    return blocks


def excluded_note(results: Results) -> str:
    attacks = sorted({e["attack"] for e in results.excluded})
    return (f"Left out: {len(results.excluded)} gray-box cells of white-box-only attacks ({', '.join(attacks)}) in "
            "the database; they score through the agent's own T, so they have no gray-box form.")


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
    if any(len(cells[NATURAL]) > 1 for cells in rows.values()):  # a CI needs two seeds or more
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
    if any(len(cells[NATURAL]) > 1 for cells in rows.values()):
        blocks.append(Table("ci", setting.heading, CI_NOTE, ci_cells(rows, report.intervals), columns_of(rows),
                            digits))
    return blocks


def report_blocks(results: Results, paper: bool = False, summary_only: bool = False) -> list[Block]:
    """The report as headings and tables: the summary, then (unless summary_only) every setting's tables, the
    cost tables and the certificates."""
    report = Report.of(results)
    blocks = summary_blocks(report)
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


def plot_band(ax, points: dict[float, list[float]], label: str, marker: str | None = None,
              color: str | None = None) -> None:
    """Mean over seeds with a +- std band."""
    xs = sorted(points)
    ys = np.array([np.mean(points[x]) for x in xs])
    sd = np.array([np.std(points[x]) for x in xs])
    line, = ax.plot(xs, ys, marker=marker, label=label, color=color)
    ax.fill_between(xs, ys - sd, ys + sd, alpha=0.2, color=line.get_color())


Series = dict[tuple[str, str], dict[str, dict[str, dict[float, list[float]]]]]


def ablation_series(results: Results) -> Series:
    """(env, threat) -> attack -> method -> eps -> per-run returns, eps 0 the natural return; from the runs
    swept over eps under that attack (two or more eps), complete row or not (a sweep evaluates fewer
    attacks than the main table), so each point of a line averages the same seeds."""
    lines: dict[tuple[str, str, str, str], dict[float, float]] = {}
    for setting, per_run in run_cells(results).items():
        for run, cells in per_run.items():
            for attack in cells.keys() - {NATURAL}:
                line = lines.setdefault((setting.env, setting.threat, attack, run), {})
                line[setting.eps] = cells[attack].mean
                if NATURAL in cells:
                    line[0.0] = cells[NATURAL].mean
    series: Series = {}
    for (env, threat, attack, run), line in sorted(lines.items()):
        if len(line.keys() - {0.0}) >= 2:
            points = series.setdefault((env, threat), {}).setdefault(attack, {}).setdefault(
                results.runs[run]["method"], {})
            for eps, value in line.items():
                points.setdefault(eps, []).append(value)
    return series


def ablation_methods(methods: list[str], family: str, results: Results) -> list[str]:
    """The lines of one ablation figure: the methods swept over family (bW or K) and plain SAC, their reference
    (by its base label: "SAC (steps=20000)" where runs of another budget share the environment)."""
    return [m for m in methods if f"{family}=" in m or method_order(m, results)[1] == "SAC"]


def ablation_plots(results: Results, out: Path) -> list[Path]:
    """Return vs eps per attack, one line per bW (or K) value and SAC, per env and threat model."""
    series = ablation_series(results)
    plt, paths = pyplot(), []
    for (env, threat), attacks in sorted(series.items()):
        methods = sorted({m for lines in attacks.values() for m in lines}, key=lambda m: method_order(m, results))
        for family in SWEPT.values():
            shown = ablation_methods(methods, family, results)
            eps_count = max(len(set(attacks[a].get(m, {})) - {0.0}) for a in attacks for m in shown) if shown else 0
            if not any(f"{family}=" in m for m in shown) or eps_count < 2:
                continue
            names = sorted(attacks, key=column_rank)
            fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.2), squeeze=False)
            for ax, attack in zip(axes[0], names):
                for i, method in enumerate(shown):  # one colour per method in every panel
                    if method in attacks[attack]:
                        plot_band(ax, attacks[attack][method], method, marker="o", color=f"C{i % 10}")
                ax.set(title=f"{LABELS.get(attack, attack)} ({threat}-box)", xlabel="eps", ylabel="return")
            axes[0][0].legend(fontsize=7)
            fig.suptitle(f"{env}: return vs eps for each {family}")
            paths.append(save_figure(fig, out / f"ablation-{env}-{family}-{threat}.png"))
    return paths


def training_curves(results: Results) -> dict[str, dict[str, dict[int, list[float]]]]:
    """env -> method -> step -> eval returns over seeds, from each run's evals.jsonl."""
    curves: dict[str, dict[str, dict[int, list[float]]]] = {}
    for r in sorted(results.runs.values(), key=lambda r: r["hash"]):
        path = Path(r["run_dir"]) / "evals.jsonl"
        if r["test_defense"] is not None or not path.exists():  # a denoiser does not change the training
            continue
        points = curves.setdefault(r["env"], {}).setdefault(r["method"], {})
        for line in path.read_text().splitlines():
            if line.strip():
                record = json.loads(line)
                points.setdefault(int(record["step"]), []).append(float(record["mean"]))
    return curves


def curve_label(method: str, points: dict[int, list[float]]) -> str:
    """A training curve's legend entry with the seeds it averages: only runs whose directory (evals.jsonl) is
    at hand are drawn, which may be fewer than the tables' seeds."""
    return seeds_label(method, max(map(len, points.values())))


def training_plots(results: Results, out: Path) -> list[Path]:
    """Mean (+- std over seeds) deterministic evaluation return vs training steps, per env."""
    plt, paths = pyplot(), []
    for env, methods in sorted(training_curves(results).items()):
        fig, ax = plt.subplots(figsize=(5, 3.2))
        for method in sorted(methods, key=lambda m: method_order(m, results)):
            plot_band(ax, methods[method], curve_label(method, methods[method]))
        ax.set(xlabel="environment steps", ylabel="eval return", title=f"{env}: training curves")
        ax.legend(fontsize=7)
        paths.append(save_figure(fig, out / f"training-{env}.png"))
    return paths
