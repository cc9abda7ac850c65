"""Reliability: kills and full disks lose nothing; results are deterministic, traceable and streamed."""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import signal
import subprocess
import sys
import time
import tracemalloc
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tirl import checkpoint
from tirl import evaluation
from tirl.agent.sac import SAC
from tirl.attacks import ATTACKS, AttackContext, Victim, attack_class, make_attack
from tirl.attacks.base import BUDGET_TOL
from tirl.checkpoint import load_torch, read_json, verify_manifest
from tirl.cli import main
from tirl.envs import make_env
from tirl.evaluation import EvalSettings, evaluate
from tirl.normalizer import Normalizer
from tirl.run import RunDir, TrainConfig
from tirl.train import start
from tirl.transforms import BDR, VQ

from conftest import same_state, untrained_run

TINY = ["--env", "InvertedPendulum-v5", "--warmup", "500", "--eval-every", "1000000", "--threads", "1",
        "--no-progress"]


def latest_step(run: Path) -> int:
    pointer = run / "checkpoints" / "latest.json"
    return read_json(pointer)["step"] if pointer.exists() else 0


def wait_until(condition, limit_s: float = 900.0) -> bool:
    """Poll condition() until it holds or a generous limit passes (a loaded machine can be very slow)."""
    deadline = time.monotonic() + limit_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.2)
    return True


# Reacher-v5 episodes last exactly 50 steps: checkpoints every 500 steps fall on episode boundaries, so the
# run resumed after the kill (which starts a fresh episode) must end bitwise where an uninterrupted run does.
KILLED = ["--env", "Reacher-v5", "--warmup", "500", "--eval-every", "1000000",
          "--threads", "1", "--no-progress", "--steps", "2000", "--checkpoint-every", "500"]


@pytest.mark.usefixtures("one_thread")
def test_sigkill_during_training_then_resume_finishes(tmp_path: Path) -> None:
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "tirl.cli", "train", *KILLED, "--out", str(run)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        assert wait_until(lambda: latest_step(run) >= 1000 or proc.poll() is not None), "no checkpoint at 1000"
        assert proc.poll() is None, f"training ended before it could be killed: {proc.stderr.read().decode()[-500:]}"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    killed_at = latest_step(run)
    assert 1000 <= killed_at < 2000 and proc.returncode == -signal.SIGKILL
    verify_manifest(RunDir(run).latest())  # the newest checkpoint on disk is complete
    assert main(["train", "--resume", str(run), "--no-progress", "--threads", "1"]) == 0
    assert latest_step(run) == 2000
    verify_manifest(RunDir(run).latest())
    assert len(list((run / "checkpoints").glob("step_*"))) == 1
    start(RunDir(run).config(), tmp_path / "uninterrupted", progress=False).train()
    resumed, uninterrupted = (RunDir(r).latest() for r in (run, tmp_path / "uninterrupted"))
    same_state(load_torch(resumed / "agent.pt"), load_torch(uninterrupted / "agent.pt"))  # weights, Adam, RNG, ...
    with np.load(resumed / "replay.npz") as a, np.load(uninterrupted / "replay.npz") as b:
        same_state(dict(a), dict(b))


def test_disk_full_while_saving_keeps_the_last_checkpoint(tmp_path: Path, monkeypatch, capsys) -> None:
    run = tmp_path / "run"
    assert main(["train", *TINY, "--steps", "1000", "--checkpoint-every", "500", "--out", str(run)]) == 0
    before = {p: p.read_bytes() for p in RunDir(run).latest().iterdir()}

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    # only tirl's writes hit the full disk (TensorBoard's writer thread would hang on a failing fsync)
    monkeypatch.setattr(checkpoint, "os", SimpleNamespace(fdopen=os.fdopen, replace=os.replace, fsync=full))
    assert main(["train", "--resume", str(run), "--steps", "1500", "--no-progress", "--threads", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "disk full" in err and len(err.splitlines()) == 1
    assert latest_step(run) == 1000
    assert {p: p.read_bytes() for p in RunDir(run).latest().iterdir()} == before
    assert not list(run.rglob("*.tmp"))
    monkeypatch.undo()
    assert main(["train", "--resume", str(run), "--steps", "1500", "--no-progress", "--threads", "1"]) == 0
    assert latest_step(run) == 1500


@pytest.mark.usefixtures("one_thread")
def test_same_config_and_seed_give_bit_identical_training_and_evaluation(tmp_path: Path) -> None:
    config = TrainConfig(env_id="InvertedPendulum-v5", defense="vq", codebook_size=64, steps=800, warmup_steps=500,
                         seed=7, eval_every=800, eval_episodes=2, checkpoint_every=800)
    runs = [tmp_path / "a", tmp_path / "b"]
    for run in runs:
        start(config, run, progress=False).train()
    states = [load_torch(RunDir(run).latest() / "agent.pt")["model"] for run in runs]
    assert states[0].keys() == states[1].keys()
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
    settings = EvalSettings(attacks=("random", "min-q"), eps=0.3, threats=("white",), episodes=3, max_steps=40)
    results = [[dataclasses.replace(arm, wall_s=0.0) for ev in evaluate([run], settings) for arm in (ev.natural, *ev.arms)]
               for run in runs]
    assert results[0] == results[1]


def test_every_result_records_versions_and_git_revision(tmp_path: Path) -> None:
    run = untrained_run(tmp_path / "run")
    evaluate([run], EvalSettings(attacks=("random",), eps=0.1, episodes=1, max_steps=5))
    record = read_json(run / "evals" / "random-gray-eps0.1.json")["provenance"]
    assert record["packages"]["torch"] == torch.__version__
    assert record["packages"]["gymnasium"] and "git" in record


@pytest.mark.usefixtures("one_thread")
def test_a_10000_episode_evaluation_streams_in_bounded_waves(tmp_path: Path, monkeypatch) -> None:
    run = untrained_run(tmp_path / "run")
    made = []
    monkeypatch.setattr(evaluation, "make_env", lambda env_id, **kw: made.append(env_id) or make_env(env_id, **kw))
    tracemalloc.start()
    [ev] = evaluate([run], EvalSettings(attacks=(), episodes=10_000, max_steps=2))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert len(made) == evaluation.WAVE
    assert len(ev.natural.returns) == 10_000 and set(ev.natural.lengths) <= {1, 2}
    assert ev.natural.seeds == list(range(ev.natural.seeds[0], ev.natural.seeds[0] + 10_000))
    assert peak < 64 * 2**20


def budget_victim(name: str, threat: str) -> Victim:
    """An untrained pendulum agent behind the transform the attack needs (BDR where any T will do)."""
    torch.manual_seed(0)
    transform = VQ(256, 4) if name in ("codeword",) else BDR(0.05)
    if isinstance(transform, VQ):
        transform.codebook.copy_(torch.randn(256, 4, generator=torch.Generator().manual_seed(3)))
    agent = SAC(4, 1, transform).requires_grad_(False)
    return Victim(agent.actor, agent.critic, agent.transform, threat)


def budget_states() -> tuple[torch.Tensor, Normalizer]:
    """Random states, real ones from pendulum play (standardized by their own statistics), and extremes."""
    env, normalizer, real = make_env("InvertedPendulum-v5"), Normalizer(4), []
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    while len(real) < 600:
        obs, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        real.append(obs)
        if term or trunc:
            obs, _ = env.reset(seed=len(real))
    normalizer.update(np.array(real))
    normalizer.freeze()
    g = torch.Generator().manual_seed(1)
    extremes = 50.0 * torch.sign(torch.randn(100, 4, generator=g))  # far outside anything seen: 50 std
    s = torch.cat([3 * torch.randn(500, 4, generator=g), torch.as_tensor(normalizer(np.array(real))), extremes])
    return s.float(), normalizer


BUDGET_CASES = [(name, threat) for name in sorted(ATTACKS) for threat in attack_class(name).threats]
# shorter PGD runs, searches and look-ahead rollouts: the eps check does not depend on them (the defaults take
# ~30 s here, their components are checked at their defaults)
SHORT_WORST_OF = {"pgd_steps": 10, "search_iterations": 2, "flip_beam": 1}
BUDGET_OPTIONS = {"worst-of": SHORT_WORST_OF, "worst-of-lookahead": {**SHORT_WORST_OF, "horizon": 2},
                  "worst-of-rollout": {**SHORT_WORST_OF, "horizon": 2}}


@pytest.mark.usefixtures("one_thread")
@pytest.mark.parametrize("name, threat", BUDGET_CASES)
def test_every_attack_keeps_the_budget_on_random_real_and_extreme_states(name: str, threat: str) -> None:
    s, normalizer = budget_states()
    victim = budget_victim(name, threat)
    assert torch.equal(make_attack(name, 0.0)(victim, s), s)  # eps = 0: exactly the clean state
    attack = make_attack(name, 0.3, **BUDGET_OPTIONS.get(name, {}))
    attack.prepare(victim, AttackContext("InvertedPendulum-v5", normalizer, cache_dir=None, budget=0.01))
    attack.reset(len(s))
    raw, perturb = [], attack.perturb
    attack.perturb = lambda v, x: raw.append(perturb(v, x)) or raw[-1]  # the attack itself, before the check
    attack(victim, s)  # the base class raises BudgetViolation outside the ball
    assert len(raw) == 1 and float((raw[0] - s).abs().max()) <= 0.3 + BUDGET_TOL


def foreign_dims_run(path: Path) -> Path:
    """A run whose config names Hopper-v5 but whose checkpoint holds pendulum-sized weights."""
    untrained_run(path)
    config = read_json(path / "config.json")
    (path / "config.json").write_text(json.dumps({**config, "env_id": "Hopper-v5"}))
    return path


def bad_grid(path: Path) -> Path:
    path.write_text("name: bad\nenvs: [InvertedPendulum-v5]\ndefenses: {none: {}}\nseeds: [0]\nwarp_speed: 9\n")
    return path


# The README's bad-input table, one row each: (what, how to build the argv in tmp_path, expected message).
BAD_INPUT = [
    ("unknown env", lambda d: ["train", "--env", "Foo-v5", "--out", str(d / "new")], "unknown environment"),
    ("unknown defense", lambda d: ["train", "--defense", "jpeg", "--out", str(d / "new")], "unknown defense"),
    ("VQ K < 1", lambda d: ["train", "--defense", "vq", "--codebook-size", "0", "--out", str(d / "new")],
     "--codebook-size must be >= 1"),
    ("unknown device", lambda d: ["train", "--device", "gpu", "--out", str(d / "new")], "unknown --device 'gpu'"),
    ("unknown attack", lambda d: ["evaluate", str(untrained_run(d / "r")), "--attacks", "fgsm"], "unknown attack"),
    ("negative eps", lambda d: ["evaluate", str(untrained_run(d / "r")), "--eps", "-1"], "--eps must be"),
    ("NaN eps", lambda d: ["evaluate", str(untrained_run(d / "r")), "--eps", "nan"], "--eps must be"),
    ("no episodes", lambda d: ["evaluate", str(untrained_run(d / "r")), "--episodes", "0"], "--episodes must be >= 1"),
    ("not a run", lambda d: ["evaluate", str(d)], "not a tirl run directory"),
    ("wrong-dimension checkpoint", lambda d: ["evaluate", str(foreign_dims_run(d / "r"))], "does not match Hopper-v5"),
    ("missing normalizer", lambda d: ["evaluate", str(untrained_run(d / "r", normalizer=False))], "no normalizer"),
    ("unreadable results database", lambda d: ["report", "--db", str(d / "README.md")], "results database"),
    ("grid file with an unknown key", lambda d: ["grid", "run", str(bad_grid(d / "g.yaml")), "--db", str(d / "g.db")],
     "unknown key 'warp_speed'"),
]


def snapshot(root: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("what, argv, message", BAD_INPUT, ids=[row[0] for row in BAD_INPUT])
def test_bad_input_is_one_line_exit_2_and_damages_nothing(tmp_path: Path, capsys, what: str, argv, message: str) -> None:
    (tmp_path / "README.md").write_text("not a database, and it must survive")
    args = argv(tmp_path)
    before = snapshot(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tirl: error: ") and message in err and len(err.splitlines()) == 1, err
    assert snapshot(tmp_path) == before
    assert not (tmp_path / "new").exists() and not (tmp_path / "g.db").exists()


def test_eps_far_beyond_the_state_scale_warns_and_runs(tmp_path: Path, capsys) -> None:
    run = untrained_run(tmp_path / "r")
    args = ["evaluate", str(run), "--eps", "5", "--attacks", "random", "--episodes", "1", "--max-steps", "3"]
    assert main(args) == 0
    assert "tirl: warning: --eps 5 is larger than 3 std" in capsys.readouterr().err


def test_a_codebook_larger_than_the_states_seen_starts_from_repeats_that_restart(tmp_path: Path) -> None:
    seen = torch.randn(10, 4, generator=torch.Generator().manual_seed(0))
    vq = VQ(100, 4, restart_every=1)
    vq.initialize(seen)
    assert all(any(torch.equal(c, s) for s in seen) for c in vq.codebook)  # documented: K draws with repeats
    batch = torch.randn(256, 4, generator=torch.Generator().manual_seed(1))
    vq.learn(batch)
    assert len(torch.unique(vq.codebook, dim=0)) > 10  # the unused repeats restarted onto new states


def test_a_reader_that_goes_away_ends_the_command_quietly(tmp_path: Path, monkeypatch, capsys) -> None:
    class ClosedPipe:  # what `tirl grid status ... | head` leaves stdout as once head has exited
        def __init__(self) -> None:
            self.fd = os.open(tmp_path / "stdout", os.O_WRONLY | os.O_CREAT)

        def write(self, text: str) -> int:
            raise BrokenPipeError(errno.EPIPE, "Broken pipe")

        def fileno(self) -> int:
            return self.fd

        def flush(self) -> None:
            pass

    grid = Path(__file__).parents[1] / "grids" / "tiny.yaml"
    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    assert main(["grid", "status", str(grid), "--db", str(tmp_path / "t.db")]) == 141
    assert capsys.readouterr().err == ""


def test_a_mujoco_warning_shows_once_not_once_per_environment(capfd) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        for _ in range(3):  # HalfCheetah-v5's XML uses a deprecated compiler attribute
            make_env("HalfCheetah-v5").close()
    assert [str(w.message) for w in caught if "MuJoCo: " in str(w.message)] == [
        next(str(w.message) for w in caught if "settotalmass" in str(w.message))]
    assert "settotalmass" not in capfd.readouterr().err
