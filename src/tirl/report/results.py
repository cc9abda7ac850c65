"""The results database as the report reads it: the finished runs labelled by method, and per evaluation
setting each run's cells (mean return, the paired episodes' returns, whether a later attack fix supersedes it).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cache
from typing import Any, Iterable

import numpy as np

from tirl.attacks import LEARNED_ATTACKS as LEARNED, PAPER_ATTACKS, attack_class
from tirl.errors import UsageError
from tirl.experiments.store import Store, canonical
from tirl.revisions import superseding
from tirl.run import TrainConfig, method_name
from tirl.table import FULL_BUDGET, row_rank

NATURAL = "natural"
WORST, WORST_PAIRED, WORST_OF, WORST_OF_ALL = "worst", "worst-paired", "worst-of", "worst-of-all"
PER_STATE_WORST = (WORST_OF, "worst-of-lookahead", "worst-of-rollout")  # the per-state worst-of, by each judge
BOOKKEEPING = ("seed", "eval_every", "eval_episodes", "checkpoint_every")  # do not define a method
DEFAULT_OPTIONS = {"seed": 12_345, "max_steps": None, "attack_options": {}}
PGD_WORDS = {"steps": "{} steps", "step_size": "step size {}", "restarts": "{} restarts"}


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
    replaced = [denoised(e, runs) for e in store.superseded_evaluations()
                if e["run"] in runs and e["reason"] is None]  # a fix's before, not a retrained run's old agent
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
