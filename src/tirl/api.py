"""The Python API: load a trained or exported agent, act with it, and evaluate it under attacks.

    import tirl
    agent = tirl.load("agents/Hopper-v5/vq")      # a run directory or an exported agent
    action = agent.predict(obs)                    # raw observation in, env action out (T applied)
    res = tirl.evaluate(agent, attacks=["min-q", "worst-of"], eps=0.075, episodes=10)
    print(res.table())                             # the table `tirl evaluate` prints; res.to_json(), res.to_pandas()

Evaluation is tirl.evaluation's (paired episodes, batched attacks, the paper's aggregation); this module
only decides where it writes. `tirl evaluate` writes each run's arms under output_dir(run): the run
itself, or a per-user cache for an exported or read-only agent (tirl.run.output_dir), so evaluating
never changes a shipped agent. `evaluate` here writes no result files unless given `out`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import torch

from tirl.agent.sac import SAC
from tirl.attacks import PAPER_ATTACKS, attack_class
from tirl.attacks.base import THREATS
from tirl.errors import UsageError
from tirl.evaluation import (EvalSettings, Log, MethodSummary, RunEvaluation, Subject, aggregate, attacked_arm,
                           group_key, load_run, save_arm, summary_json, validate)
from tirl.envs import make_env
from tirl.normalizer import Normalizer
from tirl.presets import preset
from tirl.run import TrainConfig, method_name, output_dir, prepare_output
from tirl.table import LABELS, summary_tables
from tirl.train import EVAL_SEED
from tirl.transforms import Transform


@dataclass
class Agent:
    """A trained agent as evaluation sees it: SAC networks, frozen normalizer, config and test-time T."""

    path: Path
    sac: SAC
    normalizer: Normalizer
    config: TrainConfig
    transform: Transform
    defense: str | None = None  # the test-time T if not the agent's own (aed, vaed, a denoiser path, a T spec)

    @property
    def env_id(self) -> str:
        return self.config.env_id

    @property
    def method(self) -> str:
        """The paper's row label (SAC, SAC-TIRL-VQ, ...)."""
        return method_name(self.config, self.defense)

    @torch.no_grad()
    def predict(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action tanh(mu(T(s))) for raw observations (D,) or (B, D), s the standardized
        observation, in the environment's own action bounds (as gymnasium.make(env_id) takes it)."""
        obs = np.asarray(obs, dtype=np.float64)
        s = torch.as_tensor(self.normalizer(obs.reshape(-1, obs.shape[-1])), dtype=torch.float32,
                            device=self.sac.device)
        a = self.sac.actor.deterministic(self.transform(s).unsqueeze(0))[0].cpu().numpy()
        if self.config.action_range == "env":
            low, high = self._bounds()
            a = low + (a + 1.0) * 0.5 * (high - low)  # gymnasium's RescaleAction from [-1, 1]
        return a.reshape(*obs.shape[:-1], a.shape[-1])

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        env = make_env(self.env_id).unwrapped
        try:
            return env.action_space.low.astype(np.float32), env.action_space.high.astype(np.float32)
        finally:
            env.close()

    def loaded(self) -> tuple[SAC, Normalizer, TrainConfig, Transform]:
        """The parts tirl.evaluation plays with."""
        return self.sac, self.normalizer, self.config, self.transform


def load(path: str | Path, defense: str | None = None, device: str = "cpu") -> Agent:
    """The agent of a run directory (`tirl train`) or an exported one (`tirl export`, agents/...), weights
    frozen, ready to act and be attacked; defense replaces its T at test time (as `tirl evaluate --defense`);
    device: where it acts and is attacked (tirl.device: cpu, cuda or auto)."""
    from tirl.device import resolve_device

    path = Path(path)
    sac, normalizer, config, transform = load_run(path, defense, resolve_device(device))
    return Agent(path, sac, normalizer, config, transform, defense)


@dataclass
class Results:
    """An evaluation: every run's arms (per-episode returns) and the per-method summaries of the table."""

    evaluations: list[RunEvaluation]
    summaries: list[MethodSummary]

    def table(self) -> str:
        """The markdown tables `tirl evaluate` prints."""
        return summary_tables(self.summaries)

    def to_json(self) -> list[dict[str, Any]]:
        """The summaries as `tirl evaluate --json` prints them."""
        return [summary_json(s) for s in self.summaries]

    def to_pandas(self):
        """One row per (method, env, threat, eps, column): mean, std, runs, per-run values (needs pandas)."""
        try:
            import pandas as pd
        except ModuleNotFoundError:
            raise UsageError("Results.to_pandas needs pandas (pip install pandas); to_json() needs nothing") from None
        rows = [{"method": s.method, "env_id": s.env_id, "threat": s.threat, "eps": s.eps,
                 "column": LABELS.get(column, column), "mean": mean, "std": std, "runs": len(s.runs),
                 "per_run": s.per_run[column]}
                for s in self.summaries for column, (mean, std) in s.scores.items()]
        return pd.DataFrame(rows)

    def _repr_markdown_(self) -> str:
        return self.table()


def evaluate(agents: Agent | str | Path | Sequence[Agent | str | Path], attacks: Sequence[str] = tuple(PAPER_ATTACKS),
             eps: float | None = None, threat: str | None = None, episodes: int = 50, seed: int = EVAL_SEED,
             budget: float = 1.0, max_steps: int | None = None, options: dict[str, Any] | None = None,
             out: str | Path | None = None, cache: bool = True, log: Log | None = None) -> Results:
    """Returns of one or more agents (seeds of one method aggregate) on paired clean and attacked episodes.

    eps: l_inf budget in std units (None: the environment preset's). threat: "gray", "white" or "both";
    None plays each attack gray-box where it has that form (the paper's), else white-box. options: PGD
    settings (steps, step_size, restarts, keep_best, ...). out: also write each agent's arm files to
    out/<agent dir name>/evals/ (None: no result files). cache: keep learned attackers (RS critics, PA-AD
    directors) where `tirl evaluate` keeps them, so they train once; False trains them in a temporary
    directory (a shipped agent's own attackers are used either way).
    """
    arms = arms_by_threat(tuple(dict.fromkeys(attacks)), threat)
    settings = EvalSettings(attacks=tuple(dict.fromkeys(a for a, _ in arms)), eps=eps, episodes=episodes, seed=seed,
                            threats=tuple(dict.fromkeys(t for _, t in arms)) or ("gray",),
                            options=dict(options or {}), budget=budget, max_steps=max_steps)
    check(settings, arms)
    many = agents if isinstance(agents, Sequence) and not isinstance(agents, str) else [agents]
    loaded = [a if isinstance(a, Agent) else load(a) for a in many]
    targets = output_dirs([a.path for a in loaded], None if out is None else Path(out))
    return evaluate_agents(loaded, arms, settings, targets, cache, log)


def evaluate_agents(agents: list[Agent], arms: list[tuple[str, str]], settings: EvalSettings,
                    targets: list[Path | None], cache: bool = True, log: Log | None = None) -> Results:
    """Evaluate each agent into its target directory (None: no result files; see `writing_to`)."""
    evaluations = []
    for agent, target in zip(agents, targets):
        with writing_to(agent.path, target, cache) as where:
            mine = dataclasses.replace(settings, defense=agent.defense)
            evaluations.append(evaluate_agent(agent, where, arms, mine, log))
    return Results(evaluations, aggregate(evaluations))


def check(settings: EvalSettings, arms: list[tuple[str, str]]) -> None:
    """tirl.evaluation's checks of the settings, for each (attack, threat) pair played."""
    for name, threat in arms or [(None, "gray")]:
        validate(dataclasses.replace(settings, attacks=(name,) if name else (), threats=(threat,)))


def arms_by_threat(attacks: tuple[str, ...], threat: str | None) -> list[tuple[str, str]]:
    """(attack, threat) pairs to play: the threats asked for, or each attack's first (gray where it has it)."""
    if threat is not None and threat != "both" and threat not in THREATS:
        raise UsageError(f"unknown threat {threat!r}; valid: gray, white, both")
    pairs = []
    for name in attacks:
        allowed = getattr(attack_class(name), "threats", THREATS)
        wanted = THREATS if threat == "both" else (threat,) if threat is not None else allowed[:1]
        pairs += [(name, t) for t in wanted]
    return pairs


def output_dirs(runs: list[Path], out: Path | None) -> list[Path | None]:
    """Each run's output directory: out/<run dir name> (names must differ), or None for no result files."""
    if out is None:
        return [None] * len(runs)
    names = [Path(r).resolve().name for r in runs]
    if len(set(names)) < len(names):
        raise UsageError(f"--out {out}: runs with one directory name would share an output directory "
                         f"({', '.join(sorted({n for n in names if names.count(n) > 1}))})")
    return [out / name for name in names]


@contextlib.contextmanager
def writing_to(run: Path, out: Path | None, cache: bool) -> Iterator[Path]:
    """The directory an evaluation of run writes into: out, prepared with the run's cached attackers; for
    out None a temporary one, removed afterwards, whose attackers/ is output_dir(run)'s (cache) or its own."""
    if out is not None:
        yield prepare_output(run, out)
        return
    with tempfile.TemporaryDirectory(prefix="tirl-eval-") as tmp:
        if cache:
            kept = prepare_output(run, output_dir(run)) / "attackers"
            kept.mkdir(exist_ok=True)
            (Path(tmp) / "attackers").symlink_to(kept.resolve(), target_is_directory=True)
        yield prepare_output(run, Path(tmp))


def evaluate_agent(agent: Agent, where: Path, arms: list[tuple[str, str]], settings: EvalSettings,
                   log: Log | None) -> RunEvaluation:
    """tirl.evaluation's clean arm and attacked arms of one agent, written under where."""
    eps = settings.eps if settings.eps is not None else preset(agent.env_id).attack_eps
    with Subject.open(where, agent.loaded(), settings.episodes, settings.seed) as subject:
        natural = subject.natural(settings.max_steps)
        save_arm(where, natural, settings, log)
        played = [attacked_arm(subject, name, threat, eps, settings, log) for name, threat in arms]
    return RunEvaluation(str(agent.path), agent.env_id, agent.method, group_key(agent.config, agent.defense),
                         natural, played)
