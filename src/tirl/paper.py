"""The paper's reported returns (Tables 2, 3 and 4, mean ± std over 5 seeds), quoted for side-by-side reports.

The paper trained on MuJoCo v4 ("Pendulum" is InvertedPendulum) at Table 1's bW and K and each task's
budget and eps (our presets). Its Average is the mean of Natural and the five attacks, quoted without
a std; Table 4 has no Min Q for PA-ATLA (no Q network), so that cell is absent and left out of both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tirl.presets import preset
from tirl.table import Score

COLUMNS = ("natural", "random", "action-diff", "min-q", "robust-sarsa", "pa-ad")
ROWS = ("SAC", "SAC-TIRL-BDR", "SAC-TIRL-VQ", "SAC-TIRL-AED", "SAC-TIRL-VAED")
NA = math.nan  # a cell the paper leaves empty


@dataclass(frozen=True)
class PaperTable:
    """One environment's block of one of the paper's tables."""

    name: str
    rows: dict[str, dict[str, Score]]


def quoted(rows: dict[str, tuple[float, ...]]) -> dict[str, dict[str, Score]]:
    """(mean, std) pairs in COLUMNS order per row, plus the Average and Worst the paper's layout implies."""
    out = {}
    for method, flat in rows.items():
        cells = {c: (flat[2 * i], flat[2 * i + 1]) for i, c in enumerate(COLUMNS) if not math.isnan(flat[2 * i])}
        cells["average"] = (sum(m for m, _ in cells.values()) / len(cells), math.nan)
        cells["worst"] = (min(s[0] for c, s in cells.items() if c in COLUMNS[1:]), math.nan)
        out[method] = cells
    return out


def tables23(env: str, eps: float, sac: tuple, gray: tuple[tuple, ...], white: tuple[tuple, ...]) -> dict:
    """Table 2 (gray-box) and Table 3 (white-box) for one environment; SAC's row is shared by both."""
    return {(env, "gray", eps): [PaperTable("Table 2 (gray-box)", quoted(dict(zip(ROWS, (sac, *gray)))))],
            (env, "white", eps): [PaperTable("Table 3 (white-box)", quoted(dict(zip(ROWS, (sac, *white)))))]}


def table4(sa: tuple, pa_atla: tuple) -> PaperTable:
    """Table 4 (white-box): the robust-training baselines; its BDR and VQ rows repeat Table 3's."""
    return PaperTable("Table 4 (white-box, robust training)", quoted({"SAC-SA": sa, "PA-ATLA": pa_atla}))


PAPER: dict[tuple[str, str, float], list[PaperTable]] = {  # (environment, threat, eps) -> its tables
    **tables23(
        "Ant-v5", 0.15, (6859, 126, 5637, 293, 454, 335, 370, 279, 463, 216, -962, 341),
        gray=((6543, 506, 5445, 477, 1113, 310, 1071, 564, 910, 329, 899, 367),
              (4785, 164, 4737, 205, 4667, 405, 4595, 90, 4485, 498, 4569, 237),
              (6002, 430, 5059, 499, 1766, 803, 1956, 949, 1567, 887, 1384, 697),
              (5957, 804, 5034, 525, 2054, 784, 2207, 752, 1459, 467, 1646, 851)),
        white=((6543, 506, 5445, 477, 877, 54, 767, 174, 1073, 375, 719, 513),
               (4785, 164, 4737, 205, 4699, 308, 4456, 236, 4379, 129, 4103, 161),
               (6002, 430, 5059, 499, 721, 153, 819, 153, 479, 393, -154, 302),
               (5957, 804, 5034, 525, 799, 395, 864, 341, 590, 314, -150, 308))),
    **tables23(
        "Hopper-v5", 0.075, (3476, 163, 2967, 414, 1570, 261, 1557, 325, 1098, 194, 1028, 279),
        gray=((3516, 90, 3015, 427, 2620, 695, 2320, 760, 1687, 432, 1774, 935),
              (3253, 182, 3123, 288, 3177, 218, 3188, 300, 2500, 46, 2997, 595),
              (3195, 409, 2303, 383, 1729, 325, 1956, 221, 1461, 47, 1499, 565),
              (3189, 665, 2914, 289, 1749, 176, 1606, 277, 1593, 367, 1704, 291)),
        white=((3516, 90, 3015, 427, 2620, 695, 2300, 634, 1613, 432, 1521, 811),
               (3253, 182, 3123, 288, 2947, 334, 2706, 129, 2369, 301, 2634, 491),
               (3195, 409, 2303, 383, 1374, 392, 1527, 307, 1234, 471, 1176, 182),
               (3189, 665, 2914, 289, 1445, 396, 1864, 299, 1446, 213, 1097, 241))),
    **tables23(
        "Walker2d-v5", 0.05, (6242, 383, 6067, 433, 3700, 655, 3524, 600, 3854, 1359, 1782, 818),
        gray=((6266, 417, 6243, 392, 6142, 387, 6144, 401, 5651, 688, 5968, 156),
              (5455, 459, 5298, 479, 5400, 547, 5333, 277, 5225, 607, 5211, 453),
              (6211, 367, 5938, 458, 4374, 797, 4215, 1291, 4909, 1122, 3280, 1332),
              (6184, 210, 5704, 189, 4596, 635, 3975, 1090, 4690, 1260, 3240, 1589)),
        white=((6266, 417, 6243, 392, 5180, 908, 5265, 1028, 5198, 550, 4019, 1558),
               (5455, 459, 5298, 479, 5560, 282, 4823, 524, 5370, 349, 5193, 558),
               (6211, 367, 5938, 458, 4117, 1130, 3942, 927, 4876, 947, 3011, 633),
               (6184, 210, 5704, 189, 4158, 1291, 3752, 1484, 4639, 1260, 3143, 858))),
    **tables23(
        "InvertedPendulum-v5", 0.3, (1000, 0, 916, 169, 638, 304, 736, 317, 89, 76, 188, 94),
        gray=((1000, 0, 1000, 0, 953, 66, 963, 52, 434, 94, 789, 97),
              (1000, 0, 1000, 0, 738, 230, 814, 263, 797, 134, 703, 95),
              (1000, 0, 1000, 0, 949, 40, 869, 155, 474, 68, 489, 65),
              (1000, 0, 1000, 0, 775, 285, 756, 388, 499, 92, 534, 99)),
        white=((1000, 0, 1000, 0, 934, 47, 946, 77, 272, 235, 223, 97),
               (1000, 0, 1000, 0, 820, 181, 744, 338, 621, 360, 597, 97),
               (1000, 0, 1000, 0, 386, 436, 398, 428, 324, 125, 248, 111),
               (1000, 0, 1000, 0, 245, 29, 241, 27, 240, 15, 121, 15))),
    **tables23(
        "Reacher-v5", 1.0, (-3.68, 0.07, -7.77, 0.66, -32.31, 2.0, -29.59, 2.51, -21.52, 0.53, -21.36, 0.72),
        gray=((-3.76, 0.03, -6.99, 0.32, -26.95, 1.76, -24.93, 1.35, -17.58, 2.62, -17.30, 0.52),
              (-4.46, 0.03, -7.57, 0.17, -19.02, 1.87, -18.60, 1.29, -13.0, 0.39, -14.1, 1.21),
              (-3.67, 0.09, -8.22, 0.61, -21.8, 3.0, -21.46, 2.13, -11.49, 1.73, -14.90, 0.98),
              (-3.68, 0.10, -7.04, 0.34, -16.59, 1.61, -16.51, 1.59, -10.71, 1.56, -14.72, 1.41)),
        white=((-3.76, 0.03, -6.99, 0.32, -27.37, 1.97, -25.37, 0.87, -18.12, 1.67, -19.91, 2.03),
               (-4.46, 0.03, -7.57, 0.17, -15.83, 0.05, -16.25, 1.25, -15.2, 1.29, -14.90, 2.16),
               (-3.67, 0.09, -8.22, 0.61, -22.15, 1.74, -23.08, 1.88, -13.21, 2.06, -15.90, 1.22),
               (-3.68, 0.10, -7.04, 0.34, -18.2, 1.24, -19.5, 2.25, -16.01, 1.22, -14.21, 1.64))),
}
for _env, _eps, _sa, _atla in (
        ("Ant-v5", 0.15, (6626, 675, 5263, 1657, 4357, 1734, 3735, 1647, 3414, 850, 1021, 943),
         (5469, 106, 5469, 158, 5328, 169, NA, NA, 4124, 291, 2986, 864)),
        ("Hopper-v5", 0.075, (3652, 359, 3522, 375, 3394, 675, 2987, 359, 2869, 862, 2504, 653),
         (3449, 237, 3325, 239, 3145, 546, NA, NA, 3002, 129, 2521, 325)),
        ("Walker2d-v5", 0.05, (5895, 305, 5884, 419, 5502, 499, 5275, 234, 5124, 383, 4505, 684),
         (4178, 529, 4129, 78, 4024, 572, NA, NA, 3966, 307, 2248, 131))):
    PAPER[(_env, "white", _eps)].append(table4(_sa, _atla))


def protocol(env: str) -> str:
    """The paper's training setting for env, from Table 1 and its setup (our presets)."""
    p = preset(env)
    return f"MuJoCo v4, {p.train_steps:.0e} steps, bW = {p.bin_width:g}, K = {p.codebook_size:.0e}".replace("e+0", "e")
