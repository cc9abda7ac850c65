"""`tirl report` on a fixed database matches the committed golden files; plots are written.

Set TIRL_UPDATE_GOLDEN=1 to rewrite tests/golden/report.{md,tex} after an intended change.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from tirl.cli import main
from tirl.experiments.grid import digest
from tirl.experiments.store import Store, canonical
from tirl.report import curve_label, load_results, render, training_curves
from tirl.run import TrainConfig

GOLDEN = Path(__file__).parent / "golden"
OPTIONS = canonical({"seed": 12345, "max_steps": None, "budget": 1.0, "attack_options": {}})
ATTACK_DROP = {"random": 0.9, "action-diff": 0.5, "min-q": 0.4}
METHODS = [("none", {}, 1.0), ("bdr", {"bin_width": 0.1}, 1.1), ("bdr", {"bin_width": 0.3}, 0.8),
           ("vq", {}, 1.05)]


def fixed_database(tmp: Path) -> Path:
    """Hopper runs of four methods (3 seeds; 2 for VQ) at two eps, and one Reacher method: fixed numbers."""
    store = Store(tmp / "fixed.db")
    for env, methods, base in (("Hopper-v5", METHODS, 3000.0), ("Reacher-v5", METHODS[:1], -5.0)):
        for m, (defense, params, scale) in enumerate(methods):
            for seed in range(2 if defense == "vq" else 3):
                config = TrainConfig(env_id=env, defense=defense, seed=seed, steps=1000, **params).resolved()
                h = digest(config.to_json())
                run_dir = tmp / "runs" / h
                run_dir.mkdir(parents=True)
                (run_dir / "evals.jsonl").write_text("".join(
                    json.dumps({"step": step, "mean": base * scale * step / 1000 + seed, "returns": []}) + "\n"
                    for step in (500, 1000)))
                store.register_run({"hash": h, "env": env, "defense": defense, "params": json.dumps(params),
                                    "seed": seed, "config": canonical(config.to_json()), "run_dir": str(run_dir)})
                store.claim("runs", h, "fixture:1")
                store.finish("runs", h, "fixture:1", steps=1000, wall_s=10.0, steps_per_s=50.0 + 5 * m + seed)
                natural = base * scale * (1 + 0.01 * seed)
                cells = [("natural", "none", 0.0, natural)] + [
                    (attack, "gray", eps, natural - abs(natural) * (1 - drop * (1 - eps) * (1 + 0.1 * (m == 1))))
                    for attack, drop in ATTACK_DROP.items() for eps in (0.075, 0.15)]
                for i, (attack, threat, eps, mean) in enumerate(cells):
                    store.upsert_evaluation({
                        "run": h, "attack": attack, "eps": eps, "threat": threat, "episodes": 2, "options": OPTIONS,
                        "returns": [mean - 10.0, mean + 10.0], "lengths": [1000, 1000], "mean": mean,
                        "action_diff": 0.1, "unchanged": 0.5, "wall_s": 2.0 + seed + i, "prepare_s": 0.0})
    return tmp / "fixed.db"


def add_sac_run(store: Store, tmp: Path, config: TrainConfig, cells: list[tuple[str, str, float]],
                options: str = OPTIONS) -> None:
    """Store one more finished Hopper SAC run of `config` whose every (attack, threat, eps) cell returns 3500."""
    h = digest(config.to_json())
    store.register_run({"hash": h, "env": "Hopper-v5", "defense": "none", "params": "{}", "seed": config.seed,
                        "config": canonical(config.to_json()), "run_dir": str(tmp / "runs" / h)})
    store.claim("runs", h, "fixture:1")
    store.finish("runs", h, "fixture:1", steps=config.steps, wall_s=20.0, steps_per_s=50.0)
    for attack, threat, eps in cells:
        store.upsert_evaluation({"run": h, "attack": attack, "eps": eps, "threat": threat, "episodes": 2,
                                 "options": options, "returns": [3500.0] * 2, "lengths": [1000, 1000], "mean": 3500.0,
                                 "action_diff": 0.1, "unchanged": 0.5, "wall_s": 1.0, "prepare_s": 0.0})


ALL_CELLS = [("natural", "none", 0.0)] + [(a, "gray", 0.075) for a in ATTACK_DROP]


@pytest.mark.parametrize("fmt, name", [("md", "report.md"), ("latex", "report.tex")])
def test_report_matches_golden(tmp_path, capsys, fmt, name):
    db = fixed_database(tmp_path)
    assert main(["report", "--db", str(db), "--format", fmt]) == 0
    text = capsys.readouterr().out
    golden = GOLDEN / name
    if os.environ.get("TIRL_UPDATE_GOLDEN"):
        golden.write_text(text)
    assert text == golden.read_text()


def test_report_content_follows_the_paper_rules(tmp_path):
    text = render(load_results(Store(fixed_database(tmp_path)), ["Hopper-v5"]), "md")
    assert "Reacher" not in text
    table = text.split("### Hopper-v5, gray-box, eps = 0.075, 2 episodes; budget=1.0\n\n")[1].split("\n\n")[0].splitlines()
    assert table[0] == "| Method | Natural | Random | Action Diff | Min Q | Average | Worst |"
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in table[2:]]
    rows = [row[0] for row in cells]
    assert rows == ["SAC (3 seeds)", "SAC-TIRL-BDR (bin_width=0.1, 3 seeds)", "SAC-TIRL-BDR (bin_width=0.3, 3 seeds)",
                    "SAC-TIRL-VQ (2 seeds)"]
    sac, bdr = cells[0], cells[1]
    assert sac[1] == "3030 ± 24"  # natural: seeds 3000, 3030, 3060; std with ddof=0
    assert sac[6] == sac[4] and sac[4] != sac[5]  # Worst = Min Q, the lowest attack
    assert bdr[1] == "**3333 ± 27**" and not sac[1].startswith("**")  # 3030 < 0.95 * 3333


def test_report_writes_plots(tmp_path):
    db = fixed_database(tmp_path)
    assert main(["report", "--db", str(db), "--out", str(tmp_path / "out")]) == 0
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["ablation-Hopper-v5-bin_width-gray.png", "report.md", "training-Hopper-v5.png",
                     "training-Reacher-v5.png"]
    assert all((tmp_path / "out" / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names if n.endswith(".png"))


def test_training_curves_name_the_seeds_whose_run_directory_is_at_hand(tmp_path):
    results = load_results(Store(fixed_database(tmp_path)), ["Hopper-v5"])
    sac = sorted((r for r in results.runs.values() if r["method"] == "SAC"), key=lambda r: r["seed"])
    (Path(sac[0]["run_dir"]) / "evals.jsonl").unlink()  # as on a machine without that run's directory
    points = training_curves(results)["Hopper-v5"]["SAC"]
    assert {step: sorted(v) for step, v in points.items()} == {500: [1501.0, 1502.0], 1000: [3001.0, 3002.0]}
    assert curve_label("SAC", points) == "SAC (2 seeds)"  # the tables average 3
    assert curve_label("SAC-TIRL-VQ", training_curves(results)["Hopper-v5"]["SAC-TIRL-VQ"]) == "SAC-TIRL-VQ (2 seeds)"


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
    table = text.split("### Hopper-v5, gray-box, eps = 0.075, 2 episodes; budget=1.0\n\n")[1].split("\n\n")[0]
    assert "| SAC (2 seeds) | 3045 ± 15 |" in table  # natural of seeds 1 and 2: 3030, 3060
    assert "SAC-TIRL-VQ (1 seed)" in table  # VQ has seeds 0 and 1 only
    assert main(["report", "--db", str(db), "--env", "Reacher-v5", "--seed", "2", "--seed", "3"]) == 2
    assert "no finished runs with seed 3" in capsys.readouterr().err


def test_an_unknown_seed_is_a_usage_error_naming_the_present_ones(tmp_path, capsys):
    assert main(["report", "--db", str(fixed_database(tmp_path)), "--env", "Hopper-v5", "--seed", "7"]) == 2
    err = capsys.readouterr().err
    assert "no finished runs with seed 7" in err and "of Hopper-v5; present: 0, 1, 2" in err


def test_paper_table_is_quoted_under_ours_for_the_same_setting(tmp_path):
    store = Store(tmp_path / "ip.db")
    config = TrainConfig(env_id="InvertedPendulum-v5", steps=1000).resolved()
    h = digest(config.to_json())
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
                                 "action_diff": 0.1, "unchanged": 0.5, "wall_s": 1.0, "prepare_s": 0.0})
    text = render(load_results(store), "md", paper=True)
    ours, theirs = text.split("eps = 0.3, 2 episodes; budget=1.0\n")[1].split("The paper, Table 2 (gray-box)")[:2]
    assert "| SAC (1 seed) | **1000** | **400** | **700** | **400** |" in ours  # no std over one seed
    assert theirs.split("\n\n")[0].endswith("its numbers, not ours; its Average and Worst over all its attacks):")
    quoted = theirs.split("\n\n")[1].splitlines()
    assert quoted[0] == "| Method | Natural | Min Q | Average | Worst |"
    assert quoted[2] == "| SAC | **1000 ± 0** | 736 ± 317 | 594 | 89 |"  # Average and Worst over all six columns
    assert "attack_options={'steps': 50}, budget=1.0" in text  # that table is there, unquoted
    assert len(quoted) == 2 + 5 and "Table 3" not in text and text.count("The paper") == 1  # not at eps 0.2
    assert "The paper" not in render(load_results(store), "md")
    assert "bootstrap CI" not in text  # one seed per row: no CI table to show


def test_cost_table_leaves_out_evaluations_with_stronger_attack_settings(tmp_path):
    store = Store(fixed_database(tmp_path))
    before = render(load_results(store), "md").split("## Computational cost")[1]
    run = next(r["hash"] for r in store.runs() if r["env"] == "Hopper-v5")
    stronger = canonical({**json.loads(OPTIONS), "attack_options": {"steps": 50}})
    for attack, threat, eps in (("natural", "none", 0.0), ("min-q", "gray", 0.075)):
        store.upsert_evaluation({"run": run, "attack": attack, "eps": eps, "threat": threat, "episodes": 2,
                                 "options": stronger, "returns": [0.0, 0.0], "lengths": [10, 10], "mean": 0.0,
                                 "action_diff": 0.1, "unchanged": 0.5, "wall_s": 1e6, "prepare_s": 0.0})
    text = render(load_results(store), "md")
    assert "attack_options={'steps': 50}" in text  # its return table is there
    assert text.split("## Computational cost")[1] == before  # its cost is not averaged into Min Q's


def test_a_run_missing_an_attack_stays_out_of_that_table(tmp_path):
    store = Store(fixed_database(tmp_path))
    vq = next(r["hash"] for r in store.runs() if r["defense"] == "vq" and r["seed"] == 0)
    with store.transaction() as db:  # as if the grid stopped before this run's Min Q job
        db.execute("DELETE FROM evaluations WHERE run = ? AND attack = 'min-q' AND eps = 0.075", (vq,))
    text = render(load_results(store, ["Hopper-v5"]), "md")
    low, high = text.split("eps = 0.075, 2 episodes")[1].split("eps = 0.15, 2 episodes")
    assert "| SAC-TIRL-VQ (1 seed) |" in low and "| SAC-TIRL-VQ (2 seeds) |" in high


def test_a_run_that_predates_a_config_key_shares_its_methods_row(tmp_path):
    store = Store(fixed_database(tmp_path))
    old = next(r for r in store.runs() if r["defense"] == "none" and r["seed"] == 0)
    config = json.loads(old["config"])
    del config["precision"]  # as stored by runs made before the key existed
    with store.transaction() as db:
        db.execute("UPDATE runs SET config = ? WHERE hash = ?", (canonical(config), old["hash"]))
    text = render(load_results(store, ["Hopper-v5"]), "md")
    assert "| SAC (3 seeds) |" in text and "precision" not in text


def test_a_row_label_names_a_departure_from_the_defaults_not_the_default(tmp_path):
    store = Store(fixed_database(tmp_path))
    add_sac_run(store, tmp_path, TrainConfig(env_id="Hopper-v5", seed=0, steps=1000, action_range="unit").resolved(),
                ALL_CELLS)
    text = render(load_results(store, ["Hopper-v5"]), "md").split("eps = 0.15")[0]
    rows = [line.split(" | ")[0] for line in text.splitlines() if line.startswith("| SAC ")]
    assert set(rows) == {"| SAC (3 seeds)", "| SAC (action_range=unit, 1 seed)"}


def add_cells(store: Store, defense: str, attack: str, threat: str, eps: float, fraction: float) -> None:
    """Store `attack` cells for every Hopper run of `defense`: each run's natural return times fraction."""
    for run in (r for r in store.runs() if r["env"] == "Hopper-v5" and r["defense"] == defense):
        natural = next(e["mean"] for e in store.evaluations() if e["run"] == run["hash"] and e["attack"] == "natural")
        store.upsert_evaluation({"run": run["hash"], "attack": attack, "eps": eps, "threat": threat, "episodes": 2,
                                 "options": OPTIONS, "returns": [natural * fraction] * 2, "lengths": [1000, 1000],
                                 "mean": natural * fraction, "action_diff": 0.1, "unchanged": 0.5, "wall_s": 1.0,
                                 "prepare_s": 0.0})


def test_adaptive_attacks_get_their_own_table_beside_the_papers_worst(tmp_path):
    store = Store(fixed_database(tmp_path))
    add_cells(store, "vq", "codeword", "gray", 0.075, 0.1)  # far below every gradient attack: masking found
    add_cells(store, "none", "random-search", "gray", 0.075, 0.99)  # weaker than Min Q: Worst of all = Worst
    text = render(load_results(store, ["Hopper-v5"]), "md")
    low = text.split("eps = 0.075, 2 episodes")[1].split("eps = 0.15, 2 episodes")[0]
    main_table, adaptive = low.split("Adaptive attacks")
    assert "| SAC (3 seeds) |" in main_table and "Codeword" not in main_table  # SAC lacks codeword: still a row
    lines = adaptive.split("\n\n")[1].splitlines()
    assert lines[0] == "| Method | Codeword | Random search | Worst | Worst of all |"
    sac, vq = ([c.strip() for c in line.strip("|").split("|")] for line in lines[2:])
    assert sac[0] == "SAC (3 seeds)" and sac[1] == "–" and sac[4].strip("*") == sac[3].strip("*")
    assert vq[0] == "SAC-TIRL-VQ (2 seeds)" and vq[4].strip("*") == vq[1].strip("*") != vq[3].strip("*")
    assert text.count("Adaptive attacks") == 1  # none at eps 0.15


def test_a_sweep_with_fewer_attacks_still_draws_every_eps(tmp_path):
    from tirl.report import ablation_series

    store = Store(fixed_database(tmp_path))
    add_cells(store, "bdr", "robust-sarsa", "gray", 0.15, 0.2)  # BDR runs only: SAC and VQ lack RS at 0.15
    sac = sorted(r["hash"] for r in store.runs() if r["env"] == "Hopper-v5" and r["defense"] == "none")
    with store.transaction() as db:  # one SAC seed evaluated at eps 0.15 only: not part of the sweep
        db.execute("DELETE FROM evaluations WHERE run = ? AND attack = 'min-q' AND eps = 0.075", (sac[0],))
    results = load_results(store, ["Hopper-v5"])
    assert "| SAC (3 seeds) |" not in render(results, "md").split("eps = 0.15, 2 episodes")[1]
    series = ablation_series(results)[("Hopper-v5", "gray")]
    assert sorted(series["min-q"]["SAC"]) == [0.0, 0.075, 0.15]
    assert [len(series["min-q"]["SAC"][e]) for e in (0.0, 0.075, 0.15)] == [2, 2, 2]  # the same seeds at every eps
    assert len(series["action-diff"]["SAC"][0.15]) == 3 and "robust-sarsa" not in series  # RS at one eps only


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
    text = render(load_results(store, ["Hopper-v5"]), "md").split("eps = 0.15")[0]
    rows = [line.split(" | ")[0] for line in text.splitlines() if line.startswith("| SAC")]
    assert "| SAC (steps=1000, 3 seeds)" in rows and f"| {row}" in rows
