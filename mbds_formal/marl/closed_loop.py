"""A shield (or none) in closed loop with scripted proposals on the gridworld abstraction.

This is what ``mbds simulate`` runs: no learner and no environment, only the
abstraction. Each step a *proposer* picks a joint action, the shielding scheme
(if any) turns it into the executed one, the abstraction gives the successor,
and a :class:`~mbds_formal.marl.monitor.RuntimeMonitor` reads it. The trace is
the abstraction's: there is no collision resolution, so an unshielded collision
leaves two agents in one cell and the run goes on from there.

Proposers (``make_proposer``):

- ``random`` — every agent's action uniformly from 0..4 (the seeded Generator);
- ``greedy`` — every agent takes a shortest-path step (BFS over the map) toward
  its goal and stays once there; ties between equally short steps are broken at
  random;
- ``adversarial`` — every agent heads for cells that trigger the spec. An agent's
  *hot cells* are the free cells satisfying a *rare* atom of an obligation that
  mentions it: an atom over that agent's variable alone which holds on at most
  half of the free cells (``pos0 = 19`` in a corridor spec, ``pos0 >= 63`` for
  a hall; not ``pos0 != 7``, which holds almost everywhere). An agent with hot
  cells draws one of them uniformly as its target, walks there, waits there
  (every step it keeps the target with probability 3/4) and draws again. An
  agent without hot cells (collision-only specs) chases the nearest other
  agent. Walking means a shortest-path step, ties broken at random.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from mbds_formal.envs.abstraction import JointAction, State
from mbds_formal.envs.gridworld_abstraction import N_ACTIONS, GridworldAbstraction
from mbds_formal.envs.gridworld_maps import Cell
from mbds_formal.errors import MbdsError, ShieldError
from mbds_formal.games.explicit import eval_formula
from mbds_formal.ltl.ast import atoms, variables_of
from mbds_formal.marl.monitor import RuntimeMonitor
from mbds_formal.shields.obligations import CompiledSpec

__all__ = [
    "PROPOSALS",
    "Proposer",
    "RandomProposer",
    "GreedyProposer",
    "AdversarialProposer",
    "make_proposer",
    "hot_cells",
    "closed_loop",
]

PROPOSALS = ("random", "greedy", "adversarial")

Proposer = Callable[[State, np.random.Generator], JointAction]
"""``(state, rng) -> proposed joint action``."""


def _distances(ab: GridworldAbstraction, sources: Sequence[int]) -> dict[int, int]:
    """Moves from every free cell to the nearest of ``sources`` (BFS; moves are symmetric)."""
    dist = {s: 0 for s in sources}
    todo = deque(sources)
    while todo:
        c = todo.popleft()
        for a in range(1, N_ACTIONS):
            d = ab.move(c, a)
            if d not in dist:
                dist[d] = dist[c] + 1
                todo.append(d)
    return dist


def _toward(
    ab: GridworldAbstraction, cell: int, dist: dict[int, int], rng: np.random.Generator
) -> int:
    """A shortest-path action from ``cell`` (stay when there, random when unreachable)."""
    if cell not in dist:
        return int(rng.integers(N_ACTIONS))
    if dist[cell] == 0:
        return 0
    far = len(dist) + 1
    best = min(dist.get(ab.move(cell, a), far) for a in range(N_ACTIONS))
    options = [a for a in range(N_ACTIONS) if dist.get(ab.move(cell, a), far) == best]
    return int(options[int(rng.integers(len(options)))])


class RandomProposer:
    """Every agent's action uniformly at random."""

    def __init__(self, ab: GridworldAbstraction) -> None:
        self.n = ab.n_agents

    def __call__(self, state: State, rng: np.random.Generator) -> JointAction:
        return tuple(int(a) for a in rng.integers(N_ACTIONS, size=self.n))


class GreedyProposer:
    """Every agent heads for its goal (cell index) along a shortest path.

    Args:
        ab: the gridworld.
        goals: one goal cell ``(row, col)`` per agent.
    """

    def __init__(self, ab: GridworldAbstraction, goals: Sequence[Cell]) -> None:
        if len(goals) != ab.n_agents:
            raise ShieldError(f"{len(goals)} goals for {ab.n_agents} agents")
        self.ab = ab
        self.goals = tuple(ab.cell_index(g) for g in goals)
        self._dist = [_distances(ab, [g]) for g in self.goals]

    def __call__(self, state: State, rng: np.random.Generator) -> JointAction:
        return tuple(
            _toward(self.ab, int(s[0]), d, rng) for s, d in zip(state, self._dist, strict=True)
        )


def hot_cells(ab: GridworldAbstraction, spec: CompiledSpec, agent: int) -> list[int]:
    """The free cells (indices) satisfying a rare atom about ``agent`` (module docstring)."""
    var = ab.state_variables(agent)[0][0]
    free = [ab.cell_index(c) for c in ab.grid.free_cells]
    out: set[int] = set()
    for o in spec.obligations:
        if agent not in o.agents:
            continue
        for a in atoms(o.formula):
            if variables_of(a) != {var}:
                continue
            try:
                hits = [c for c in free if eval_formula(a, {var: c})]
            except (MbdsError, KeyError):
                continue  # an atom over the next state (primed) says nothing about one cell
            if 0 < len(hits) <= len(free) // 2:
                out.update(hits)
    return sorted(out)


class AdversarialProposer:
    """Agents head for their hot cells, or chase each other (module docstring).

    Args:
        ab: the gridworld.
        spec: the compiled spec whose atoms decide the hot cells.
    """

    KEEP = 0.75
    """Probability that an agent at its target keeps it for one more step."""

    def __init__(self, ab: GridworldAbstraction, spec: CompiledSpec) -> None:
        self.ab = ab
        self.hot = [hot_cells(ab, spec, i) for i in range(ab.n_agents)]
        self._targets: list[int | None] = [None] * ab.n_agents
        self._dist: dict[int, dict[int, int]] = {}

    def _dist_to(self, cell: int) -> dict[int, int]:
        d = self._dist.get(cell)
        if d is None:
            d = self._dist[cell] = _distances(self.ab, [cell])
        return d

    def __call__(self, state: State, rng: np.random.Generator) -> JointAction:
        cells = [int(s[0]) for s in state]
        out = []
        for i, c in enumerate(cells):
            hot = self.hot[i]
            if not hot:
                others = [d for j, d in enumerate(cells) if j != i]
                if not others:
                    out.append(int(rng.integers(N_ACTIONS)))
                    continue
                out.append(_toward(self.ab, c, _distances(self.ab, others), rng))
                continue
            tgt = self._targets[i]
            if tgt is None or (c == tgt and rng.random() >= self.KEEP):
                tgt = self._targets[i] = hot[int(rng.integers(len(hot)))]
            out.append(_toward(self.ab, c, self._dist_to(tgt), rng))
        return tuple(out)


def make_proposer(
    kind: str,
    ab: GridworldAbstraction,
    *,
    spec: CompiledSpec,
    goals: Sequence[Cell],
) -> Proposer:
    """The proposer called ``kind`` (one of :data:`PROPOSALS`).

    Raises:
        ShieldError: an unknown kind.
    """
    if kind == "random":
        return RandomProposer(ab)
    if kind == "greedy":
        return GreedyProposer(ab, goals)
    if kind == "adversarial":
        return AdversarialProposer(ab, spec)
    raise ShieldError(f"unknown proposals {kind!r}: expected one of {', '.join(PROPOSALS)}")


def _jsonable(v: Any) -> Any:
    if isinstance(v, bool | str) or v is None:
        return v
    if isinstance(v, int | np.integer):
        return int(v)
    return str(v)


def closed_loop(
    ab: GridworldAbstraction,
    start: State,
    steps: int,
    propose: Proposer,
    rng: np.random.Generator,
    monitor: RuntimeMonitor,
    shielding: Any = None,
) -> Iterator[dict[str, Any]]:
    """Run ``steps`` steps from ``start`` and yield one trace record per state.

    Records are ``{"t", "state", "proposed", "executed", "replaced", "violations"}``:
    ``state`` is the valuation of the abstraction's variables after the step
    (``{"pos0": 63, ...}``), ``violations`` the obligations the monitor saw violated
    by the step. The first record (``t = 0``) is the initial state, with empty
    action lists. If the scheme raises :class:`~mbds_formal.errors.ShieldError` (no
    safe action), the proposal is executed, the record gets ``"error"``, and the
    run stops after it.

    Args:
        ab: the gridworld abstraction.
        start: the initial state.
        steps: how many steps (>= 0).
        propose: the proposer.
        rng: its random source (and the environment's, for a nondeterministic successor).
        monitor: reads every state (reset here).
        shielding: a scheme (``reset(state)``, ``step(state, proposed)``), or ``None``.
    """
    state = tuple(start)
    names = monitor.reset(state)
    if shielding is not None:
        shielding.reset(state)
    yield {
        "t": 0,
        "state": {k: _jsonable(v) for k, v in ab.valuation(state).items()},
        "proposed": [],
        "executed": [],
        "replaced": [],
        "violations": names,
    }
    for t in range(1, steps + 1):
        proposed = tuple(int(a) for a in propose(state, rng))
        error = None
        if shielding is None:
            executed, replaced = proposed, (False,) * len(proposed)
        else:
            try:
                out, flags = shielding.step(state, proposed)
                executed = tuple(int(a) for a in out)
                replaced = tuple(bool(f) for f in flags)
            except ShieldError as e:
                executed, replaced, error = proposed, (False,) * len(proposed), str(e)
        successors = sorted(ab.successors(state, executed))
        nxt = (
            successors[0]
            if len(successors) == 1
            else successors[int(rng.integers(len(successors)))]
        )
        names = monitor.step(state, executed, nxt)
        state = nxt
        rec: dict[str, Any] = {
            "t": t,
            "state": {k: _jsonable(v) for k, v in ab.valuation(state).items()},
            "proposed": list(proposed),
            "executed": list(executed),
            "replaced": list(replaced),
            "violations": names,
        }
        if error is not None:
            rec["error"] = error
        yield rec
        if error is not None:
            return
