"""Revisions of the attacks' definitions: a fix that moves an attack's numbers raises its revision, every stored
evaluation records the revision it ran at, and a cell from before a fix that applies to it is superseded.

The report marks superseded cells (and the Averages and Worsts built on them) instead of quoting them as current;
a database made before revisions were recorded reads revision 0 for every cell.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Fix:
    """A change to an attack that moves its numbers: cells stored at a lower revision are superseded, only the
    gray-box cells of agents with a T where `gray_box_with_t` (the others computed the same thing)."""

    revision: int
    what: str
    gray_box_with_t: bool = False


FIXES: dict[str, tuple[Fix, ...]] = {  # issue 27, items 1-3
    "action-diff": (Fix(1, "the gray-box clean reference is pi(s), not pi(T(s))", gray_box_with_t=True),),
    "robust-sarsa": (Fix(1, "the critics' regulariser maximised by a 5-step PGD, not one sign step"),),
    "bin-flip": (Fix(1, "keeps s where no flip lowers Q"),),
    "codeword": (Fix(1, "keeps s where no codeword lowers Q"),),
}


def revision(attack: str) -> int:
    """The attack's current revision: its latest fix's, 0 for one never fixed."""
    return max((fix.revision for fix in FIXES.get(attack, ())), default=0)


def superseding(attack: str, stored: int | None, threat: str, has_t: bool) -> list[Fix]:
    """The fixes made since a cell of attack was stored at revision `stored` (None: before revisions were
    recorded) that change it, under its threat model and for an agent with (has_t) or without a T."""
    return [fix for fix in FIXES.get(attack, ()) if fix.revision > (stored or 0)
            and (not fix.gray_box_with_t or (threat == "gray" and has_t))]
