"""Worst-of-all per state: every attack's proposal, and s itself, judged by the victim's values; the worst is played.

At each step the candidates are s, Min Q and Action Diff under the strong PGD setting (tirl.attacks.strong),
Min Q with gradients that skip T (where T is not the identity), random search and, where T allows, bin-flip
(BDR) or codeword (VQ). Every candidate passes the eps check. Where the environment's observation holds its
simulator state (tirl.attacks.lookahead: Hopper, HalfCheetah, InvertedPendulum), `horizon` > 0 (HORIZON
is the critics' own) judges each by its look-ahead value: its action, then the agent acting unattacked in a
copy of the environment (`worst-of-rollout`: on states the protocol's Min Q perturbs), then the critics.
A critic can rank states wrongly (on 30 episodes of the shipped 1e5-step Hopper SAC + AED agent the critics'
pick raised the return above the clean one, 714 against 658, bench/independent_search.py); the look-ahead
checks it on the real dynamics. Left unattacked after the candidate, the agent recovers within the horizon
from almost anything (the judge then saturates), and on Hopper that judge slows the hopper down, which
raises its return; attacked by Min Q after it, the judge sees that (5 episodes of the shipped Hopper SAC
agent: 384 of 873, the critics' judge 627), but where Min Q alone fells the agent within the horizon every
candidate looks alike (3 episodes of the shipped pendulum VQ agent: 24 of 1000, unattacked after 16;
bench/lookahead_judges.py). No judge is the strongest everywhere:
the default, horizon 0, is Min Q's objective min_i Q_i(s, tanh(mu(T(s~)))), and `worst-of-lookahead` and
`worst-of-rollout` are the look-aheads' own columns, so the per-episode Worst of all takes the best of them.
Playing the lowest, the attack is never better for the agent than no attack or than any of its components
on the same state, as the judge sees it. Judging through T makes it white-box by nature.
"""

from __future__ import annotations

import dataclasses

import torch

from tirl.attacks.base import Attack, AttackContext, Victim, check_budget
from tirl.attacks.bin_flip import BinFlip
from tirl.attacks.codeword import CodewordAttack
from tirl.attacks.lookahead import Dynamics, Lookahead
from tirl.attacks.pgd import ActionDiff, GradientAttack, MinQ, PGDConfig, pgd_maximize
from tirl.attacks.random_search import RandomSearch
from tirl.attacks.search import SearchAttack
from tirl.attacks.strong import STRONG_PGD, strong_step
from tirl.errors import UsageError
from tirl.transforms import Identity


GAMMA = 0.99  # the critics' discount (tirl's SAC default), for the look-ahead's tail
# look-ahead steps: the critics' effective horizon 1 / (1 - GAMMA) = 100; shorter ones lean on the critic tail
# (on 3 episodes of the shipped Hopper SAC + AED agent, 30 steps raised the return)
HORIZON = round(1 / (1 - GAMMA))


class WorstOf(SearchAttack):
    """The most harmful of its components' proposals and s, per state; components keep strong defaults.

    The gradient attacks' runs (Min Q, Action Diff, gray Min Q, each from 1 + pgd_restarts random starts)
    go through one batched PGD, each run keeping its best iterate; all of them are candidates.
    """

    name = "worst-of"
    threats = ("white",)
    attacked_after = False  # whether the look-ahead's agent acts on Min Q's states after the judged action

    def __init__(self, eps: float, seed: int | None = None, pgd_steps: int = STRONG_PGD["steps"],
                 pgd_restarts: int = STRONG_PGD["restarts"], search_samples: int = 32, search_iterations: int = 10,
                 flip_beam: int = 4, codeword_candidates: int = 16, horizon: int = 0, gamma: float = GAMMA):
        super().__init__(eps, "min-q")
        if pgd_restarts < 0 or horizon < 0:
            raise UsageError(f"worst-of pgd_restarts and horizon must be >= 0, got {pgd_restarts}, {horizon}")
        self.horizon, self.gamma, self.lookahead = int(horizon), float(gamma), None
        # the gradient attacks lend their objectives; their PGD runs batched in gradient_runs
        self.min_q = MinQ(eps, steps=pgd_steps, pre_squash=STRONG_PGD["pre_squash"])
        self.action_diff = ActionDiff(eps, steps=pgd_steps, pre_squash=STRONG_PGD["pre_squash"])
        self.pgd = PGDConfig(steps=pgd_steps, step_size=strong_step(eps, pgd_steps),
                             keep_best=STRONG_PGD["keep_best"])
        self.starts = pgd_restarts + 1
        self.generator = torch.Generator().manual_seed(int(seed)) if seed is not None else None
        # the look-ahead's attack on the states after the candidate's action (WorstOfRollout's: the paper's Min Q)
        self.continuation = MinQ(eps, generator=self.generator) if self.attacked_after else None
        self.searches: dict[str, Attack] = {
            "random-search": RandomSearch(eps, samples=search_samples, iterations=search_iterations, seed=seed),
            "bin-flip": BinFlip(eps, beam=flip_beam), "codeword": CodewordAttack(eps, candidates=codeword_candidates)}

    def gradient_components(self, victim: Victim) -> dict[str, tuple[GradientAttack, Victim]]:
        """Name -> (objective's attack, the victim's view it differentiates): gradients cross T (white-box);
        'min-q-gray' is Min Q with gradients that skip T, left out where T is the identity (it equals Min Q)."""
        white, gray = (dataclasses.replace(victim, threat=threat) for threat in ("white", "gray"))
        chosen = {"min-q": (self.min_q, white), "action-diff": (self.action_diff, white)}
        if not isinstance(victim.transform, Identity):
            chosen["min-q-gray"] = (self.min_q, gray)
        return chosen

    def search_components(self, victim: Victim) -> dict[str, Attack]:
        """The gradient-free searches that apply to this victim's T (bin-flip on BDR, codeword on VQ)."""
        return {name: attack for name, attack in self.searches.items() if attack.applies_to(victim.transform.name)}

    def prepare(self, victim: Victim, context: AttackContext) -> None:
        """Prepare the searches and, where the environment allows it, the look-ahead judge."""
        for attack in self.search_components(victim).values():
            attack.prepare(victim, context)
        dynamics = Dynamics.probe(context) if self.horizon else None
        self.lookahead = None if dynamics is None else Lookahead(dynamics, context.normalizer, self.horizon, self.gamma,
                                                                 self.continuation)

    @torch.no_grad()
    def score(self, victim: Victim, s: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """The judge's value of candidates x (B, M, D) for s (B, D): look-ahead once prepared where it applies,
        else the critics (SearchAttack.score); lower is more harmful."""
        if self.lookahead is None:
            return super().score(victim, s, x)
        batch, m, dim = x.shape
        return self.lookahead.values(victim, s, victim.act(x.reshape(-1, dim)).reshape(batch, m, -1))

    def candidates(self, victim: Victim, s: torch.Tensor) -> tuple[list[str], torch.Tensor]:
        """Names and states (B, M, D) of the candidates: 'clean' (s itself) and every component's proposals."""
        gradient = self.gradient_components(victim)
        names = ["clean", *(name for name in gradient for _ in range(self.starts))]
        states = [s[:, None], self.gradient_runs(s, list(gradient.values()))]
        for name, attack in self.search_components(victim).items():
            names.append(name)
            states.append(attack(victim, s)[:, None])
        return names, torch.cat(states, 1)

    def gradient_runs(self, s: torch.Tensor, attacks: list[tuple[GradientAttack, Victim]]) -> torch.Tensor:
        """(B, len(attacks) * starts, D): `starts` PGD runs of each attack's objective, all in one batch."""
        tiled = s.repeat(self.starts, 1)  # start-major: row r * B + b is state b's run from start r
        objectives = [attack.objective(view, tiled) for attack, view in attacks]

        def objective(x: torch.Tensor) -> torch.Tensor:
            return torch.cat([f(chunk) for f, chunk in zip(objectives, x.split(tiled.shape[0]))])

        start = tiled.repeat(len(attacks), 1)
        x = pgd_maximize(objective, start, self.eps, self.pgd, self.generator).detach()
        check_budget(start, x, self.eps)
        return x.reshape(len(attacks) * self.starts, s.shape[0], -1).transpose(0, 1)

    def perturb(self, victim: Victim, s: torch.Tensor) -> torch.Tensor:
        _, states = self.candidates(victim, s)
        proposals = states[:, 1:]  # pick() adds s itself
        return self.pick(victim, s, proposals, torch.ones(proposals.shape[:2], dtype=torch.bool, device=s.device))


class WorstOfLookahead(WorstOf):
    """Worst-of judged by the HORIZON-step look-ahead (an attacker that also knows the dynamics), as a column of
    its own; refused where no copy of the environment can be set from its observation."""

    name = "worst-of-lookahead"

    def __init__(self, eps: float, seed: int | None = None, horizon: int = HORIZON, **options):
        if horizon < 1:
            raise UsageError(f"{self.name} needs horizon >= 1, got {horizon}; horizon 0 is worst-of")
        super().__init__(eps, seed=seed, horizon=horizon, **options)

    def prepare(self, victim: Victim, context: AttackContext) -> None:
        super().prepare(victim, context)
        if self.lookahead is None:
            raise UsageError(f"{self.name} needs an environment whose observation holds its simulator "
                             f"state (InvertedPendulum, Hopper, HalfCheetah); {context.env_id} has none: use worst-of")


class WorstOfRollout(WorstOfLookahead):
    """Worst-of judged by the look-ahead of each candidate followed by the protocol's Min Q on every later state:
    the one-step improvement of Min Q (a rollout algorithm's), as a column of its own; the same refusals."""

    name = "worst-of-rollout"
    attacked_after = True
