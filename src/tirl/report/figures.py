"""The report's plots: return vs eps per attack for each swept hyperparameter (the paper's bW and K ablation
figures), and training curves from the runs' curves in the database.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tirl.plots import pyplot, save_figure
from tirl.report.results import NATURAL, Results, method_order, run_cells
from tirl.report.rows import seeds_label
from tirl.table import LABELS, column_rank

SWEPT = {"bdr": "bin_width", "vq": "codebook_size"}  # the paper's ablation hyperparameters


def plot_band(ax, points: dict[float, list[float]], label: str, marker: str | None = None,
              color: str | None = None) -> None:
    """Mean over seeds with a +- std band (at a single x, which has no band: a point with a +- std bar)."""
    xs = sorted(points)
    ys = np.array([np.mean(points[x]) for x in xs])
    sd = np.array([np.std(points[x]) for x in xs])
    if len(xs) == 1:
        ax.errorbar(xs, ys, yerr=sd, fmt=marker or "o", capsize=3, label=label, color=color)
        return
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
    """env -> method -> step -> eval returns over seeds, from the curves the database holds."""
    curves: dict[str, dict[str, dict[int, list[float]]]] = {}
    for r in sorted(results.runs.values(), key=lambda r: r["hash"]):
        curve = json.loads(r["curve"] or "[]") if r["test_defense"] is None else []  # a denoiser: the same training
        if curve:  # none stored, or a run too short for an evaluation
            points = curves.setdefault(r["env"], {}).setdefault(r["method"], {})
            for step, mean in curve:
                points.setdefault(int(step), []).append(float(mean))
    return curves


def curve_label(method: str, points: dict[int, list[float]]) -> str:
    """A training curve's legend entry with the seeds it averages: only runs whose curve the database holds are
    drawn (not those finished before it kept curves, with their directories gone), maybe fewer than the tables'."""
    return seeds_label(method, max(map(len, points.values())))


def training_plots(results: Results, out: Path) -> list[Path]:
    """Mean (+- std over seeds) deterministic evaluation return vs training steps, per env; the legend below the
    axes (method labels are long), and the steps on a log scale where budgets differ tenfold or more."""
    plt, paths = pyplot(), []
    for env, methods in sorted(training_curves(results).items()):
        fig, ax = plt.subplots(figsize=(7, 3.2 + 0.16 * len(methods)))
        for method in sorted(methods, key=lambda m: method_order(m, results)):
            plot_band(ax, methods[method], curve_label(method, methods[method]))
        ends = [max(points) for points in methods.values()]
        if max(ends) >= 10 * min(ends):
            ax.set_xscale("log")
        ax.set(xlabel="environment steps", ylabel="eval return", title=f"{env}: training curves")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3))
        paths.append(save_figure(fig, out / f"training-{env}.png"))
    return paths
