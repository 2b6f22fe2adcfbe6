"""An independent closed-loop check of a shielding scheme.

:func:`explore_closed_loop` explores, from each initial state, every sequence of
proposed joint actions and every successor the abstraction allows, feeding the
proposals through the shielding scheme — the whole reachable closed loop, or up
to a depth. Its verdict comes from the abstraction's *explicit* view
(``successors``, ``is_safe``, ``is_safe_transition``) and the spec's explicit
automata, never from the BDDs the shield was built from, so it checks the
solver rather than repeating it. :func:`check_shielding` is the depth-bounded
form. Public, so that a user can run them on their own shield and abstraction.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple

from mbds_formal.envs.abstraction import (
    FiniteAbstraction,
    JointAction,
    State,
    joint_actions,
)
from mbds_formal.errors import MbdsError, ShieldError
from mbds_formal.shields.interface import Shielding, missing_capability, supports
from mbds_formal.shields.obligations import CompiledSpec, ObligationTracker

__all__ = [
    "TraceStep",
    "ClosedLoopReport",
    "check_shielding",
    "explore_closed_loop",
]


class TraceStep(NamedTuple):
    """One step of a counterexample: in ``state`` the agents proposed ``proposal`` and the
    shield executed ``executed``. The last step of a trace is the violation: either a
    state that is unsafe (``proposal`` and ``executed`` are ``None``), or a step where
    the shield gave no action (``executed`` is ``None``)."""

    state: State
    proposal: JointAction | None
    executed: JointAction | None


_Node = tuple
"""A closed-loop state: (abstraction state, the scheme's snapshot, automaton states)."""


@dataclass
class ClosedLoopReport:
    """What :func:`explore_closed_loop` found.

    Attributes:
        trace: a counterexample (:class:`TraceStep` list), or ``None``.
        explored: distinct closed-loop states visited (abstraction state, scheme state,
            automaton states of the spec).
        steps: scheme steps taken (one per explored state and proposal).
        complete: the whole reachable closed loop was explored (no depth bound cut it).
        depth: the depth bound (``None``: unbounded).
        violation: what the last step of ``trace`` broke (one line), or ``""``.
    """

    trace: list[TraceStep] | None
    explored: int
    steps: int
    complete: bool
    depth: int | None
    violation: str = ""


def explore_closed_loop(
    shielding: Shielding,
    abstraction: FiniteAbstraction,
    initial_states: Iterable[State],
    *,
    spec: CompiledSpec | None = None,
    depth: int | None = None,
    max_nodes: int = 1_000_000,
) -> ClosedLoopReport:
    """Explore the reachable closed loop breadth first, against every joint proposal.

    A closed-loop state is (abstraction state, the scheme's :meth:`snapshot`, the automaton
    state of every obligation of ``spec``); the scheme must declare the ``snapshot``
    capability (:mod:`mbds_formal.shields.interface`).
    From each, every joint action is proposed, and every successor the abstraction allows
    for the executed joint action is checked: the abstraction's ``is_safe`` and
    ``is_safe_transition``, and every obligation's explicit automaton
    (:class:`~mbds_formal.shields.obligations.ObligationTracker`: never the shield's BDDs)
    must stay out of its sink; the executed joint action must be a joint action; the
    scheme must answer. The first violation found is one at the least depth.

    Args:
        shielding: the scheme under test (its state is changed by the search).
        abstraction: the abstraction the scheme is meant for.
        initial_states: abstract states over all agents.
        spec: the compiled spec whose automata judge the trace (``None``: the built-in
            predicate alone).
        depth: explore at most this many steps from each initial state (``None``: all).
        max_nodes: give up (ShieldError) after this many closed-loop states.

    Raises:
        ShieldError: the scheme does not declare ``snapshot``, or the search exceeded
            ``max_nodes``.
    """
    if not supports(shielding, "snapshot"):
        raise missing_capability(
            shielding, "snapshot", "the exhaustive closed-loop check (else check_shielding)"
        )
    obligations = [] if spec is None else list(spec.obligations)
    tracker = ObligationTracker(obligations, abstraction)
    proposals = joint_actions(abstraction)
    valid = set(proposals)
    snap_of = shielding.snapshot
    restore = shielding.restore
    parent: dict[_Node, tuple[_Node, JointAction, JointAction] | None] = {}
    explored = steps = 0
    complete = True

    def trace_to(node: _Node, *last: TraceStep) -> list[TraceStep]:
        out = list(last)
        while parent[node] is not None:
            prev, p, b = parent[node]  # type: ignore[misc]
            out.append(TraceStep(prev[0], p, b))
            node = prev
        return list(reversed(out))

    def report(trace: list[TraceStep] | None, why: str = "") -> ClosedLoopReport:
        return ClosedLoopReport(trace, explored, steps, complete and trace is None, depth, why)

    for start in initial_states:
        start = tuple(start)
        if not abstraction.is_safe(start):
            return report([TraceStep(start, None, None)], "unsafe initial state")
        mem = tracker.reset(start)
        bad = tracker.violations(mem)
        if bad:
            return report([TraceStep(start, None, None)], f"{bad[0]} violated in the initial state")
        try:
            shielding.reset(start)
        except MbdsError as e:
            return report([TraceStep(start, None, None)], f"the shield failed: {e}")
        root = (start, snap_of(), mem)
        if root in parent:
            continue
        parent[root] = None
        frontier = [root]
        level = 0
        while frontier:
            if depth is not None and level >= depth:
                complete = False
                break
            nxt_frontier: list[_Node] = []
            for node in frontier:
                state, snap, mem = node
                explored += 1
                if explored > max_nodes:
                    raise ShieldError(
                        f"the closed loop has more than {max_nodes} states: give a --depth"
                    )
                for p in proposals:
                    restore(snap)
                    steps += 1
                    try:
                        executed, _flags = shielding.step(state, p)
                    except MbdsError as e:
                        return report(
                            trace_to(node, TraceStep(state, p, None)), f"the shield failed: {e}"
                        )
                    executed = tuple(executed)
                    here = TraceStep(state, p, executed)
                    if executed not in valid:
                        return report(trace_to(node, here), f"{executed} is not a joint action")
                    after = snap_of()
                    for succ in sorted(abstraction.successors(state, executed)):
                        if not abstraction.is_safe(succ):
                            why = "unsafe state (the abstraction's predicate)"
                        elif not abstraction.is_safe_transition(state, executed, succ):
                            why = "unsafe transition (the abstraction's predicate)"
                        else:
                            tracker.memory = mem
                            nmem = tracker.advance(succ)
                            bad = tracker.violations(nmem)
                            why = f"obligation {bad[0]} violated" if bad else ""
                            if not why:
                                child = (succ, after, nmem)
                                if child not in parent:
                                    parent[child] = (node, p, executed)
                                    nxt_frontier.append(child)
                                continue
                        return report(trace_to(node, here, TraceStep(succ, None, None)), why)
            frontier = nxt_frontier
            level += 1
    return report(None)


def check_shielding(
    shielding: Shielding,
    abstraction: FiniteAbstraction,
    initial_states: Iterable[State],
    depth: int,
    *,
    spec: CompiledSpec | None = None,
    max_nodes: int = 200_000,
) -> list[TraceStep] | None:
    """Search for a reachable safety violation of the closed loop within ``depth`` steps.

    A violation is: an unsafe state (``is_safe`` false), an unsafe transition
    (``is_safe_transition`` false), an obligation of ``spec`` whose explicit automaton
    reaches its sink, an executed joint action that is not a joint action of the
    agents, or the shield failing to answer (raising). Schemes that declare the
    ``snapshot`` capability (:mod:`mbds_formal.shields.interface`) are searched by
    :func:`explore_closed_loop`; others by replaying every prefix from ``reset``.

    Args:
        shielding: the scheme under test (its state is changed by the search).
        abstraction: the abstraction the scheme is meant for.
        initial_states: abstract states over all agents.
        depth: how many steps to explore from each initial state.
        spec: the compiled spec whose automata judge the trace.
        max_nodes: give up (ShieldError) after this many explored steps.

    Returns:
        A counterexample trace, or ``None`` if no violation is reachable within ``depth``.

    Raises:
        ShieldError: the search exceeded ``max_nodes``.
    """
    if supports(shielding, "snapshot"):
        return explore_closed_loop(
            shielding, abstraction, initial_states, spec=spec, depth=depth, max_nodes=max_nodes
        ).trace
    return _replay_search(shielding, abstraction, initial_states, depth, spec, max_nodes)


def _replay_search(
    shielding: Shielding,
    abstraction: FiniteAbstraction,
    initial_states: Iterable[State],
    depth: int,
    spec: CompiledSpec | None,
    max_nodes: int,
) -> list[TraceStep] | None:
    """Depth-first search replaying every prefix (for schemes without snapshots)."""
    proposals = joint_actions(abstraction)
    valid = set(proposals)
    tracker = ObligationTracker([] if spec is None else spec.obligations, abstraction)
    budget = [max_nodes]
    todo: list[tuple[State, list[TraceStep], list[tuple[State, JointAction]], int, tuple]] = []
    for start in initial_states:
        start = tuple(start)
        if not abstraction.is_safe(start):
            return [TraceStep(start, None, None)]
        mem = tracker.reset(start)
        if tracker.violations(mem):
            return [TraceStep(start, None, None)]
        try:
            shielding.reset(start)
        except MbdsError:
            return [TraceStep(start, None, None)]
        todo.append((start, [], [], depth, mem))
        while todo:
            state, trace, prefix, left, mem = todo.pop()
            if left == 0:
                continue
            for p in proposals:
                budget[0] -= 1
                if budget[0] < 0:
                    raise ShieldError(f"closed-loop check exceeded {max_nodes} steps; lower depth")
                shielding.reset(start)
                for s, q in prefix:
                    shielding.step(s, q)
                try:
                    executed, _flags = shielding.step(state, p)
                except MbdsError:
                    return [*trace, TraceStep(state, p, None)]
                executed = tuple(executed)
                step = TraceStep(state, p, executed)
                if executed not in valid:
                    return [*trace, step]
                for nxt in sorted(abstraction.successors(state, executed)):
                    tracker.memory = mem
                    nmem = tracker.advance(nxt)
                    if (
                        not abstraction.is_safe(nxt)
                        or not abstraction.is_safe_transition(state, executed, nxt)
                        or tracker.violations(nmem)
                    ):
                        return [*trace, step, TraceStep(nxt, None, None)]
                    todo.append((nxt, [*trace, step], [*prefix, (state, p)], left - 1, nmem))
    return None
