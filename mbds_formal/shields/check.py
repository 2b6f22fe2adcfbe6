"""An independent closed-loop check of a shielding scheme.

:func:`check_shielding` explores, from each initial state, every sequence of
proposed joint actions and every successor the abstraction allows, feeding
the proposals through the shielding scheme, up to a depth. It uses the
abstraction's *explicit* view only (``successors``, ``is_safe``,
``is_safe_transition``), never the BDDs the shield was built from, so it
checks the solver rather than repeating it. Public, so that a user can run it
on their own shield and abstraction.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple, Protocol, runtime_checkable

from mbds_formal.envs.abstraction import (
    FiniteAbstraction,
    JointAction,
    State,
    joint_actions,
)
from mbds_formal.errors import MbdsError, ShieldError

__all__ = ["MaskingShielding", "Shielding", "TraceStep", "check_shielding"]


class Shielding(Protocol):
    """The interface every shielding scheme shares.

    Optional: ``snapshot()`` / ``restore(snap)`` (used by :func:`check_shielding`) and
    ``safe_actions(state)`` (see :class:`MaskingShielding`); the built-in schemes have both.
    """

    def reset(self, state: State) -> None: ...

    def step(self, state: State, proposed: JointAction) -> tuple[JointAction, tuple[bool, ...]]: ...


@runtime_checkable
class MaskingShielding(Shielding, Protocol):
    """A scheme that can also tell, before a step, which actions it would let through.

    ``safe_actions(state)[i]`` is the set of actions ``a`` of agent ``i`` (global agent
    order) such that some joint proposal in which agent ``i`` proposes ``a`` is executed
    unchanged by ``step(state, proposal)`` now; an action outside the set is changed in
    every joint proposal. It does not advance the scheme's clock: ``safe_actions`` then
    ``step`` gives the same result as ``step`` alone (a scheme may build the shields
    ``step`` would build for this state, once). It raises where ``step`` would (no safe
    joint action). Used for action masks (``infos[agent]["action_mask"]``).
    """

    def safe_actions(self, state: State) -> tuple[frozenset[int], ...]: ...


class TraceStep(NamedTuple):
    """One step of a counterexample: in ``state`` the agents proposed ``proposal`` and the
    shield executed ``executed``. The last step of a trace is the violation: either a
    state that is unsafe (``proposal`` and ``executed`` are ``None``), or a step where
    the shield gave no action (``executed`` is ``None``)."""

    state: State
    proposal: JointAction | None
    executed: JointAction | None


def check_shielding(
    shielding: Shielding,
    abstraction: FiniteAbstraction,
    initial_states: Iterable[State],
    depth: int,
    *,
    max_nodes: int = 200_000,
) -> list[TraceStep] | None:
    """Search for a reachable safety violation of the closed loop.

    A violation is: an unsafe state (``is_safe`` false), an unsafe transition
    (``is_safe_transition`` false), an executed joint action that is not a joint
    action of the agents, or the shield failing to answer (raising).

    If the scheme has ``snapshot()``/``restore(snap)`` (the built-in schemes
    do), the search branches on snapshots and skips a (state, snapshot, depth)
    it has seen; otherwise it replays every prefix from ``reset``.

    Args:
        shielding: the scheme under test (its state is changed by the search).
        abstraction: the abstraction the scheme is meant for.
        initial_states: abstract states over all agents.
        depth: how many steps to explore from each initial state.
        max_nodes: give up (ShieldError) after this many explored steps.

    Returns:
        A counterexample trace, or ``None`` if no violation is reachable within ``depth``.

    Raises:
        ShieldError: the search exceeded ``max_nodes``.
    """
    proposals = joint_actions(abstraction)
    valid = set(proposals)
    budget = [max_nodes]
    has_snap = hasattr(shielding, "snapshot") and hasattr(shielding, "restore")

    def replay(prefix: list[tuple[State, JointAction]]) -> None:
        shielding.reset(prefix[0][0] if prefix else start)
        for s, p in prefix:
            shielding.step(s, p)

    def visit(
        state: State,
        trace: list[TraceStep],
        prefix: list[tuple[State, JointAction]],
        left: int,
        seen: set,
    ) -> list[TraceStep] | None:
        if left == 0:
            return None
        snap = shielding.snapshot() if has_snap else None  # type: ignore[attr-defined]
        if has_snap:
            key = (state, snap, left)
            if key in seen:
                return None
            seen.add(key)
        for p in proposals:
            budget[0] -= 1
            if budget[0] < 0:
                raise ShieldError(f"closed-loop check exceeded {max_nodes} steps; lower depth")
            if has_snap:
                shielding.restore(snap)  # type: ignore[attr-defined]
            else:
                replay(prefix)
            try:
                executed, _flags = shielding.step(state, p)
            except MbdsError:
                return [*trace, TraceStep(state, p, None)]
            executed = tuple(executed)
            step = TraceStep(state, p, executed)
            if executed not in valid:
                return [*trace, step]
            after = shielding.snapshot() if has_snap else None  # type: ignore[attr-defined]
            for nxt in sorted(abstraction.successors(state, executed)):
                if not abstraction.is_safe(nxt) or not abstraction.is_safe_transition(
                    state, executed, nxt
                ):
                    return [*trace, step, TraceStep(nxt, None, None)]
                if has_snap:
                    shielding.restore(after)  # type: ignore[attr-defined]
                else:
                    replay([*prefix, (state, p)])
                found = search["visit"](nxt, [*trace, step], [*prefix, (state, p)], left - 1, seen)
                if found is not None:
                    return found
        return None

    # `visit` recurses through this dict, cleared at the end: a function that refers to
    # itself is a reference cycle, which would leave the scheme (and its BDD managers) to
    # the garbage collector, and that may free a manager before its nodes.
    search = {"visit": visit}
    try:
        for start in initial_states:
            start = tuple(start)
            if not abstraction.is_safe(start):
                return [TraceStep(start, None, None)]
            try:
                shielding.reset(start)
            except MbdsError:
                return [TraceStep(start, None, None)]
            found = visit(start, [], [], depth, set())
            if found is not None:
                return found
        return None
    finally:
        search.clear()
