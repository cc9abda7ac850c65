"""State attacks by CLI name: the paper's five (Random, Action Diff, Min Q, Robust Sarsa, PA-AD), the adaptive
searches, and the strongest (Min Q under the strong PGD preset, the per-state worst of all of them, judged by
the critics or by a look-ahead through the real dynamics, the agent unattacked or attacked by Min Q after).

Each lives in its own module and is imported only when used (PA-AD pulls in Stable-Baselines3).
"""

from __future__ import annotations

import importlib

from tirl.attacks.base import Attack, AttackContext, BudgetViolation, Victim, check_budget, project
from tirl.errors import UsageError

PAPER_ATTACKS = {
    "random": "tirl.attacks.random:RandomAttack",
    "action-diff": "tirl.attacks.pgd:ActionDiff",
    "min-q": "tirl.attacks.pgd:MinQ",
    "robust-sarsa": "tirl.attacks.robust_sarsa:RobustSarsa",
    "pa-ad": "tirl.attacks.paad:PAAD",
}
LEARNED_ATTACKS = ("robust-sarsa", "pa-ad")  # trained per victim: AttackContext.budget scales their training
# Beyond the paper: gradient-free searches through the agent's own T (white-box by nature).
ADAPTIVE_ATTACKS = {
    "codeword": "tirl.attacks.codeword:CodewordAttack",
    "bin-flip": "tirl.attacks.bin_flip:BinFlip",
    "random-search": "tirl.attacks.random_search:RandomSearch",
}
# Beyond the paper: Min Q under the strong PGD preset, and the per-state worst of all (white-box by nature).
STRONGEST_ATTACKS = {
    "min-q-strong": "tirl.attacks.strong:MinQStrong",
    "worst-of": "tirl.attacks.worst_of:WorstOf",
    "worst-of-lookahead": "tirl.attacks.worst_of:WorstOfLookahead",
    "worst-of-rollout": "tirl.attacks.worst_of:WorstOfRollout",
}
ATTACKS = {**PAPER_ATTACKS, **ADAPTIVE_ATTACKS, **STRONGEST_ATTACKS}


def attack_class(name: str) -> type[Attack]:
    """The Attack subclass registered under a CLI name."""
    if name not in ATTACKS:
        raise UsageError(f"unknown attack {name!r}; valid: {', '.join(ATTACKS)}")
    module, cls = ATTACKS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_attack(name: str, eps: float, **options) -> Attack:
    return attack_class(name)(eps, **options)


__all__ = ["ADAPTIVE_ATTACKS", "ATTACKS", "LEARNED_ATTACKS", "PAPER_ATTACKS", "STRONGEST_ATTACKS", "Attack",
           "AttackContext", "BudgetViolation", "Victim", "attack_class", "check_budget", "make_attack", "project"]
