"""Batched, paired robustness evaluation of trained runs under state attacks (paper Algorithm 2).

Every arm (the clean one and each attack x threat) plays the same fixed list of episode seeds
(12345 + i, as the official code), so returns are paired across arms. All episodes of an arm run in
lockstep and finished ones drop out of the batch, so each PGD step is one batched computation over
the live episodes. One step of the data flow:

    env -> normalizer -> attack -> T -> actor -> env,   actions tanh(mu(T(s~))), deterministic.

Each arm is written to RUN/evals[/<denoiser>]/<attack>-<threat>-eps<E>[-<options>].json; several
runs of one configuration aggregate to mean +- std (ddof=0, as the paper) of their per-run means.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
import torch

from tirl.agent.sac import SAC
from tirl.attacks import LEARNED_ATTACKS, PAPER_ATTACKS, Attack, AttackContext, Victim, attack_class, make_attack
from tirl.attacks.base import THREATS
from tirl.certify import certifiable, certified
from tirl.checkpoint import write_json
from tirl.envs import make_env
from tirl.errors import UsageError
from tirl.normalizer import Normalizer
from tirl.presets import preset
from tirl.provenance import provenance
from tirl.run import TrainConfig, load_agent, method_name
from tirl.table import seed_score
from tirl.train import EVAL_SEED
from tirl.transforms import Transform, canonical_spec, from_spec, is_spec

Log = Callable[[str], None]
NATURAL = "natural"
WAVE = 100  # episodes played in lockstep: one batched attack call per step for up to WAVE states
BOOKKEEPING = ("seed", "eval_every", "eval_episodes", "checkpoint_every")  # config keys that do not define a method


@dataclass(frozen=True)
class EvalSettings:
    """What to evaluate: attacks, budget, threat models, episodes, seed, test-time defense, PGD options."""

    attacks: tuple[str, ...] = tuple(PAPER_ATTACKS)
    eps: float | None = None  # None: the environment preset's attack eps
    threats: tuple[str, ...] = ("gray",)
    episodes: int = 50
    seed: int = EVAL_SEED
    defense: str | None = None  # None: the agent's own T; else aed, vaed, a denoiser path or a T spec (bdr:0.1:floor)
    options: dict[str, Any] = field(default_factory=dict)  # attack options set explicitly (PGD settings)
    budget: float = 1.0  # scales the learned attackers' training budget
    max_steps: int | None = None  # cap on episode length (None: the environment's time limit)

    def __post_init__(self) -> None:
        """A T spec in its one spelling (bdr:0.10 is bdr:0.1:round), so its arms' files and rows are one."""
        if self.defense is not None and is_spec(self.defense):
            object.__setattr__(self, "defense", canonical_spec(self.defense))


@dataclass
class ArmResult:
    """One (attack, threat, eps) arm of one run: per-episode returns and per-step diagnostics."""

    attack: str
    threat: str
    eps: float
    seeds: list[int]
    returns: list[float]
    lengths: list[int]
    action_diff: float  # per-step mean ||a_clean - a_adv||_2, a_clean = the action on the unperturbed s
    unchanged: float  # fraction of steps with T(s~) == T(s) exactly
    wall_s: float
    options: dict[str, Any] = field(default_factory=dict)
    certified: float | None = None  # fraction of steps whose clean s is certified at eps (None: T has no certificate)

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    @property
    def ms_per_step(self) -> float:
        """Wall time per environment step of the arm (attack, T, actor and env): the attack's cost per step
        beside the natural arm's."""
        return 1e3 * self.wall_s / max(sum(self.lengths), 1)

    @property
    def column(self) -> str:
        """The arm's table column: its attack, or "pa-ad@0.25" for a learned attack below its full budget."""
        budget = self.options.get("budget")
        return f"{self.attack}@{budget:g}" if budget is not None else self.attack

    def to_json(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "mean": self.mean, "std": self.std,
                "episodes_per_s": len(self.returns) / max(self.wall_s, 1e-9), "ms_per_step": self.ms_per_step}


@dataclass
class RunEvaluation:
    """All arms of one run, with what identifies its method for aggregation."""

    run: str
    env_id: str
    method: str
    group: tuple
    natural: ArmResult
    arms: list[ArmResult]


@dataclass
class MethodSummary:
    """Across the runs of one method: column -> (mean, std) of per-run means (no std for one run); per-run kept."""

    method: str
    env_id: str
    threat: str
    eps: float
    runs: list[str]
    per_run: dict[str, list[float]]

    @property
    def scores(self) -> dict[str, tuple[float, float]]:
        return {k: seed_score(v) for k, v in self.per_run.items()}


def episode_seeds(episodes: int, seed: int = EVAL_SEED) -> list[int]:
    """The paired episode seeds seed + i shared by every arm."""
    return [seed + i for i in range(episodes)]


@torch.no_grad()
def act_pair(victim: Victim, s: torch.Tensor, s_adv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Clean and attacked actions tanh(mu(T(.))) in one batch, and whether T(s~) == T(s) per row."""
    x = victim.transform(torch.cat([s, s_adv]))
    a = victim.actor.deterministic(x.unsqueeze(0))[0]
    x_clean, x_adv = x.chunk(2)
    a_clean, a_adv = a.chunk(2)
    return a_clean, a_adv, (x_clean == x_adv).all(dim=1)


@dataclass
class Tally:
    """Per-step diagnostics summed over an arm's steps."""

    action_diff: float = 0.0
    unchanged: int = 0
    certified: int = 0
    steps: int = 0


def run_arm(victim: Victim, attack: Attack | None, envs: Sequence[gym.Env], normalizer: Normalizer,
            seeds: list[int], max_steps: int | None = None) -> ArmResult:
    """One episode per seed, len(envs) at a time in lockstep (so memory stays bounded however many
    episodes); the agent acts on T(attack(s)) (clean: no attack)."""
    returns, lengths = np.zeros(len(seeds)), np.zeros(len(seeds), dtype=int)
    certify = attack is not None and certifiable(victim.transform)
    tally, start = Tally(), time.perf_counter()
    for first in range(0, len(seeds), len(envs)):
        wave = range(first, min(first + len(envs), len(seeds)))
        if attack is not None:
            attack.reset(len(wave))
        play_wave(victim, attack, envs, normalizer, [seeds[i] for i in wave], max_steps, certify, tally,
                  returns[wave.start:wave.stop], lengths[wave.start:wave.stop])
    steps = max(tally.steps, 1)
    return ArmResult(attack=attack.name if attack is not None else NATURAL,
                     threat=victim.threat if attack is not None else "none",
                     eps=attack.eps if attack is not None else 0.0, seeds=list(seeds), returns=returns.tolist(),
                     lengths=lengths.tolist(), action_diff=tally.action_diff / steps,
                     unchanged=tally.unchanged / steps, wall_s=time.perf_counter() - start,
                     certified=tally.certified / steps if certify else None)


def play_wave(victim: Victim, attack: Attack | None, envs: Sequence[gym.Env], normalizer: Normalizer,
              seeds: list[int], max_steps: int | None, certify: bool, tally: Tally, returns: np.ndarray,
              lengths: np.ndarray) -> None:
    """Play episode i on envs[i] from seeds[i], all in lockstep; finished ones drop out of the batch.
    Fills returns and lengths (views into the arm's arrays) and adds to the tally."""
    obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)]
    live = list(range(len(seeds)))
    while live:
        s = torch.as_tensor(normalizer(np.stack([obs[i] for i in live])), device=victim.device)
        s_adv = s if attack is None else attack(victim, s)
        a_clean, a_adv, same = act_pair(victim, s, s_adv)
        tally.action_diff += float((a_clean - a_adv).norm(dim=1).sum())
        tally.certified += int(certified(victim.transform, s, attack.eps).sum()) if certify else 0
        tally.unchanged, tally.steps = tally.unchanged + int(same.sum()), tally.steps + len(live)
        still, actions = [], a_adv.cpu().numpy()
        for j, i in enumerate(live):
            obs[i], r, terminated, truncated, _ = envs[i].step(actions[j])
            returns[i], lengths[i] = returns[i] + float(r), lengths[i] + 1
            if not (terminated or truncated or (max_steps is not None and lengths[i] >= max_steps)):
                still.append(i)
        live = still


def accepted_options(cls: type) -> set[str]:
    """Keyword options an Attack class accepts, following **kwargs up its base classes."""
    names: set[str] = set()
    for klass in cls.__mro__:
        if "__init__" not in klass.__dict__:
            continue
        params = inspect.signature(klass.__dict__["__init__"]).parameters.values()
        names |= {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    return names - {"self", "eps"}


def lookup(name: str) -> type[Attack]:
    """The attack class registered under name; a module not written (yet) is a usage error."""
    try:
        return attack_class(name)
    except ModuleNotFoundError as e:
        if e.name is None or not e.name.startswith("tirl."):
            raise
        raise UsageError(f"attack {name!r} is not available in this installation (no module {e.name})") from None


def attack_options(name: str, options: dict[str, Any], seed: int) -> dict[str, Any]:
    """The options (and the evaluation seed) that the attack registered under name understands."""
    wanted = {**options, "seed": seed}
    accepted = accepted_options(lookup(name))
    return {k: v for k, v in wanted.items() if k in accepted}


def options_tag(options: dict[str, Any]) -> str:
    """A file-name suffix for explicitly set options, e.g. 'restarts2-keep_best'."""
    parts = []
    for key, value in sorted(options.items()):
        if isinstance(value, bool):
            parts.append(key if value else f"no_{key}")
        else:
            parts.append(f"{key}{value:g}" if isinstance(value, float) else f"{key}{value}")
    return "-".join(parts)


def eval_path(run: Path, attack: str, threat: str, eps: float, defense: str | None,
              options: dict[str, Any]) -> Path:
    """RUN/evals[/<denoiser>]/<attack>-<threat>-eps<E>[-<options>].json (natural.json for the clean arm)."""
    root = Path(run) / "evals" / (Path(defense).name if defense else "")
    if attack == NATURAL:
        return root / "natural.json"
    tag = options_tag(options)
    return root / (f"{attack}-{threat}-eps{eps:g}" + (f"-{tag}" if tag else "") + ".json")


def deployed_transform(run: Path, agent: SAC, defense: str | None) -> Transform:
    """The transformation applied at test time: the agent's own T, a parameter-free T named by a spec
    (tirl.transforms.from_spec), or a denoiser trained for the run."""
    if defense is None:
        return agent.transform
    if is_spec(defense):
        return from_spec(defense)
    try:
        from tirl.denoiser import load_denoiser
    except ModuleNotFoundError as e:
        if e.name != "tirl.denoiser":
            raise
        raise UsageError(f"--defense {defense}: denoisers are not available (no tirl.denoiser module)") from None
    return load_denoiser(Path(run), defense).eval()


def group_key(config: TrainConfig, defense: str | None) -> tuple:
    """What makes runs the same method: the config without its seed and bookkeeping, plus the test defense."""
    d = config.to_json()
    d["sac"] = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in d["sac"].items()))
    return tuple(sorted((k, v) for k, v in d.items() if k not in BOOKKEEPING)) + (("test_defense", defense),)


def validate(settings: EvalSettings) -> None:
    """Reject bad settings with one clear line before any agent is loaded or episode played."""
    if settings.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {settings.episodes}")
    if settings.eps is not None and not 0 <= settings.eps < math.inf:
        raise UsageError(f"--eps must be a finite number >= 0, got {settings.eps}")
    if not settings.budget > 0:
        raise UsageError(f"--attack-budget must be > 0, got {settings.budget}")
    if settings.max_steps is not None and settings.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {settings.max_steps}")
    if not settings.threats:
        raise UsageError("no threat model given")
    for threat in settings.threats:
        if threat not in THREATS:
            raise UsageError(f"unknown threat model {threat!r}; valid: gray, white, both")
    for name in settings.attacks:
        make_attack(name, 0.0, **attack_options(name, settings.options, settings.seed))
        for threat in settings.threats:
            check_threat(name, threat)


def check_threat(name: str, threat: str) -> None:
    """Refuse an attack under a threat model it does not define (adaptive attacks score through the real T,
    so they have no gray-box form): never silently run it as another."""
    allowed = getattr(lookup(name), "threats", THREATS)
    if threat not in allowed:
        raise UsageError(f"attack {name!r} has no {threat}-box form (it scores states through the agent's own T); "
                         f"valid threat: {', '.join(allowed)}")


@dataclass
class Subject:
    """One run under evaluation: its agent, test-time T, frozen normalizer, and the episodes' envs and seeds."""

    run: Path
    env_id: str
    action_range: str
    agent: SAC
    transform: Transform
    normalizer: Normalizer
    envs: list[gym.Env]
    seeds: list[int]

    @classmethod
    def open(cls, run: Path, loaded: "Loaded", episodes: int, seed: int) -> "Subject":
        """Envs for up to WAVE episodes at once, reused: every arm resets them with the same seeds."""
        agent, normalizer, config, transform = loaded
        seeds = episode_seeds(episodes, seed)
        envs = [make_env(config.env_id, action_range=config.action_range) for _ in seeds[:WAVE]]
        return cls(Path(run), config.env_id, config.action_range, agent, transform, normalizer, envs, seeds)

    def __enter__(self) -> "Subject":
        return self

    def __exit__(self, *exc: object) -> None:
        for env in self.envs:
            env.close()

    def victim(self, threat: str = "gray") -> Victim:
        return Victim(self.agent.actor, self.agent.critic, self.transform, threat=threat)

    def natural(self, max_steps: int | None) -> ArmResult:
        """The clean arm: the same episodes with no attack."""
        return run_arm(self.victim(), None, self.envs, self.normalizer, self.seeds, max_steps)


Loaded = tuple[SAC, Normalizer, TrainConfig, Transform]


def load_run(run: Path, defense: str | None, device: torch.device | None = None) -> Loaded:
    """A run's agent (weights frozen: attacks differentiate w.r.t. states only), normalizer, config and T, on
    device (default the CPU, tirl.device): the attacks' states live where the networks do."""
    agent, normalizer, config = load_agent(run)
    agent.requires_grad_(False).to(device)
    return agent, normalizer, config, deployed_transform(run, agent, defense).to(device)


def evaluate_run(run: Path, settings: EvalSettings, loaded: Loaded | None = None,
                 log: Log | None = None) -> RunEvaluation:
    """The clean arm and every attack x threat arm of one run, each written to its JSON file."""
    run = Path(run)
    loaded = loaded if loaded is not None else load_run(run, settings.defense)
    config = loaded[2]
    eps = attack_eps(settings, config.env_id)
    with Subject.open(run, loaded, settings.episodes, settings.seed) as subject:
        natural = subject.natural(settings.max_steps)
        save_arm(run, natural, settings, log)
        arms = [attacked_arm(subject, name, threat, eps, settings, log)
                for name in settings.attacks for threat in settings.threats]
    return RunEvaluation(str(run), config.env_id, method_name(config, settings.defense),
                         group_key(config, settings.defense), natural, arms)


def attack_eps(settings: EvalSettings, env_id: str) -> float:
    """The settings' eps, or the environment preset's attack eps."""
    return settings.eps if settings.eps is not None else preset(env_id).attack_eps


def attack_context(subject: Subject, settings: EvalSettings) -> AttackContext:
    """What an attack learns against: the subject's environment and normalizer, the run's attacker cache
    (RUN/attackers), and the settings' seed and learned-attack budget."""
    return AttackContext(subject.env_id, subject.normalizer, cache_dir=subject.run / "attackers", seed=settings.seed,
                         budget=settings.budget, action_range=subject.action_range)


def attacker_files(run: Path, settings: EvalSettings) -> list[Path]:
    """The cached attacker files evaluate_run(run, settings) loads (trained there if missing): every attack x
    threat arm's `Attack.cache_files`."""
    loaded = load_run(Path(run), settings.defense)
    eps = attack_eps(settings, loaded[2].env_id)
    with Subject.open(Path(run), loaded, 1, settings.seed) as subject:
        context = attack_context(subject, settings)
        return [path for name in settings.attacks for threat in settings.threats
                for path in make_attack(name, eps, **attack_options(name, settings.options, settings.seed))
                .cache_files(subject.victim(threat), context)]


def attacked_arm(subject: Subject, name: str, threat: str, eps: float, settings: EvalSettings,
                 log: Log | None) -> ArmResult:
    """Build, prepare and run one attack under one threat model; save its JSON."""
    torch.manual_seed(settings.seed)  # for attacks that draw from the global generator
    victim = subject.victim(threat)
    check_threat(name, threat)
    options = attack_options(name, settings.options, settings.seed)
    attack = make_attack(name, eps, **options)
    attack.prepare(victim, attack_context(subject, settings))
    arm = run_arm(victim, attack, subject.envs, subject.normalizer, subject.seeds, settings.max_steps)
    arm.attack, arm.options = name, {k: v for k, v in options.items() if k != "seed"}
    if name in LEARNED_ATTACKS and settings.budget != 1.0:
        arm.options["budget"] = settings.budget  # a learned attack below (or above) its full budget: its own file
    save_arm(subject.run, arm, settings, log)
    return arm


def save_arm(run: Path, arm: ArmResult, settings: EvalSettings, log: Log | None) -> None:
    """Write one arm's JSON atomically (with the run and settings it came from) and report it."""
    path = eval_path(run, arm.attack, arm.threat, arm.eps, settings.defense, arm.options)
    write_json(path, {"run": str(run), "defense": settings.defense, "max_steps": settings.max_steps,
                      **arm.to_json(), "provenance": provenance()})
    if log is not None:
        certified = "" if arm.certified is None else f", certified {arm.certified:.1%} of steps"
        log(f"{run.name}: {arm.column} {arm.threat} eps={arm.eps:g}: {arm.mean:.1f} +- {arm.std:.1f}{certified} "
            f"({arm.wall_s:.1f} s, {arm.ms_per_step:.2f} ms/step) -> {path}")


def evaluate(runs: list[Path], settings: EvalSettings, log: Log | None = None,
             device: torch.device | None = None) -> list[RunEvaluation]:
    """Evaluate every run on device (all are loaded and checked first, so a bad one fails before any episode)."""
    validate(settings)
    loaded = [load_run(Path(run), settings.defense, device) for run in runs]
    return [evaluate_run(Path(run), settings, parts, log) for run, parts in zip(runs, loaded)]


def aggregate(evaluations: list[RunEvaluation]) -> list[MethodSummary]:
    """Per method, threat and eps: per-run natural, attack, average and worst scores (paper aggregation).

    `average` is the paper's Average column (natural and the paper's attacks together, as its tables compute
    it); `attack-average` leaves natural out; `worst` is each run's lowest attacked return (see method_scores).
    Every run of a method must hold the same arms (as one `evaluate` call gives).
    """
    groups: dict[tuple, list[RunEvaluation]] = {}
    for ev in evaluations:
        groups.setdefault(ev.group, []).append(ev)
    summaries = []
    for label, members in zip(method_labels(list(groups.values())), groups.values()):
        for threat, eps in dict.fromkeys((arm.threat, arm.eps) for arm in members[0].arms) or [("none", 0.0)]:
            per_run = method_scores(members, threat, eps)
            summaries.append(MethodSummary(label, members[0].env_id, threat, eps, [ev.run for ev in members],
                                           per_run))
    return summaries


def method_scores(members: list[RunEvaluation], threat: str, eps: float) -> dict[str, list[float]]:
    """Column -> one value per run: natural, each attack, average, attack-average, worst, worst-paired and,
    where attacks beyond the paper ran, worst-of-all.

    Average, attack-average, worst and worst-paired are over the paper's attacks (over all attacks where none
    of the paper's ran); worst-paired and worst-of-all take, per episode, the lowest return over those attacks
    or over every attack (arms play the same episode seeds), averaged over episodes.
    """
    per_run: dict[str, list[float]] = {NATURAL: [ev.natural.mean for ev in members]}
    returns: dict[str, list[list[float]]] = {}
    for ev in members:
        for arm in ev.arms:
            if (arm.threat, arm.eps) == (threat, eps):
                per_run.setdefault(arm.column, []).append(arm.mean)
                returns.setdefault(arm.column, []).append(arm.returns)
    paper = [c for c in returns if column_attack(c) in PAPER_ATTACKS] or list(returns)
    if paper:
        attacks = [per_run[c] for c in paper]
        per_run["average"] = np.mean([per_run[NATURAL], *attacks], axis=0).tolist()
        per_run["attack-average"] = np.mean(attacks, axis=0).tolist()
        per_run["worst"] = np.min(attacks, axis=0).tolist()
        per_run["worst-paired"] = paired_worst(returns, paper)
    if len(paper) < len(returns):
        per_run["worst-of-all"] = paired_worst(returns, list(returns))
    return per_run


def column_attack(column: str) -> str:
    """The attack a column evaluates, whatever its budget ("pa-ad@0.25" -> "pa-ad")."""
    return column.partition("@")[0]


def paired_worst(returns: dict[str, list[list[float]]], columns: list[str]) -> list[float]:
    """Per run, the mean over episodes of each episode's lowest return over the columns' arms."""
    runs = zip(*(returns[c] for c in columns))
    return [float(np.min(np.array(arms, dtype=float), axis=0).mean()) for arms in runs]


def method_labels(groups: list[list[RunEvaluation]]) -> list[str]:
    """Each group's method name, plus the config values that tell apart groups sharing a name and env."""
    labels = []
    for members in groups:
        first = members[0]
        rivals = [dict(g[0].group) for g in groups if (g[0].method, g[0].env_id) == (first.method, first.env_id)]
        mine = dict(first.group)
        differ = [k for k in mine if any(r.get(k) != mine[k] for r in rivals) and not TrainConfig.is_default(k, mine[k])]
        labels.append(first.method + (f" ({', '.join(f'{k}={mine[k]}' for k in differ)})" if differ else ""))
    return labels


def summary_json(summary: MethodSummary) -> dict[str, Any]:
    """A summary as plain JSON: method, env, threat, eps, runs, column -> mean/std/per-run (std null for one run,
    since strict JSON has no NaN)."""
    return {"method": summary.method, "env_id": summary.env_id, "threat": summary.threat, "eps": summary.eps,
            "runs": summary.runs,
            "scores": {k: {"mean": m, "std": None if math.isnan(s) else s, "per_run": summary.per_run[k]}
                       for k, (m, s) in summary.scores.items()}}
