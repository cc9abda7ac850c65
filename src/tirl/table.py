"""Paper-style result tables: rows = methods, columns = Natural, the attacks, Average, Worst; "mean ± std".

Following the paper (after Kostrikov et al. 2021), every score within 5% of its column's best is
bold: score >= best - 0.05 |best|, which is the paper's ">= 0.95 max" for positive returns and the
rule its Reacher rows (negative returns) follow.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable, Mapping, Protocol, Sequence

Score = tuple[float, float]  # (mean, std) over runs

LABELS = {
    "natural": "Natural",
    "random": "Random",
    "action-diff": "Action Diff",
    "min-q": "Min Q",
    "robust-sarsa": "RS",
    "pa-ad": "PA-AD",
    "codeword": "Codeword",  # the adaptive attacks (beyond the paper)
    "bin-flip": "Bin flip",
    "random-search": "Random search",
    "min-q-strong": "Min Q (strong)",
    "worst-of": "Worst-of",  # the per-state worst of all attacks (white-box)
    "worst-of-lookahead": "Worst-of (look-ahead)",  # the same, judged by a look-ahead through the dynamics
    "worst-of-rollout": "Worst-of (rollout)",  # the look-ahead with Min Q attacking after the judged action
    "average": "Average",
    "attack-average": "Attack avg",
    "worst": "Worst",
    "worst-paired": "Worst (paired)",
    "worst-of-all": "Worst of all",
}
ORDER = tuple(LABELS)
FULL_BUDGET = 1.0  # a learned attack (RS, PA-AD) at its default training budget
PAPER_ROWS = ("SAC", "SAC-TIRL-BDR", "SAC-TIRL-VQ", "SAC-TIRL-AED", "SAC-TIRL-VAED")
BOLD_WITHIN = 0.05


class Summary(Protocol):
    """What `summary_tables` reads from an aggregated result (tirl.evaluation.MethodSummary)."""

    method: str
    env_id: str
    threat: str
    eps: float

    @property
    def scores(self) -> Mapping[str, Score]: ...


def near_best(values: Sequence[float], within: float = BOLD_WITHIN) -> list[bool]:
    """Which values are within `within` (relative) of the best one."""
    best = max(values)
    return [v >= best - within * abs(best) for v in values]


def seed_score(values: Sequence[float]) -> Score:
    """Mean and population std (ddof 0, as the paper) over seeds; the std is NaN for one seed, where it is undefined."""
    mean = math.fsum(values) / len(values)
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / len(values)) if len(values) > 1 else math.nan
    return mean, std


def format_score(score: Score, digits: int) -> str:
    """mean ± std, or the mean alone where the std is undefined (NaN: one seed, or a quoted mean)."""
    mean, std = score
    return f"{mean:.{digits}f}" if math.isnan(std) else f"{mean:.{digits}f} ± {std:.{digits}f}"


def digits_for(rows: Mapping[str, Mapping[str, Score]]) -> int:
    """0 decimals for returns in the hundreds or more (MuJoCo), 2 for small ones (Reacher)."""
    means = [abs(m) for cells in rows.values() for m, _ in cells.values()]
    return 0 if means and max(means) >= 100 else 2


def column_label(column: str) -> str:
    """A column's header: "Min Q", or "RS (budget 0.25)" for a learned attack below its full training budget."""
    attack, _, budget = column.partition("@")
    name = LABELS.get(attack, attack)
    return f"{name} (budget {budget})" if budget else name


def bold_cells(rows: Mapping[str, Mapping[str, Score]], columns: Sequence[str]) -> set[tuple[str, str]]:
    """(method, column) of every score near its column's best."""
    bold: set[tuple[str, str]] = set()
    for column in columns:
        methods = [m for m, cells in rows.items() if column in cells]
        if methods:
            flags = near_best([rows[m][column][0] for m in methods])
            bold.update((m, column) for m, f in zip(methods, flags) if f)
    return bold


def markdown_table(rows: Mapping[str, Mapping[str, Score]], columns: Sequence[str] | None = None,
                   digits: int | None = None, fmt: Callable[[Score, int], str] = format_score,
                   highlight: bool = True, bold: set[tuple[str, str]] | None = None) -> str:
    """A markdown table of method -> column -> (mean, std), bolding scores near each column's best (or the
    (method, column) cells given as bold)."""
    if columns is None:
        columns = sorted({c for cells in rows.values() for c in cells}, key=column_rank)
    digits = digits_for(rows) if digits is None else digits
    if bold is None:
        bold = bold_cells(rows, columns) if highlight else set()
    lines = ["| Method | " + " | ".join(column_label(c) for c in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for method, cells in rows.items():
        text = [fmt(cells[c], digits) if c in cells else "–" for c in columns]
        text = [f"**{t}**" if (method, c) in bold else t for t, c in zip(text, columns)]
        lines.append(f"| {method} | " + " | ".join(text) + " |")
    return "\n".join(lines)


def column_rank(column: str) -> tuple[int, str, float]:
    """Paper order; a learned attack's reduced-budget column ("robust-sarsa@0.25") after its full one."""
    base, _, budget = column.partition("@")
    return (ORDER.index(base) if base in ORDER else len(ORDER), base, -float(budget or FULL_BUDGET))


def row_rank(method: str) -> int:
    """The paper's row order (SAC, BDR, VQ, AED, VAED), a method under a test-time T spec or a denoiser
    variant (SAC-TIRL-AED[clean_fraction=0.5]) beside its own row; other methods follow in the order given."""
    base = method.split(" (")[0].split("[")[0].rstrip()
    return PAPER_ROWS.index(base) if base in PAPER_ROWS else len(PAPER_ROWS)


def summary_tables(summaries: Iterable[Summary], columns: Sequence[str] | None = None) -> str:
    """One headed markdown table per (environment, threat, eps), rows in the paper's order."""
    tables: dict[tuple[str, str, float], dict[str, Mapping[str, Score]]] = {}
    for s in sorted(summaries, key=lambda s: row_rank(s.method)):
        tables.setdefault((s.env_id, s.threat, s.eps), {})[s.method] = s.scores
    parts = []
    for (env_id, threat, eps), rows in tables.items():
        found = {c for cells in rows.values() for c in cells}
        present = ([c for c in columns if c in found] if columns is not None else
                   sorted(found - {"attack-average"}, key=column_rank))
        setting = f"{threat}-box, eps = {eps:g}" if threat in ("gray", "white") else "clean"
        parts.append(f"### {env_id}, {setting}\n\n{markdown_table(rows, present)}")
    return "\n\n".join(parts)
