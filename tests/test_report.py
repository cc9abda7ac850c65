"""`tirl report` on a fixed database matches the committed golden files (never rewritten by the test: after an
intended change, regenerate them by hand with `tirl report` on this fixture and review the diff); the numbers
the report derives (CIs, IQM, probability of improvement, Worst, Worst (paired), the summary) against
hand-computed values; plots are written; JSON and CSV carry every table.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import re
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rliable import metrics

from tirl.revisions import revision
from tirl.cli import main
from tirl.experiments.grid import config_digest, digest
from tirl.experiments.store import Store, canonical
from tirl.report import curve_label, load_results, render, training_curves
from tirl.report import summary as verdict
from tirl.report.tables import Intervals
from tirl.presets import PRESETS
from tirl.run import TrainConfig
from tirl.stats import improvement_probability, iqm_cis, mean_cis

GOLDEN = Path(__file__).parent / "golden"
OPTIONS = canonical({"seed": 12345, "max_steps": None, "budget": 1.0, "attack_options": {}})
QUARTER = canonical({**json.loads(OPTIONS), "budget": 0.25})
METHODS = [("none", {}, 1.0, 5), ("bdr", {"bin_width": 0.1}, 1.1, 5), ("bdr", {"bin_width": 0.3}, 0.8, 5),
           ("vq", {}, 1.05, 4)]
SPREAD = {"random": (-10.0, 10.0), "action-diff": (300.0, -300.0), "min-q": (-200.0, 200.0)}  # per-episode


def drops(seed: int, method: int) -> dict[str, float]:
    """Each attack's kept fraction of natural at eps 0: Min Q is the lowest on even seeds, Action Diff on odd."""
    low, high = (0.4, 0.5) if seed % 2 == 0 else (0.5, 0.4)
    return {"random": 0.9, "action-diff": high + 0.02 * method, "min-q": low + 0.01 * method}


def store_cell(store: Store, run: str, attack: str, threat: str, eps: float, returns: list[float],
               options: str = OPTIONS, wall_s: float = 1.0, at: int | None = None) -> None:
    """One evaluation cell, at the attack's current revision unless `at` says another."""
    store.upsert_evaluation({"run": run, "attack": attack, "eps": eps, "threat": threat, "episodes": len(returns),
                             "options": options, "returns": returns, "lengths": [1000] * len(returns),
                             "mean": sum(returns) / len(returns), "action_diff": 0.1, "unchanged": 0.5,
                             "wall_s": wall_s, "prepare_s": 0.0, "revision": revision(attack) if at is None else at})


def fixed_database(tmp: Path) -> Path:
    """Hopper runs of four methods (5 seeds; 4 for VQ) gray-box at two eps and white-box at one, and one Reacher
    method: fixed numbers that vary by seed, so the lowest attack is Min Q on some seeds and Action Diff on others."""
    store = Store(tmp / "fixed.db")
    for env, methods, base in (("Hopper-v5", METHODS, 3000.0), ("Reacher-v5", METHODS[:1], -5.0)):
        for m, (defense, params, scale, seeds) in enumerate(methods):
            for seed in range(seeds):
                config = TrainConfig(env_id=env, defense=defense, seed=seed, steps=1000, **params).resolved()
                h = config_digest(config.to_json())
                store.register_run({"hash": h, "env": env, "defense": defense, "params": json.dumps(params),
                                    "seed": seed, "config": canonical(config.to_json()),
                                    "run_dir": str(tmp / "runs" / h)})  # never made: the report needs none
                store.claim("runs", h, "fixture:1")
                curve = [[step, base * scale * step / 1000 + seed] for step in (500, 1000)]
                store.finish("runs", h, "fixture:1", steps=1000, wall_s=10.0, steps_per_s=50.0 + 5 * m + seed,
                             curve=json.dumps(curve))
                natural = base * scale * (1 + 0.01 * seed)
                store_cell(store, h, "natural", "none", 0.0, [natural - 10.0, natural + 10.0], wall_s=2.0 + seed)
                settings = [("gray", 0.075), ("gray", 0.15)] + [("white", 0.075)] * (env == "Hopper-v5")
                for i, (threat, eps) in enumerate(settings):
                    for j, (attack, kept) in enumerate(drops(seed, m).items()):
                        mean = natural - abs(natural) * (1 - kept * (1 - eps) * (1 - 0.05 * (threat == "white")))
                        store_cell(store, h, attack, threat, eps, [mean + d for d in SPREAD[attack]],
                                   wall_s=3.0 + seed + i + j)
    return tmp / "fixed.db"


def table_lines(text: str, heading: str, index: int = 0) -> list[list[str]]:
    """The cells of the index-th table under a heading line (the header row first)."""
    section = text.split(f"### {heading}\n\n")[1].split("\n### ")[0].split("\n## ")[0]
    tables = [block for block in section.split("\n\n") if block.startswith("| Method")]
    return [[c.strip() for c in line.strip("|").split("|")] for line in tables[index].splitlines() if "---" not in line]


def add_sac_run(store: Store, tmp: Path, config: TrainConfig, cells: list[tuple[str, str, float]],
                options: str = OPTIONS) -> None:
    """Store one more finished Hopper SAC run of `config` whose every (attack, threat, eps) cell returns 3500."""
    h = config_digest(config.to_json())
    store.register_run({"hash": h, "env": "Hopper-v5", "defense": "none", "params": "{}", "seed": config.seed,
                        "config": canonical(config.to_json()), "run_dir": str(tmp / "runs" / h)})
    store.claim("runs", h, "fixture:1")
    store.finish("runs", h, "fixture:1", steps=config.steps, wall_s=20.0, steps_per_s=50.0)
    for attack, threat, eps in cells:
        store_cell(store, h, attack, threat, eps, [3500.0] * 2, options)


ALL_CELLS = [("natural", "none", 0.0)] + [(a, "gray", 0.075) for a in SPREAD]


@pytest.mark.parametrize("fmt, name", [("md", "report.md"), ("latex", "report.tex")])
def test_report_matches_golden(tmp_path, capsys, fmt, name):
    golden = (GOLDEN / name).read_text()
    assert main(["report", "--db", str(fixed_database(tmp_path)), "--format", fmt]) == 0
    assert capsys.readouterr().out == golden


def test_report_content_follows_the_paper_rules(tmp_path):
    text = render(load_results(Store(fixed_database(tmp_path)), ["Hopper-v5"]), "md")
    assert "Reacher" not in text
    header, *cells = table_lines(text, "Hopper-v5, gray-box, eps = 0.075, 2 episodes")
    assert header == ["Method", "Natural", "Random", "Action Diff", "Min Q", "Average", "Worst", "Worst (paired)"]
    assert [row[0] for row in cells] == ["SAC (5 seeds)", "SAC-TIRL-BDR (bin_width=0.1, 5 seeds)",
                                         "SAC-TIRL-BDR (bin_width=0.3, 5 seeds)", "SAC-TIRL-VQ (4 seeds)"]
    sac, bdr = cells[0], cells[1]
    assert sac[1] == "3060 ± 42"  # natural: 3000, 3030, 3060, 3090, 3120; std with ddof=0: 30 * sqrt(2)
    worst, paired, min_q, action_diff = (float(sac[i].strip("*").split(" ± ")[0]) for i in (6, 7, 4, 3))
    assert worst < min(min_q, action_diff)  # the lowest attack differs by seed: Worst is neither column
    assert paired < worst  # per episode the attacks' offsets differ: the paired worst is lower still
    assert bdr[1] == "**3366 ± 47**" and not sac[1].startswith("**")  # BDR's CI lies above every other row's


def test_worst_and_paired_worst_against_hand_computed_values(tmp_path):
    store = Store(tmp_path / "one.db")
    add_sac_run(store, tmp_path, TrainConfig(env_id="Hopper-v5", seed=0, steps=1000).resolved(), [])
    run = store.runs()[0]["hash"]
    store_cell(store, run, "natural", "none", 0.0, [200.0, 200.0])
    for attack, returns in (("random", [100.0, 20.0]), ("action-diff", [40.0, 80.0]), ("min-q", [60.0, 60.0])):
        store_cell(store, run, attack, "gray", 0.075, returns)
    (header, row) = table_lines(render(load_results(store), "md"), "Hopper-v5, gray-box, eps = 0.075, 2 episodes")
    cells = dict(zip(header, row))
    assert cells["Average"] == "95" and cells["Worst"] == "60"  # (200 + 60 + 60 + 60) / 4; every attack's mean is 60
    assert cells["Worst (paired)"] == "30"  # episode 1: min(100, 40, 60) = 40, episode 2: min(20, 80, 60) = 20


def test_the_bootstrap_ci_iqm_and_improvement_probability_against_hand_computed_values():
    # The mean of 5 (6) seeds resampled: 2k for k ~ Binomial(5, 1/5) (Binomial(6, 1/6)) ones among the draws;
    # P(k = 0) > 2.5% and P(k <= 2) < 97.5% < P(k <= 3), so the 95% percentile CI is [0, 6] for either.
    assert mean_cis([[0, 0, 0, 0, 10]]) == [(0.0, 6.0)]
    assert mean_cis([[0, 0, 0, 0, 0, 12]]) == [(0.0, 6.0)]
    assert mean_cis([[3.0] * 5]) == [(3.0, 3.0)]
    (iqm, low, high), = iqm_cis([[1, 2, 3, 4, 100]])
    assert iqm == 3.0 and low <= iqm <= high  # 25% trimmed: the middle three of five
    for seeds in ([1.0, 5.0, 2.0, 8.0], [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0]):
        assert iqm_cis([seeds])[0][0] == pytest.approx(metrics.aggregate_iqm(np.array(seeds)[:, None]))
    assert improvement_probability([1, 2, 3], [2, 2, 0]) == pytest.approx(6 / 9)  # 5 wins and 2 ties of 9 pairs
    assert mean_cis([[0, 0, 0, 0, 10]]) == mean_cis([[0, 0, 0, 0, 10]])  # seeded: the same CI every time


def test_a_cells_ci_depends_on_its_own_values_alone_not_on_the_cells_beside_it():
    cell = [120.0, 480.0, 300.0, 90.0, 610.0]
    others = [[1.0, 9.0, 4.0, 7.0, 2.0], [900.0, 100.0, 500.0, 300.0, 700.0], [5.0, 5.0, 6.0, 50.0, 0.0]]
    alone, = mean_cis([cell])
    assert all(mean_cis(others[:k] + [cell] + others[k:])[k] == alone for k in range(len(others) + 1))
    (_, *iqm_alone), = iqm_cis([cell])
    assert list(iqm_cis(others + [cell])[-1][1:]) == iqm_alone
    assert Intervals([cell]).of(cell) == Intervals([cell] + others).of(cell) == alone


def test_two_seeds_get_no_ci_and_no_verdict_since_their_bootstrap_interval_is_only_their_range():
    assert mean_cis([[10.0, 30.0]]) == [(10.0, 30.0)]  # resampled means: 10, 20 or 30, nothing else
    assert mean_cis([[10.0, 20.0, 60.0]]) == [(10.0, 60.0)]  # all three draws one seed: p = 1/27 > 2.5%
    (low, high), = mean_cis([[10.0, 20.0, 30.0, 60.0]])
    assert 10.0 < low and high < 60.0  # 1/256 < 2.5%: four seeds' CI lies inside their range
    intervals = Intervals([(10.0, 30.0), (1.0, 2.0), (50.0, 60.0, 70.0), (1.0, 2.0, 3.0)])
    assert intervals.of([10.0, 30.0]) is None and intervals.of([50.0, 60.0, 70.0]) is not None
    assert verdict.clears([50.0, 60.0, 70.0], [1.0, 2.0], intervals) == "n/a (2 seeds)"
    assert verdict.clears([10.0, 30.0], [1.0, 2.0, 3.0], intervals) == "n/a (2 seeds)"
    assert verdict.clears([50.0, 60.0, 70.0], [1.0, 2.0, 3.0], intervals) == "yes"
    assert verdict.clears([1.0, 2.0, 3.0], [50.0, 60.0, 70.0], intervals) == "no"


def test_report_writes_plots(tmp_path):
    db = fixed_database(tmp_path)
    assert main(["report", "--db", str(db), "--out", str(tmp_path / "out")]) == 0
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["ablation-Hopper-v5-bin_width-gray.png", "report.md", "training-Hopper-v5.png",
                     "training-Reacher-v5.png"]
    assert all((tmp_path / "out" / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names if n.endswith(".png"))


def test_training_curves_come_from_the_database_and_name_the_seeds_that_have_one(tmp_path):
    db = fixed_database(tmp_path)
    first_sac = min((r for r in Store(db).runs() if r["env"] == "Hopper-v5" and r["defense"] == "none"
                     and r["params"] == "{}"), key=lambda r: r["seed"])
    with sqlite3.connect(db) as raw:  # a run finished before the database kept curves, its directory gone
        raw.execute("UPDATE runs SET curve = NULL WHERE hash = ?", (first_sac["hash"],))
        raw.execute("UPDATE runs SET curve = '[]' WHERE env = 'Reacher-v5'")  # runs too short for an evaluation
    results = load_results(Store(db))
    points = training_curves(results)["Hopper-v5"]["SAC"]
    assert {step: sorted(v) for step, v in points.items()} == {500: [1501.0, 1502.0, 1503.0, 1504.0],
                                                               1000: [3001.0, 3002.0, 3003.0, 3004.0]}
    assert curve_label("SAC", points) == "SAC (4 seeds)"  # the tables average 5
    assert "Reacher-v5" not in training_curves(results)
    assert curve_label("SAC-TIRL-VQ", training_curves(results)["Hopper-v5"]["SAC-TIRL-VQ"]) == "SAC-TIRL-VQ (4 seeds)"


def test_missing_database_or_environment_is_a_usage_error(tmp_path, capsys):
    assert main(["report", "--db", str(tmp_path / "none.db")]) == 2
    assert "no results database" in capsys.readouterr().err
    assert not (tmp_path / "none.db").exists()
    assert main(["report", "--db", str(fixed_database(tmp_path)), "--env", "Ant-v5"]) == 2
    err = capsys.readouterr().err
    assert "no finished runs of Ant-v5" in err and "present: Hopper-v5, Reacher-v5" in err


def test_seed_filter_averages_only_those_seeds(tmp_path, capsys):
    db = fixed_database(tmp_path)
    text = render(load_results(Store(db), ["Hopper-v5"], [1, 2]), "md")
    table = text.split("### Hopper-v5, gray-box, eps = 0.075, 2 episodes\n\n")[1].split("\n\n")[0]
    assert "| SAC (2 seeds) | 3045 ± 15 |" in table  # natural of seeds 1 and 2: 3030, 3060
    assert "SAC-TIRL-VQ (2 seeds)" in table
    assert "SAC-TIRL-VQ (1 seed)" in render(load_results(Store(db), ["Hopper-v5"], [3, 4]), "md")  # VQ: seeds 0-3
    assert main(["report", "--db", str(db), "--env", "Reacher-v5", "--seed", "2", "--seed", "9"]) == 2
    assert "no finished runs with seed 9" in capsys.readouterr().err


def test_an_unknown_seed_is_a_usage_error_naming_the_present_ones(tmp_path, capsys):
    assert main(["report", "--db", str(fixed_database(tmp_path)), "--env", "Hopper-v5", "--seed", "7"]) == 2
    err = capsys.readouterr().err
    assert "no finished runs with seed 7" in err and "of Hopper-v5; present: 0, 1, 2, 3, 4" in err


def test_paper_table_is_quoted_under_ours_for_the_same_setting(tmp_path):
    store = Store(tmp_path / "ip.db")
    config = TrainConfig(env_id="InvertedPendulum-v5", steps=1000).resolved()
    h = config_digest(config.to_json())
    store.register_run({"hash": h, "env": config.env_id, "defense": "none", "params": "{}", "seed": 0,
                        "config": canonical(config.to_json()), "run_dir": str(tmp_path / "run")})
    store.claim("runs", h, "fixture:1")
    store.finish("runs", h, "fixture:1", steps=1000, wall_s=10.0, steps_per_s=50.0)
    stronger = canonical({**json.loads(OPTIONS), "attack_options": {"steps": 50}})  # not the paper's PGD
    for attack, threat, eps, mean, options in (
            ("natural", "none", 0.0, 1000.0, OPTIONS), ("min-q", "gray", 0.3, 400.0, OPTIONS),
            ("min-q", "gray", 0.2, 500.0, OPTIONS), ("natural", "none", 0.0, 1000.0, stronger),
            ("min-q", "gray", 0.3, 100.0, stronger)):
        store.upsert_evaluation({"run": h, "attack": attack, "eps": eps, "threat": threat, "episodes": 2,
                                 "options": options, "returns": [mean, mean], "lengths": [1000, 1000], "mean": mean,
                                 "action_diff": 0.1, "unchanged": 0.5, "wall_s": 1.0, "prepare_s": 0.0,
                                 "revision": revision(attack)})
    text = render(load_results(store), "md", paper=True)
    ours, theirs = text.split("gray-box, eps = 0.3, 2 episodes\n")[1].split("The paper, Table 2 (gray-box)")[:2]
    assert "| SAC (1 seed) | 1000 | 400 | 700 | 400 | 400 |" in ours  # no std, no CI, nothing bold over one seed
    assert theirs.split("\n\n")[0].endswith("its numbers, not ours; its Average and Worst over all its attacks):")
    quoted = theirs.split("\n\n")[1].splitlines()
    assert quoted[0] == "| Method | Natural | Min Q | Average | Worst |"
    assert quoted[2] == "| SAC | **1000 ± 0** | 736 ± 317 | 594 | 89 |"  # Average and Worst over all six columns
    assert "eps = 0.3, 2 episodes; PGD: 50 steps\n" in text  # that table is there, unquoted
    assert len(quoted) == 2 + 5 and "Table 3" not in text and text.count("The paper") == 1  # not at eps 0.2
    assert "The paper" not in render(load_results(store), "md")
    assert "95% CI of the mean" not in text  # one seed per row: no CI table to show


def test_cost_table_leaves_out_evaluations_with_stronger_attack_settings(tmp_path):
    store = Store(fixed_database(tmp_path))
    before = render(load_results(store), "md").split("## Computational cost")[1]
    run = next(r["hash"] for r in store.runs() if r["env"] == "Hopper-v5")
    stronger = canonical({**json.loads(OPTIONS), "attack_options": {"steps": 50}})
    for attack, threat, eps in (("natural", "none", 0.0), ("min-q", "gray", 0.075)):
        store.upsert_evaluation({"run": run, "attack": attack, "eps": eps, "threat": threat, "episodes": 2,
                                 "options": stronger, "returns": [0.0, 0.0], "lengths": [10, 10], "mean": 0.0,
                                 "action_diff": 0.1, "unchanged": 0.5, "wall_s": 1e6, "prepare_s": 0.0,
                                 "revision": revision(attack)})
    text = render(load_results(store), "md")
    assert "eps = 0.075, 2 episodes; PGD: 50 steps" in text  # its return table is there
    assert text.split("## Computational cost")[1] == before  # its cost is not averaged into Min Q's


def test_a_run_missing_an_attack_stays_out_of_that_table(tmp_path):
    store = Store(fixed_database(tmp_path))
    vq = next(r["hash"] for r in store.runs() if r["defense"] == "vq" and r["seed"] == 0)
    with store.transaction() as db:  # as if the grid stopped before this run's Min Q job
        db.execute("DELETE FROM evaluations WHERE run = ? AND attack = 'min-q' AND eps = 0.075", (vq,))
    text = render(load_results(store, ["Hopper-v5"]), "md")
    low, high = text.split("gray-box, eps = 0.075, 2 episodes")[1].split("gray-box, eps = 0.15, 2 episodes")
    assert "| SAC-TIRL-VQ (3 seeds) |" in low and "| SAC-TIRL-VQ (4 seeds) |" in high


def test_a_run_that_predates_a_config_key_shares_its_methods_row(tmp_path):
    store = Store(fixed_database(tmp_path))
    old = next(r for r in store.runs() if r["defense"] == "none" and r["seed"] == 0)
    config = json.loads(old["config"])
    del config["precision"]  # as stored by runs made before the key existed
    with store.transaction() as db:
        db.execute("UPDATE runs SET config = ? WHERE hash = ?", (canonical(config), old["hash"]))
    text = render(load_results(store, ["Hopper-v5"]), "md")
    assert "| SAC (5 seeds) |" in text and "precision" not in text


def test_a_row_label_names_a_departure_from_the_defaults_not_the_default(tmp_path):
    store = Store(fixed_database(tmp_path))
    add_sac_run(store, tmp_path, TrainConfig(env_id="Hopper-v5", seed=0, steps=1000, action_range="unit").resolved(),
                ALL_CELLS)
    text = render(load_results(store, ["Hopper-v5"]), "md")
    rows = [row[0] for row in table_lines(text, "Hopper-v5, gray-box, eps = 0.075, 2 episodes")[1:]]
    assert {r for r in rows if r.startswith("SAC ")} == {"SAC (5 seeds)", "SAC (action_range=unit, 1 seed)"}


def add_cells(store: Store, defense: str, attack: str, threat: str, eps: float, fraction: float) -> None:
    """Store `attack` cells for every Hopper run of `defense`: each run's natural return times fraction."""
    for run in (r for r in store.runs() if r["env"] == "Hopper-v5" and r["defense"] == defense):
        natural = next(e["mean"] for e in store.evaluations() if e["run"] == run["hash"] and e["attack"] == "natural")
        store_cell(store, run["hash"], attack, threat, eps, [natural * fraction] * 2)


def test_adaptive_attacks_get_their_own_table_beside_the_papers_worst(tmp_path):
    store = Store(fixed_database(tmp_path))
    add_cells(store, "vq", "codeword", "white", 0.075, 0.1)  # far below every gradient attack: masking found
    add_cells(store, "none", "random-search", "white", 0.075, 0.99)  # weaker than every paper attack
    text = render(load_results(store, ["Hopper-v5"]), "md")
    main_table = table_lines(text, "Hopper-v5, white-box, eps = 0.075, 2 episodes")
    assert "Codeword" not in main_table[0] and "SAC (5 seeds)" in [r[0] for r in main_table]  # SAC lacks codeword
    lines = text.split("Beyond the paper")[1].split("\n\n")[1].splitlines()
    assert lines[0] == "| Method | Codeword | Random search | Worst | Worst of all |"
    sac, vq = ([c.strip() for c in line.strip("|").split("|")] for line in lines[2:])
    paired = {row[0]: row[main_table[0].index("Worst (paired)")] for row in main_table[1:]}
    assert sac[0] == "SAC (5 seeds)" and sac[1] == "–" and sac[4].strip("*") == paired["SAC (5 seeds)"].strip("*")
    assert vq[0] == "SAC-TIRL-VQ (4 seeds)" and vq[4].strip("*") == vq[1].strip("*") != vq[3].strip("*")
    assert text.count("Beyond the paper") == 1  # none gray-box, none at eps 0.15


def test_worst_of_is_its_own_column_and_the_summary_quotes_it(tmp_path):
    store = Store(fixed_database(tmp_path))
    for defense in ("none", "bdr", "vq"):
        add_cells(store, defense, "worst-of", "white", 0.075, 0.2)
    text = render(load_results(store, ["Hopper-v5"]), "md")
    header, *rows = table_lines(text, "Hopper-v5, white-box, eps = 0.075, 2 episodes")
    assert header[header.index("Min Q") + 1] == "Worst-of"  # beside the paper's attacks
    sac = dict(zip(header, rows[0]))
    assert sac["Worst-of"] == "612 ± 8" and float(sac["Worst"].strip("*").split(" ± ")[0]) > 612  # 0.2 x natural
    assert "Worst-of" not in table_lines(text, "Hopper-v5, gray-box, eps = 0.075, 2 episodes")[0]
    summary = {row[0]: row for row in table_lines(text, "Hopper-v5, eps = 0.075, 2 episodes")[1:]}
    assert summary["SAC"][6:8] == ["612 ± 8", "paired, 4 attacks (worst-of among them)"]


def test_worst_of_all_is_never_above_an_attack_the_per_state_worst_of_does_not_beat(tmp_path):
    """A per-state worst-of weaker than the paper's attacks does not lift Worst of all: per episode the lowest over
    every attack, the worst-of among them."""
    store = Store(fixed_database(tmp_path))
    add_cells(store, "none", "worst-of", "white", 0.075, 0.99)
    text = render(load_results(store, ["Hopper-v5"]), "md")
    header, *rows = table_lines(text, "Hopper-v5, white-box, eps = 0.075, 2 episodes")
    sac = dict(zip(header, rows[0]))
    summary = {row[0]: row for row in table_lines(text, "Hopper-v5, eps = 0.075, 2 episodes")[1:]}
    assert summary["SAC"][6].strip("‡") == sac["Worst (paired)"].strip("*‡") != sac["Worst-of"]


@pytest.mark.parametrize("fractions", [(0.2, 0.3, 0.4), (0.3, 0.2, 0.4), (0.4, 0.3, 0.2)])
def test_the_summary_quotes_the_lowest_of_the_worst_of_judges(tmp_path, fractions: tuple[float, float, float]):
    store = Store(fixed_database(tmp_path))
    judges = ("worst-of", "worst-of-lookahead", "worst-of-rollout")
    for defense in ("none", "bdr", "vq"):
        for judge, fraction in zip(judges, fractions):
            add_cells(store, defense, judge, "white", 0.075, fraction)
    text = render(load_results(store, ["Hopper-v5"]), "md")
    beyond = text.split("Beyond the paper")[1].split("\n\n")[1].splitlines()
    assert beyond[0].startswith("| Method | Worst-of (look-ahead) | Worst-of (rollout) |")  # beside the searches
    summary = {row[0]: row for row in table_lines(text, "Hopper-v5, eps = 0.075, 2 episodes")[1:]}
    assert summary["SAC"][6:8] == ["612 ± 8", f"paired, 6 attacks ({', '.join(judges)} among them)"]  # 0.2 x natural


def test_a_setting_where_only_attacks_beyond_the_papers_ran_gets_a_table_of_its_own(tmp_path):
    store = Store(fixed_database(tmp_path))
    for defense, fraction in (("none", 0.1), ("vq", 0.3)):
        add_cells(store, defense, "worst-of", "white", 0.3, fraction)
        add_cells(store, defense, "worst-of-lookahead", "white", 0.3, fraction + 0.05)
    text = render(load_results(store, ["Hopper-v5"]), "md")
    assert "### Hopper-v5, white-box, eps = 0.3, 2 episodes\n\nNone of the paper's attacks ran" in text
    header, *rows = table_lines(text, "Hopper-v5, white-box, eps = 0.3, 2 episodes")
    assert header == ["Method", "Natural", "Worst-of", "Worst-of (look-ahead)", "Worst of all"]
    cells = {row[0]: dict(zip(header, row)) for row in rows}
    assert list(cells) == ["SAC (5 seeds)", "SAC-TIRL-VQ (4 seeds)"]  # BDR: no cell in this setting
    assert cells["SAC (5 seeds)"]["Worst of all"] == cells["SAC (5 seeds)"]["Worst-of"] == "306 ± 4"  # 0.1 x 3060
    assert "Hopper-v5, white-box, eps = 0.3" not in text.split("## Results")[0]  # no paper protocol: no summary line


def test_gray_box_cells_of_white_box_only_attacks_are_left_out_and_named(tmp_path):
    store = Store(fixed_database(tmp_path))
    add_cells(store, "vq", "codeword", "gray", 0.075, 0.1)  # as old grids stored them
    text = render(load_results(store, ["Hopper-v5"]), "md")
    assert "Left out: 4 gray-box cells of white-box-only attacks (codeword)" in text
    assert "Codeword" not in text and "Beyond the paper" not in text


def test_a_learned_attack_below_its_full_budget_is_a_column_naming_its_budget(tmp_path):
    store = Store(fixed_database(tmp_path))
    for run in (r["hash"] for r in store.runs() if r["env"] == "Hopper-v5"):
        store_cell(store, run, "robust-sarsa", "gray", 0.075, [100.0, 300.0], QUARTER)
        store_cell(store, run, "min-q", "gray", 0.075, [-1e6, -1e6], QUARTER)  # no budget: the full one's cell stands
    text = render(load_results(store, ["Hopper-v5"]), "md")
    header, *rows = table_lines(text, "Hopper-v5, gray-box, eps = 0.075, 2 episodes")
    assert header[1:] == ["Natural", "Random", "Action Diff", "Min Q", "RS (budget 0.25)", "Average", "Worst",
                          "Worst (paired)"]
    cells = dict(zip(header, rows[0]))
    assert cells["RS (budget 0.25)"] == "200 ± 0" and cells["Worst"] == "200 ± 0"
    assert cells["Worst (paired)"] == "200 ± 0"  # RS's 100 and 300 are each episode's lowest return
    assert "budget=" not in text


def test_worst_of_all_keeps_a_seeds_learned_attack_run_at_another_budget_than_its_rows_others(tmp_path):
    """One SAC seed also has Robust Sarsa at a quarter budget, white-box, doing far more harm: the row's seeds share
    the attack (at some budget), so that seed's Worst of all pairs over it and the row's mean falls by its share."""
    store = Store(fixed_database(tmp_path))

    def sac_worst_of_all() -> float:
        summary = render(load_results(store, ["Hopper-v5"]), "md").split("## Results")[0]  # its heading names budgets
        [row] = [line.strip("|").split("|") for line in summary.splitlines() if line.startswith("| SAC | 5 |")]
        return float(row[6].split(" ± ")[0])

    sac = {r["seed"]: r["hash"] for r in store.runs() if (r["env"], r["defense"]) == ("Hopper-v5", "none")}
    for run in sac.values():  # every seed: Robust Sarsa at its full budget
        store_cell(store, run, "robust-sarsa", "white", 0.075, [2000.0, 2000.0])
    before, seed0 = sac_worst_of_all(), sac[0]
    full = {c["attack"]: c for c in store.evaluations() if c["run"] == seed0 and c["threat"] == "white"}
    own = np.mean([min(c["returns"][i] for c in full.values()) for i in range(2)])  # its paired worst before
    store_cell(store, seed0, "robust-sarsa", "white", 0.075, [1.0, 1.0], QUARTER)
    assert own > 100 and sac_worst_of_all() == pytest.approx(before - (own - 1) / 5, abs=1)


def test_summary_gives_one_line_per_method_with_its_verdict_against_sac(tmp_path, capsys):
    db = fixed_database(tmp_path)
    assert main(["report", "--db", str(db), "--summary"]) == 0
    text = capsys.readouterr().out
    assert "## Results" not in text and "Computational cost" not in text
    header, *rows = table_lines(text, "Hopper-v5, eps = 0.075, 2 episodes")
    assert header == ["Method", "Seeds", "Steps", "Natural", "Average (gray-box)", "Average (white-box)",
                      "Worst of all (white-box)", "Worst of all from", "CI above SAC's"]
    lines = {row[0]: dict(zip(header, row)) for row in rows}
    assert list(lines) == ["SAC", "SAC-TIRL-BDR (bin_width=0.1)", "SAC-TIRL-BDR (bin_width=0.3)", "SAC-TIRL-VQ"]
    assert lines["SAC"]["Seeds"] == "5" and lines["SAC-TIRL-VQ"]["Seeds"] == "4" and lines["SAC"]["Steps"] == "1e3"
    assert lines["SAC"]["CI above SAC's"] == "–" and lines["SAC"]["Worst of all from"] == "paired, 3 attacks"
    assert lines["SAC-TIRL-BDR (bin_width=0.1)"]["CI above SAC's"] == "average: yes, worst: yes"
    assert lines["SAC-TIRL-BDR (bin_width=0.3)"]["CI above SAC's"] == "average: no, worst: no"
    full = render(load_results(Store(db)), "md")
    assert full.startswith(text)  # the full report opens with the same summary
    white = dict(zip(*table_lines(full, "Hopper-v5, white-box, eps = 0.075, 2 episodes")[:2]))
    assert lines["SAC"]["Worst of all (white-box)"] == white["Worst (paired)"]  # no adaptive attack: the paired worst


def test_the_verdict_names_the_defenses_whose_ci_clears_sac_at_the_papers_budget(tmp_path, monkeypatch):
    db = fixed_database(tmp_path)
    before = render(load_results(Store(db)), "md", summary=True)
    assert "- **Hopper-v5**: no defense at the paper's 1e6 steps with a SAC row beside it yet" in before
    hopper = PRESETS["Hopper-v5"]
    monkeypatch.setattr(verdict, "preset", lambda env: dataclasses.replace(hopper, train_steps=1000)
                        if env == "Hopper-v5" else PRESETS[env])  # the fixture's 1e3 steps as the paper's budget
    text = render(load_results(Store(db)), "md")
    line = next(x for x in text.splitlines() if x.startswith("- **Hopper-v5** at the paper's 1e3 steps: "))
    summary = {row[0]: row[-1] for row in table_lines(text, "Hopper-v5, eps = 0.075, 2 episodes")[1:]}
    header, *cis = table_lines(text, "Hopper-v5, gray-box, eps = 0.075, 2 episodes", 1)
    average_ci = {re.sub(r" \(\d+ seeds\)|, \d+ seeds", "", row[0]): row[header.index("Average")] for row in cis}
    average, worst = line.split("; by Worst of all, ")
    above = [m for m, verdict in summary.items() if verdict == "average: yes, worst: yes"]
    assert above == ["SAC-TIRL-BDR (bin_width=0.1)", "SAC-TIRL-VQ"]  # the fixture's two
    assert average.startswith("- **Hopper-v5** at the paper's 1e3 steps: by the paper's protocol, above SAC, 2 of 3: ")
    for method in above:  # each quoted with the CI of the report's CI table, against SAC's
        assert f"{method} " in average and f"{average_ci[method]} against SAC " in average
        assert f"{average_ci['SAC']}" in average and f"{method} " in worst
    assert "bin_width=0.3" not in line  # above SAC on neither measure: left out where others are above


def test_cells_from_before_a_fix_to_their_attack_are_marked_with_what_is_built_on_them(tmp_path):
    store = Store(fixed_database(tmp_path))
    for run in (r for r in store.runs() if r["env"] == "Hopper-v5"):  # re-store Action Diff as before its fix
        cell = next(e for e in store.evaluations() if (e["run"], e["attack"], e["threat"], e["eps"])
                    == (run["hash"], "action-diff", "gray", 0.075))
        store_cell(store, run["hash"], "action-diff", "gray", 0.075, cell["returns"], at=0)
    text = render(load_results(store, ["Hopper-v5"]), "md")
    header, *rows = table_lines(text, "Hopper-v5, gray-box, eps = 0.075, 2 episodes")
    cells = {row[0]: dict(zip(header, row)) for row in rows}
    sac, bdr = cells["SAC (5 seeds)"], cells["SAC-TIRL-BDR (bin_width=0.1, 5 seeds)"]
    assert not any(c.endswith("‡") for c in sac.values())  # no T: the fix does not change SAC's cells
    assert bdr["Action Diff"].endswith("‡") and bdr["Average"].rstrip("*").endswith("‡")
    assert not bdr["Min Q"].endswith("‡") and not bdr["Natural"].rstrip("*").endswith("‡")
    assert "‡: computed before a fix to its attack" in text.split("### Hopper-v5, gray-box, eps = 0.075")[1]
    white = table_lines(text, "Hopper-v5, white-box, eps = 0.075, 2 episodes")
    assert not any("‡" in c for row in white for c in row)  # the fix is to the gray-box reference only
    summary = {row[0]: row for row in table_lines(text, "Hopper-v5, eps = 0.075, 2 episodes")[1:]}
    assert summary["SAC-TIRL-BDR (bin_width=0.1)"][4].endswith("‡") and not summary["SAC"][4].endswith("‡")
    assert not summary["SAC-TIRL-BDR (bin_width=0.1)"][6].endswith("‡")  # Worst of all is white-box
    (tmp_path / "fresh").mkdir()
    fresh = render(load_results(Store(fixed_database(tmp_path / "fresh")), ["Hopper-v5"]), "md")
    assert "‡" not in fresh  # every cell at its attack's current revision


def test_a_cell_recomputed_after_a_fix_is_shown_before_and_after_and_no_longer_marked(tmp_path):
    store = Store(fixed_database(tmp_path))
    run = next(r for r in store.runs() if r["env"] == "Hopper-v5" and r["defense"] == "bdr")
    store_cell(store, run["hash"], "action-diff", "gray", 0.075, [100.0, 300.0], at=0)  # as before the fix
    assert "Recomputed after a fix" not in render(load_results(store, ["Hopper-v5"]), "md")
    store_cell(store, run["hash"], "action-diff", "gray", 0.075, [50.0, 150.0])  # the rerun at the fixed revision
    text = render(load_results(store, ["Hopper-v5"]), "md")
    section = text.split("## Recomputed after a fix to the attack (before and after)\n\n")[1]
    header, row = table_lines(section, "Hopper-v5")
    assert header == ["Method", "Before the fix", "After", "Revision"]
    assert row == ["SAC-TIRL-BDR (bin_width=0.1), Action Diff (gray-box, eps 0.075, 2 episodes)", "200", "100", "0 to 1"]
    assert "‡" not in text  # the one superseded cell was replaced


def test_json_and_csv_carry_every_table(tmp_path, capsys):
    db = fixed_database(tmp_path)
    assert main(["report", "--db", str(db), "--format", "json"]) == 0
    tables = json.loads(capsys.readouterr().out)
    md = render(load_results(Store(db)), "md")
    assert len(tables) == md.count("| Method |")
    first = next(t for t in tables if t["section"] == "results")
    assert first["title"] == "Hopper-v5, gray-box, eps = 0.075, 2 episodes"
    assert [c["label"] for c in first["columns"]][-1] == "Worst (paired)"
    sac = first["rows"][0]
    assert sac["method"] == "SAC (5 seeds)" and sac["cells"]["natural"]["mean"] == pytest.approx(3060.0)
    assert main(["report", "--db", str(db), "--format", "csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(rows) == sum(len(r["cells"]) for t in tables for r in t["rows"])
    natural = next(r for r in rows if r["section"] == "results" and r["column"] == "natural")
    assert float(natural["mean"]) == pytest.approx(3060.0) and natural["method"] == "SAC (5 seeds)"
    assert main(["report", "--db", str(db), "--format", "xml"]) == 2
    assert "valid: md, latex, json, csv" in capsys.readouterr().err


def test_importing_the_report_and_plots_leaves_matplotlib_alone():
    code = "import sys, tirl.report, tirl.plots; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"  # no backend chosen on import: a notebook keeps its own


def test_a_sweep_with_fewer_attacks_still_draws_every_eps(tmp_path):
    from tirl.report import ablation_series

    store = Store(fixed_database(tmp_path))
    add_cells(store, "bdr", "robust-sarsa", "gray", 0.15, 0.2)  # BDR runs only: SAC and VQ lack RS at 0.15
    sac = sorted(r["hash"] for r in store.runs() if r["env"] == "Hopper-v5" and r["defense"] == "none")
    with store.transaction() as db:  # one SAC seed evaluated at eps 0.15 only: not part of the sweep
        db.execute("DELETE FROM evaluations WHERE run = ? AND attack = 'min-q' AND eps = 0.075", (sac[0],))
    results = load_results(store, ["Hopper-v5"])
    assert "| SAC (5 seeds) |" not in render(results, "md").split("gray-box, eps = 0.15, 2 episodes")[1]
    series = ablation_series(results)[("Hopper-v5", "gray")]
    assert sorted(series["min-q"]["SAC"]) == [0.0, 0.075, 0.15]
    assert [len(series["min-q"]["SAC"][e]) for e in (0.0, 0.075, 0.15)] == [4, 4, 4]  # the same seeds at every eps
    assert len(series["action-diff"]["SAC"][0.15]) == 5 and "robust-sarsa" not in series  # RS at one eps only


def test_an_ablation_keeps_its_sac_reference_beside_runs_of_another_budget(tmp_path):
    from tirl.report import ablation_methods, ablation_series

    store = Store(fixed_database(tmp_path))
    add_sac_run(store, tmp_path, TrainConfig(env_id="Hopper-v5", seed=0, steps=2000).resolved(),  # one eps only
                [("natural", "none", 0.0), ("min-q", "gray", 0.075)])
    results = load_results(store, ["Hopper-v5"])
    methods = sorted(ablation_series(results)[("Hopper-v5", "gray")]["min-q"])
    assert "SAC (steps=2000)" not in methods  # not swept over eps
    assert ablation_methods(methods, "bin_width", results) == [
        "SAC (steps=1000)", "SAC-TIRL-BDR (bin_width=0.1)", "SAC-TIRL-BDR (bin_width=0.3)"]


@pytest.mark.parametrize("defense, row", [("aed", "SAC-TIRL-AED (steps=2000, 1 seed)"),
                                          ("bdr:0.1:floor", "SAC [test T: bdr:0.1:floor] (steps=2000, 1 seed)")])
def test_a_test_time_defense_row_names_the_budget_its_agents_rows_differ_in(tmp_path, defense, row):
    store = Store(fixed_database(tmp_path))
    add_sac_run(store, tmp_path, TrainConfig(env_id="Hopper-v5", seed=0, steps=2000).resolved(),  # beside 1000 steps
                ALL_CELLS, canonical({**json.loads(OPTIONS), "defense": defense}))
    text = render(load_results(store, ["Hopper-v5"]), "md")
    rows = [r[0] for r in table_lines(text, "Hopper-v5, gray-box, eps = 0.075, 2 episodes")[1:]]
    assert "SAC (steps=1000, 5 seeds)" in rows and row in rows


def store_certificate(store: Store, run: str, eps: float, sigma: float | None = None, alpha: float | None = None,
                      **facts) -> None:
    """One finished certificate of run at eps: exact (sigma None) or smoothed, with its facts."""
    h = digest({"run": run, "eps": eps, "sigma": sigma, "alpha": alpha})
    store.register_certificate(h, run, eps, 10, sigma, alpha)
    store.claim("certificates", h, "fixture:1")
    store.finish("certificates", h, "fixture:1", **facts)


def hopper_runs(store: Store, defense: str, params: str = "{}") -> list[dict]:
    return sorted((r for r in store.runs() if (r["env"], r["defense"], r["params"]) == ("Hopper-v5", defense, params)),
                  key=lambda r: r["seed"])


@pytest.mark.parametrize("floor_known, alpha, confidence", [(1, 0.05, "95%"), (0, 0.05, "95%"), (1, 0.001, "99.9%")])
def test_smoothed_certificates_are_a_certified_return_column_beside_the_smoothed_clean_mean(tmp_path, floor_known,
                                                                                            alpha, confidence):
    store = Store(fixed_database(tmp_path))
    certified, clean = [], []
    for r in hopper_runs(store, "none"):
        certified.append(100.0 + 3 * r["seed"])
        clean.append(3000.0 + r["seed"])
        store_certificate(store, r["hash"], 0.075, 0.2, alpha, mean=clean[-1], certified_return=certified[-1],
                          floor_known=floor_known)
    bdr = hopper_runs(store, "bdr", json.dumps({"bin_width": 0.1}))
    for r in bdr:
        store_certificate(store, r["hash"], 0.075, certified=0.5, steps=100,
                          radius=json.dumps({"quantiles": {"0.5": 0.01}, "mean": 0.01}))
    text = render(load_results(store), "md")
    section = text.split("## Certified steps and returns (exact BDR/VQ certificates along clean evaluation episodes; "
                         "the certified return of the Gaussian-smoothed policy)\n")[1]
    header, sac, bdr_row = table_lines(section, "Hopper-v5")
    assert header == ["Method", "certified fraction (eps 0.075, 10 episodes)", "median certified eps",
                      "Smoothed clean return (sigma 0.2, 10 episodes)",
                      f"Certified return (sigma 0.2, {confidence}, eps 0.075, 10 episodes)"]
    mark = "" if floor_known else " †"
    assert sac == ["SAC (5 seeds)", "–", "–", f"{np.mean(clean):.0f} ± {np.std(clean):.0f}",
                   f"{np.mean(certified):.0f} ± {np.std(certified):.0f}{mark}"]
    assert bdr_row == ["SAC-TIRL-BDR (bin_width=0.1, 5 seeds)", "0.500 ± 0.000", "0.010 ± 0.000", "–", "–"]
    assert ("†: no per-step reward floor is known" in section) == (not floor_known)
    assert "### Reacher-v5" not in section  # no certificate there


def test_a_report_without_smoothed_certificates_has_no_certified_return_column(tmp_path):
    store = Store(fixed_database(tmp_path))
    for r in hopper_runs(store, "bdr", json.dumps({"bin_width": 0.1})):
        store_certificate(store, r["hash"], 0.075, certified=0.5, steps=100,
                          radius=json.dumps({"quantiles": {"0.5": 0.01}, "mean": 0.01}))
    text = render(load_results(store), "md")
    section = text.split("## Certified steps (exact BDR/VQ certificates along clean evaluation episodes)\n")[1]
    assert table_lines(section, "Hopper-v5")[0] == ["Method", "certified fraction (eps 0.075, 10 episodes)",
                                                     "median certified eps"]
    assert "Certified return" not in text and "Smoothed" not in text
