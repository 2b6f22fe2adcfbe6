"""Reachability and safety games: attractor, safety (greatest fixpoint), k-bounded safety.

All sets are state BDDs over current bits, restricted to valid states.
"""

from __future__ import annotations

from mbds_formal.errors import GameError
from mbds_formal.games.arena import GR1Game
from mbds_formal.symbolic.context import StateBDD

__all__ = ["attractor", "attractor_layers", "safety_winning", "bounded_safety"]


def attractor_layers(game: GR1Game, target: StateBDD) -> list[StateBDD]:
    """Layers ``A_0 = target, A_{n+1} = A_n | cpre(A_n)`` of the system attractor, until fixpoint.

    The last layer is the set of states from which the system can force a visit to ``target``.
    """
    a = target & game.state_invariant
    layers = [a]
    while True:
        b = a | game.cpre_states(a)
        if b == a:
            return layers
        layers.append(b)
        a = b


def attractor(game: GR1Game, target: StateBDD) -> StateBDD:
    """States from which the system can force a visit to ``target`` (least fixpoint)."""
    return attractor_layers(game, target)[-1]


def safety_winning(game: GR1Game, safe: StateBDD | None = None) -> StateBDD:
    """States from which the system can stay in ``safe`` forever (greatest fixpoint).

    ``nu Z. safe & cpre(Z)``; ``safe`` defaults to all valid states, so that only
    the transition relations matter. Justice goals of the game are ignored.
    """
    inv = game.state_invariant
    z = inv if safe is None else safe & inv
    s = z
    while True:
        zn = s & game.cpre_states(z)
        if zn == z:
            return z
        z = zn


def bounded_safety(
    game: GR1Game,
    k: int,
    safe: StateBDD | None = None,
    terminal: StateBDD | None = None,
) -> list[StateBDD]:
    """The layers ``W_0 .. W_k`` of the k-bounded safety game.

    ``W_t`` is the set of states from which the system can keep the play in
    ``safe`` for ``t`` more steps (states at times ``0 .. t`` all safe), and,
    when ``terminal`` is given, be in ``terminal`` at time ``t``:
    ``W_0 = safe & terminal``, ``W_{t+1} = safe & cpre(W_t)``.

    Without ``terminal`` (or with a terminal set the system can keep itself in,
    such as a safety winning region) the layers shrink: ``W_0 ⊇ W_1 ⊇ ... ⊇ W_k``.

    Raises:
        GameError: ``k`` is negative.
    """
    if k < 0:
        raise GameError(f"horizon k must be >= 0, not {k}")
    inv = game.state_invariant
    s = inv if safe is None else safe & inv
    w = s if terminal is None else s & terminal
    layers = [w]
    for _ in range(k):
        w = s & game.cpre_states(w)
        layers.append(w)
    return layers
