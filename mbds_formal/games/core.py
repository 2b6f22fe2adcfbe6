"""Unrealizable cores: a minimal set of guarantees that is unrealizable on its own.

Given an unrealizable spec, :func:`unrealizable_core` finds a subset of its
guarantees (every assumption kept) that is still unrealizable and *minimal*:
removing any one guarantee of it makes the rest realizable. As Spectra does, it
runs delta debugging (Zeller and Hildebrandt's ``ddmin``: try ever finer
partitions, keep a part or a complement that is still unrealizable) and then one
linear pass that drops every guarantee whose removal keeps the set unrealizable.
``ddmin`` alone guarantees only 1-minimality of its last partition; the linear
pass makes the result minimal in the sense above (unrealizability is monotone in
the guarantees: fewer guarantees, fewer constraints on the system). Every test is
a fresh arena of the chosen guarantees (:func:`~.from_spec.spec_game`), memoised
by the set.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from mbds_formal.errors import GameError
from mbds_formal.games.arena import InitMode
from mbds_formal.games.from_spec import SpecGame, spec_game
from mbds_formal.games.gr1 import GR1Result, solve_gr1
from mbds_formal.ltl.spec import Spec, SpecFormula
from mbds_formal.symbolic.backend import BackendName

__all__ = ["Core", "unrealizable_core", "ddmin", "minimize_linear"]


@dataclass
class Core:
    """A minimal unrealizable subset of a spec's guarantees.

    Attributes:
        indices: positions in ``spec.guarantees()``, in file order.
        guarantees: those guarantees.
        game: the arena of the core (assumptions and these guarantees).
        result: its solution (unrealizable).
        tests: how many subsets were solved.
    """

    indices: list[int]
    guarantees: list[SpecFormula]
    game: SpecGame
    result: GR1Result
    tests: int


def ddmin(items: Sequence[int], fails: Callable[[list[int]], bool]) -> list[int]:
    """Zeller's ``ddmin``: a subset of ``items`` on which ``fails`` holds, 1-minimal with
    respect to the last partition (``fails(items)`` must hold)."""
    cur = list(items)
    n = 2
    while len(cur) >= 2:
        size = len(cur) // n
        chunks = [cur[i * size : (i + 1) * size] for i in range(n - 1)] + [cur[(n - 1) * size :]]
        for c in chunks:
            if fails(c):
                cur, n = c, 2
                break
        else:
            for c in chunks:
                rest = [x for x in cur if x not in c]
                if n > 2 and fails(rest):
                    cur, n = rest, max(n - 1, 2)
                    break
            else:
                if n >= len(cur):
                    break
                n = min(len(cur), 2 * n)
    return cur


def minimize_linear(items: Sequence[int], fails: Callable[[list[int]], bool]) -> list[int]:
    """Drop every element whose removal keeps ``fails`` true, one at a time."""
    cur = list(items)
    for x in list(cur):
        rest = [y for y in cur if y != x]
        if fails(rest):
            cur = rest
    return cur


def unrealizable_core(
    spec: Spec,
    backend: BackendName | None = None,
    *,
    moore: bool = False,
    init: InitMode = "forall_exists",
    lines: Sequence[str] | None = None,
) -> Core:
    """A minimal unrealizable subset of the guarantees of an unrealizable spec.

    Raises:
        GameError: the spec is realizable (it has no unrealizable core).
        SpecError: as :func:`~.from_spec.spec_game`.
    """
    memo: dict[frozenset[int], tuple[SpecGame, GR1Result]] = {}

    def solve(keep: list[int]) -> tuple[SpecGame, GR1Result]:
        key = frozenset(keep)
        if key not in memo:
            sg = spec_game(spec, backend, moore=moore, init=init, keep=key, lines=lines)
            memo[key] = (sg, solve_gr1(sg.game))
        return memo[key]

    def fails(keep: list[int]) -> bool:
        return not solve(keep)[1].realizable

    everything = list(range(len(spec.guarantees())))
    if not fails(everything):
        raise GameError("the spec is realizable: it has no unrealizable core")
    core = sorted(minimize_linear(ddmin(everything, fails), fails))
    sg, res = solve(core)
    return Core(core, [spec.guarantees()[i] for i in core], sg, res, len(memo))
