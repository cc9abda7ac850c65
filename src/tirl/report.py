"""Reports from the results database: the paper's Tables 2-4, bootstrap CIs, the cost table, and plots.

Per environment and evaluation setting (threat, eps, episodes, options): rows = methods (runs
grouped by their config without the seed), columns = Natural, the attacks, Average (natural and
attacks together, as the paper) and Worst (the lowest attacked return, as the robust-RL literature
reports). A cell is mean +- std (ddof=0) over seeds of each run's mean episode return; bold within
5% of the column's best (tirl.table). The 95% CIs are scipy's percentile bootstrap over seeds with
a fixed generator, so the output is deterministic. The adaptive attacks (tirl.attacks.search) get a
table of their own under each setting's, beside the paper attacks' Worst; the certificates stored by
grid certification jobs a table per environment. Plots: return vs eps per attack for each swept
hyperparameter (the paper's bW and K ablation figures), and training curves from evals.jsonl.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from tirl.attacks import ADAPTIVE_ATTACKS, PAPER_ATTACKS
from tirl.errors import UsageError
from tirl.experiments.store import Store, canonical
from tirl.paper import PAPER, protocol
from tirl.plots import pyplot, save_figure
from tirl.run import TrainConfig, method_name
from tirl.table import (LABELS, ORDER, Score, bold_cells, digits_for, format_score, markdown_table, row_rank,
                        seed_score)

NATURAL = "natural"
BOOKKEEPING = ("seed", "eval_every", "eval_episodes", "checkpoint_every")  # do not define a method
SWEPT = {"bdr": "bin_width", "vq": "codebook_size"}  # the paper's ablation hyperparameters
BOOTSTRAP_SEED = 0
BOOTSTRAP_RESAMPLES = 2000
TRAIN_COST = "train_h"
COST_LABELS = {TRAIN_COST: "Train (h / 1e6 steps)"}
ADAPTIVE_NOTE = ("Adaptive attacks (gradient-free searches through the agent's own T; Worst: the lowest return "
                 "under the paper's five attacks above):")
DEFAULT_OPTIONS = {"seed": 12_345, "max_steps": None, "attack_options": {}}  # not in headings; budget always is
Rows = dict[str, dict[str, list[float]]]  # method -> column -> one value per run


@dataclass(frozen=True)
class Setting:
    """What one table is about: environment, threat model, eps and the evaluation settings."""

    env: str
    threat: str
    eps: float
    episodes: int
    options: str

    @property
    def heading(self) -> str:
        extra = {k: v for k, v in json.loads(self.options).items() if DEFAULT_OPTIONS.get(k) != v}
        tag = "; " + ", ".join(f"{k}={v}" for k, v in sorted(extra.items())) if extra else ""
        return f"{self.env}, {self.threat}-box, eps = {self.eps:g}, {self.episodes} episodes{tag}"


@dataclass
class Results:
    """The finished runs (hash -> row, config decoded, with a method label) and their evaluation cells."""

    runs: dict[str, dict[str, Any]]
    evaluations: list[dict[str, Any]]
    certificates: list[dict[str, Any]] = field(default_factory=list)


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
    return Results(runs, evaluations, certificates)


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


def run_cells(results: Results) -> dict[Setting, dict[str, dict[str, float]]]:
    """Per setting: run -> attack -> mean return, with the run's natural return under NATURAL."""
    means = {(e["run"], e["attack"], e["threat"], e["eps"], e["episodes"], e["options"]): e["mean"]
             for e in results.evaluations}
    tables: dict[Setting, dict[str, dict[str, float]]] = {}
    for (run, attack, threat, eps, episodes, options), mean in sorted(means.items()):
        if attack != NATURAL:
            setting = Setting(results.runs[run]["env"], threat, eps, episodes, options)
            tables.setdefault(setting, {}).setdefault(run, {})[attack] = mean
    for setting, per_run in tables.items():
        for run, cells in per_run.items():
            natural = means.get((run, NATURAL, "none", 0.0, setting.episodes, setting.options))
            if natural is not None:
                cells[NATURAL] = natural
    return {s: tables[s] for s in sorted(tables, key=lambda s: (s.env, s.threat, s.eps, s.episodes, s.options))}


def by_method(results: Results, per_run: dict[str, dict[str, float]]) -> Rows:
    """Runs' cells grouped into method rows (paper order), one value per run in each column."""
    rows: Rows = {}
    for run in sorted(per_run, key=lambda h: (method_order(results.runs[h]["method"], results), h)):
        row = rows.setdefault(results.runs[run]["method"], {})
        for column, value in per_run[run].items():
            row.setdefault(column, []).append(value)
    return rows


def paper_cells(per_run: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """The runs of one setting that are complete: with their natural return and every paper attack any
    run has there (a grid stopped half-way shows its finished runs); plus their Average and Worst."""
    attacks = sorted({a for cells in per_run.values() for a in cells if a in PAPER_ATTACKS}, key=column_rank)
    complete = {}
    for run, cells in per_run.items():
        if NATURAL in cells and attacks and all(a in cells for a in attacks):
            attacked = [cells[a] for a in attacks]
            complete[run] = {NATURAL: cells[NATURAL], **{a: cells[a] for a in attacks},
                             "average": float(np.mean([cells[NATURAL], *attacked])), "worst": min(attacked)}
    return complete


def score_rows(results: Results) -> dict[Setting, Rows]:
    """Per setting: method -> column -> per-run mean returns (natural, the paper's attacks, average, worst)."""
    tables = {setting: paper_cells(per_run) for setting, per_run in run_cells(results).items()}
    return {setting: by_method(results, runs) for setting, runs in tables.items() if runs}


def adaptive_rows(results: Results) -> dict[Setting, Rows]:
    """Per setting: the complete runs with an adaptive attack, next to the paper attacks' Worst on them,
    and "Worst of all" attacks: a gap between the two is what the gradient and learned attacks missed."""
    out: dict[Setting, Rows] = {}
    for setting, per_run in run_cells(results).items():
        rows = {}
        for run, cells in paper_cells(per_run).items():
            adaptive = {a: v for a, v in per_run[run].items() if a in ADAPTIVE_ATTACKS}
            if adaptive:
                rows[run] = {"worst": cells["worst"], **adaptive, "worst-of-all": min(cells["worst"], *adaptive.values())}
        if rows:
            out[setting] = by_method(results, rows)
    return out


def column_rank(column: str) -> tuple[int, str]:
    return (ORDER.index(column) if column in ORDER else len(ORDER), column)


def columns_of(rows: Rows) -> list[str]:
    present = {c for cells in rows.values() for c in cells}
    return sorted(present, key=column_rank)


def mean_std(rows: Rows) -> dict[str, dict[str, Score]]:
    """Mean and std over seeds per cell (`seed_score`: no std for a single seed)."""
    return {m: {c: seed_score(v) for c, v in cells.items()} for m, cells in rows.items()}


def bootstrap_ci(values: list[float]) -> Score | None:
    """95% percentile-bootstrap CI of the mean over seeds (None for fewer than 2 seeds)."""
    from scipy.stats import bootstrap

    if len(values) < 2:
        return None
    if len(set(values)) == 1:
        return values[0], values[0]
    res = bootstrap((np.asarray(values),), np.mean, n_resamples=BOOTSTRAP_RESAMPLES, method="percentile",
                    rng=np.random.default_rng(BOOTSTRAP_SEED))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def ci_rows(rows: Rows) -> dict[str, dict[str, Score]]:
    out: dict[str, dict[str, Score]] = {}
    for method, cells in rows.items():
        out[method] = {c: ci for c, v in cells.items() if (ci := bootstrap_ci(v)) is not None}
    return out


def format_ci(score: Score, digits: int) -> str:
    return f"[{score[0]:.{digits}f}, {score[1]:.{digits}f}]"


def cost_rows(results: Results) -> dict[str, Rows]:
    """Per env: method -> training hours per 1e6 steps, and per attack evaluation seconds per 50 episodes (at the
    attack's own settings: a stronger PGD, say 50 steps, is another cost, left out rather than averaged in)."""
    per_run: dict[str, dict[str, dict[str, list[float]]]] = {}
    for h, r in sorted(results.runs.items()):
        if r["steps_per_s"]:
            per_run.setdefault(r["env"], {}).setdefault(h, {})[TRAIN_COST] = [1e6 / r["steps_per_s"] / 3600]
    for e in (e for e in results.evaluations if not json.loads(e["options"]).get("attack_options")):
        env = results.runs[e["run"]]["env"]
        per_run.setdefault(env, {}).setdefault(e["run"], {}).setdefault(e["attack"], []).append(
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


def certificate_rows(results: Results) -> dict[str, Rows]:
    """Per env: method -> the fraction of clean steps certified at each eps, and the median certified eps of a state."""
    per_env: dict[str, dict[str, dict[str, float]]] = {}
    for c in sorted(results.certificates, key=lambda c: (c["eps"], c["episodes"])):
        cells = per_env.setdefault(results.runs[c["run"]]["env"], {}).setdefault(c["run"], {})
        cells[f"certified fraction (eps {c['eps']:g}, {c['episodes']} episodes)"] = c["certified"]
        cells["median certified eps"] = json.loads(c["radius"])["quantiles"]["0.5"]
    return {env: by_method(results, per_run) for env, per_run in sorted(per_env.items())}


def latex_escape(text: str) -> str:
    for plain, tex in (("\\", r"\textbackslash{}"), ("_", r"\_"), ("&", r"\&"), ("%", r"\%"), ("±", r"$\pm$")):
        text = text.replace(plain, tex)
    return text


def latex_table(rows: dict[str, dict[str, Score]], columns: list[str], digits: int, fmt=format_score,
                highlight: bool = True) -> str:
    """The same table as tirl.table.markdown_table, as a LaTeX tabular (booktabs)."""
    bold = bold_cells(rows, columns) if highlight else set()
    header = " & ".join(["Method", *(latex_escape(LABELS.get(c, COST_LABELS.get(c, c))) for c in columns)])
    lines = [r"\begin{tabular}{l" + "r" * len(columns) + "}", r"\toprule", header + r" \\", r"\midrule"]
    for method, cells in rows.items():
        text = [fmt(cells[c], digits).replace("±", r"$\pm$") if c in cells else "--" for c in columns]
        text = [rf"\textbf{{{t}}}" if (method, c) in bold else t for t, c in zip(text, columns)]
        lines.append(" & ".join([latex_escape(method), *text]) + r" \\")
    return "\n".join([*lines, r"\bottomrule", r"\end{tabular}"])


def table(rows: dict[str, dict[str, Score]], columns: list[str], fmt_name: str, digits: int,
          fmt=format_score, highlight: bool = True) -> str:
    if fmt_name == "latex":
        return latex_table(rows, columns, digits, fmt, highlight)
    labelled = {m: {COST_LABELS.get(c, c): s for c, s in cells.items()} for m, cells in rows.items()}
    return markdown_table(labelled, [COST_LABELS.get(c, c) for c in columns], digits, fmt, highlight)


def heading(text: str, level: int, fmt_name: str) -> str:
    if fmt_name == "latex":
        return ("\\section*{" if level == 2 else "\\subsection*{") + latex_escape(text) + "}"
    return "#" * level + " " + text


def with_seeds(label: str, n: int) -> str:
    """A row label with its number of seeds: "SAC (3 seeds)", "SAC-TIRL-BDR (bin_width=0.1, 3 seeds)"."""
    seeds = f"{n} seed{'s' if n > 1 else ''}"
    return f"{label[:-1]}, {seeds})" if label.endswith(")") else f"{label} ({seeds})"


def render(results: Results, fmt_name: str = "md", paper: bool = False) -> str:
    """The whole report as Markdown or LaTeX text; with paper, the paper's table under each of ours."""
    parts = [heading("Results (mean ± std over seeds; bold: within 5% of the column's best)", 2, fmt_name)]
    adaptive = adaptive_rows(results)
    for setting, rows in score_rows(results).items():
        rows = {with_seeds(m, len(cells[NATURAL])): cells for m, cells in rows.items()}
        columns = columns_of(rows)
        scores = mean_std(rows)
        digits = digits_for(scores)
        parts.append(heading(setting.heading, 3, fmt_name))
        parts.append(table(scores, columns, fmt_name, digits))
        quotable = paper and not json.loads(setting.options)["attack_options"]  # the paper's PGD settings only
        scope = "" if set(PAPER_ATTACKS) <= set(columns) else "; its Average and Worst over all its attacks"
        for quoted in PAPER.get((setting.env, setting.threat, setting.eps), []) if quotable else []:
            parts.append(f"The paper, {quoted.name} ({protocol(setting.env)}; its numbers, not ours{scope}):")
            parts.append(table(quoted.rows, [c for c in columns if c in ORDER], fmt_name, digits))
        if any(len(cells[NATURAL]) > 1 for cells in rows.values()):  # a CI needs two seeds or more
            parts.append("95% bootstrap CI of the mean over seeds:" if fmt_name == "md"
                         else r"\par 95\% bootstrap CI of the mean over seeds:\par")
            parts.append(table(ci_rows(rows), columns, fmt_name, digits, format_ci, highlight=False))
        if setting in adaptive:
            parts.append(ADAPTIVE_NOTE if fmt_name == "md" else rf"\par {latex_escape(ADAPTIVE_NOTE)}\par")
            found = {with_seeds(m, len(cells["worst"])): cells for m, cells in adaptive[setting].items()}
            parts.append(table(mean_std(found), columns_of(found), fmt_name, digits))
    parts.append(heading("Computational cost (training hours per 1e6 steps; evaluation seconds per 50 episodes)",
                         2, fmt_name))
    for env, rows in cost_rows(results).items():
        parts.append(heading(env, 3, fmt_name))
        parts.append(table(mean_std(rows), columns_of_cost(rows), fmt_name, 2, highlight=False))
    certificates = certificate_rows(results)
    if certificates:
        parts.append(heading("Certified steps (exact BDR/VQ certificates along clean evaluation episodes)", 2,
                             fmt_name))
    for env, rows in certificates.items():
        parts.append(heading(env, 3, fmt_name))
        labelled = {with_seeds(m, len(next(iter(cells.values())))): cells for m, cells in rows.items()}
        parts.append(table(mean_std(labelled), columns_of(labelled), fmt_name, 3, highlight=False))
    return "\n\n".join(parts) + "\n"


def columns_of_cost(rows: Rows) -> list[str]:
    present = {c for cells in rows.values() for c in cells}
    return ([TRAIN_COST] if TRAIN_COST in present else []) + sorted(present - {TRAIN_COST}, key=column_rank)


def write_report(results: Results, text: str, fmt_name: str, out: Path) -> list[Path]:
    """report.md or report.tex, and the PNG plots, in out."""
    from tirl.checkpoint import atomic_write

    out.mkdir(parents=True, exist_ok=True)
    path = out / ("report.tex" if fmt_name == "latex" else "report.md")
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
                line[setting.eps] = cells[attack]
                if NATURAL in cells:
                    line[0.0] = cells[NATURAL]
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
    return with_seeds(method, max(map(len, points.values())))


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
