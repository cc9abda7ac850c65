"""The quoted paper tables: a transcription check against the Average column the paper prints."""

import math

import pytest

from tirl.paper import COLUMNS, PAPER, protocol
from tirl.presets import preset

PRINTED_AVERAGE = {  # (env, threat) -> the paper's printed Average per table, rows in its order
    ("Ant-v5", "gray"): [[2136.8, 2663.5, 4639.7, 2955.7, 3059.5]],
    ("Ant-v5", "white"): [[2136.8, 2570.7, 4526.5, 2154.3, 2182.3], [4069.3, 4675.2]],
    ("Hopper-v5", "gray"): [[1949.3, 2488.7, 3039.7, 2023.8, 2125.8]],
    ("Hopper-v5", "white"): [[1949.3, 2430.8, 2838.7, 1801.5, 1992.5], [3154.7, 3086.6]],
    ("Walker2d-v5", "gray"): [[4194.8, 6069.0, 5320.3, 4821.2, 4731.5]],
    ("Walker2d-v5", "white"): [[4194.8, 5361.8, 5283.2, 4682.5, 4596.7], [5364.3, 3709.0]],
    ("InvertedPendulum-v5", "gray"): [[594.5, 856.5, 842.0, 796.8, 760.7]],
    ("InvertedPendulum-v5", "white"): [[594.5, 729.2, 797.0, 559.3, 474.5]],
    ("Reacher-v5", "gray"): [[-19.4, -16.3, -12.8, -13.6, -11.5]],
    ("Reacher-v5", "white"): [[-19.4, -16.9, -12.4, -14.4, -13.1]],
}
MISPRINTED = {("Hopper-v5", "PA-ATLA")}  # its five cells average 3088.4; the paper prints 3086.6


@pytest.mark.parametrize("key", sorted(PAPER))
def test_quoted_cells_average_to_the_papers_printed_average(key):
    env, threat, _ = key
    for table, printed in zip(PAPER[key], PRINTED_AVERAGE[(env, threat)], strict=True):
        for (method, cells), average in zip(table.rows.items(), printed, strict=True):
            if (env, method) not in MISPRINTED:
                assert cells["average"][0] == pytest.approx(average, abs=0.15), (key, table.name, method)
            attacked = [cells[c][0] for c in COLUMNS[1:] if c in cells]
            assert cells["worst"][0] == min(attacked) and math.isnan(cells["average"][1])


def test_pa_atla_has_no_min_q_and_its_average_leaves_it_out():
    atla = PAPER[("Ant-v5", "white", 0.15)][1].rows["PA-ATLA"]
    assert "min-q" not in atla and atla["average"][0] == pytest.approx((5469 + 5469 + 5328 + 4124 + 2986) / 5)


def test_every_paper_environment_is_quoted_in_both_threat_models_at_its_preset_eps():
    assert {(env, threat) for env, threat, _ in PAPER} == set(PRINTED_AVERAGE)
    assert all(eps == preset(env).attack_eps for env, _, eps in PAPER)
    assert protocol("Reacher-v5") == "MuJoCo v4, 2e5 steps, bW = 0.4, K = 2e5"
