"""Figures of evaluation results (matplotlib, PNG): returns per attack for each method."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from tirl.checkpoint import atomic_write
from tirl.table import Summary, column_label, column_rank, row_rank

AGGREGATES = ("average", "attack-average", "worst", "worst-paired", "worst-of-all")  # not bars: summaries of them


def pyplot():
    """matplotlib's pyplot, imported only when a figure is drawn; its backend is the caller's (the CLI picks Agg)."""
    import matplotlib.pyplot as plt

    return plt


def files_only() -> None:
    """Draw to files whatever display the shell has: the CLI's backend (a notebook keeps its own)."""
    import matplotlib

    matplotlib.use("Agg")


def save_figure(fig, path: Path) -> Path:
    """Lay out, write the PNG atomically (cropped to what is drawn, a legend outside the axes included), and free
    the figure."""
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=100, bbox_inches="tight"))
    pyplot().close(fig)
    return path


def attack_bars(summaries: Sequence[Summary], path: Path) -> None:
    """One panel per (environment, threat): grouped bars of mean return (± std over runs) per attack and method."""
    plt = pyplot()
    panels: dict[tuple[str, str], list[Summary]] = {}
    for s in sorted(summaries, key=lambda s: row_rank(s.method)):
        panels.setdefault((s.env_id, s.threat), []).append(s)
    envs = list(dict.fromkeys(env for env, _ in panels))
    threats = list(dict.fromkeys(threat for _, threat in panels))
    fig, axes = plt.subplots(len(envs), len(threats), figsize=(6 * len(threats), 3.2 * len(envs)), squeeze=False)
    for (env_id, threat), members in panels.items():
        ax = axes[envs.index(env_id)][threats.index(threat)]
        columns = sorted({c for m in members for c in m.scores} - set(AGGREGATES), key=column_rank)
        width = 0.8 / len(members)
        for i, member in enumerate(members):
            scores = [member.scores.get(c, (np.nan, 0.0)) for c in columns]
            x = np.arange(len(columns)) + (i - (len(members) - 1) / 2) * width
            ax.bar(x, [m for m, _ in scores], width, yerr=[s for _, s in scores], label=member.method, capsize=2)
        ax.set_xticks(np.arange(len(columns)), [column_label(c) for c in columns], fontsize=8)
        ax.set_title(f"{env_id}, {threat}-box, eps = {members[0].eps:g}", fontsize=9)
        ax.set_ylabel("return")
        ax.legend(fontsize=7)
    save_figure(fig, path)
