"""The paper's reported returns (Tables 2 and 3, mean ± std over 5 seeds), quoted for side-by-side reports.

The paper trained on MuJoCo v4 ("Pendulum" is InvertedPendulum) with 2e5 steps, K = 3e5 and bW =
0.05 at eps = 0.3; its Average is the mean of Natural and the five attacks, quoted without a std.
"""

from __future__ import annotations

import math

from tirl.table import Score

COLUMNS = ("natural", "random", "action-diff", "min-q", "robust-sarsa", "pa-ad")
ROWS = ("SAC", "SAC-TIRL-BDR", "SAC-TIRL-VQ", "SAC-TIRL-AED", "SAC-TIRL-VAED")


def quoted(rows: dict[str, tuple[float, ...]]) -> dict[str, dict[str, Score]]:
    """(mean, std) pairs in COLUMNS order per row, plus the Average and Worst the paper's layout implies."""
    out = {}
    for method, flat in rows.items():
        cells = {c: (flat[2 * i], flat[2 * i + 1]) for i, c in enumerate(COLUMNS)}
        cells["average"] = (sum(m for m, _ in cells.values()) / len(cells), math.nan)
        cells["worst"] = (min(cells[c][0] for c in COLUMNS[1:]), math.nan)
        out[method] = cells
    return out


PAPER = {  # (environment, threat, eps) -> (table name, method -> column -> score)
    ("InvertedPendulum-v5", "gray", 0.3): ("Table 2 (gray-box)", quoted(dict(zip(ROWS, (
        (1000, 0, 916, 169, 638, 304, 736, 317, 89, 76, 188, 94),
        (1000, 0, 1000, 0, 953, 66, 963, 52, 434, 94, 789, 97),
        (1000, 0, 1000, 0, 738, 230, 814, 263, 797, 134, 703, 95),
        (1000, 0, 1000, 0, 949, 40, 869, 155, 474, 68, 489, 65),
        (1000, 0, 1000, 0, 775, 285, 756, 388, 499, 92, 534, 99)))))),
    ("InvertedPendulum-v5", "white", 0.3): ("Table 3 (white-box)", quoted(dict(zip(ROWS, (
        (1000, 0, 916, 169, 638, 304, 736, 317, 89, 76, 188, 94),
        (1000, 0, 1000, 0, 934, 47, 946, 77, 272, 235, 223, 97),
        (1000, 0, 1000, 0, 820, 181, 744, 338, 621, 360, 597, 97),
        (1000, 0, 1000, 0, 386, 436, 398, 428, 324, 125, 248, 111),
        (1000, 0, 1000, 0, 245, 29, 241, 27, 240, 15, 121, 15)))))),
}


def format_quoted(score: Score, digits: int) -> str:
    """mean ± std, or the mean alone where the paper gives no std."""
    mean, std = score
    return f"{mean:.{digits}f}" if math.isnan(std) else f"{mean:.{digits}f} ± {std:.{digits}f}"
