"""The explicit Mealy machine of a k-step shield: enumeration, joint-action codes, an
independent check, and DOT.

A machine is the explicit Mealy machine of one k-step shield enumerated from
its anchor (state 0, at ``t = 0``): states are ``(t, cells of the group's
agents)`` for ``t = 0 .. k-1`` (cells as ``row * cols + col``); an edge ``[src,
output, dst, inputs]`` says that in state ``src`` every proposed joint action in
``inputs`` is executed as ``output`` and leads to state ``dst`` (``-1`` after
the last step of the horizon, where the shield is recomputed). Joint actions are
codes: agent actions (the gridworld's ``N_ACTIONS``: 0 stay, 1 up, 2 down, 3 left,
4 right) as base-``N_ACTIONS`` digits, the group's first agent most significant. In
every state the inputs of all edges are exactly ``0 .. N_ACTIONS^m - 1``, each once.

Machines are stored in shield files (:mod:`mbds_formal.shields.files`) and built from
a scheme's shields by :func:`mbds_formal.shields.schemes.synthesize`.
:func:`verify_machine` checks one against the explicit gridworld and the spec's
explicit automata, never the BDDs it was built from.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypeVar

from mbds_formal.envs.gridworld_abstraction import N_ACTIONS, GridworldAbstraction
from mbds_formal.errors import ShieldError
from mbds_formal.shields.kstep import nearest
from mbds_formal.shields.obligations import Obligation

if TYPE_CHECKING:
    from mbds_formal.shields.files import ShieldFile

__all__ = [
    "MealyMachine",
    "encode_action",
    "decode_action",
    "enumerate_mealy",
    "to_dot",
    "verify_machine",
    "intern_state",
]

Cells = tuple[int, ...]
K = TypeVar("K")


def intern_state(key: K, ids: dict[K, int], states: list[K], max_states: int, too_many: str) -> int:
    """The number of state ``key``: a new one, appended to ``states``, the first time.

    Raises:
        ShieldError: ``too_many``, where a new state would pass ``max_states``.
    """
    d = ids.get(key)
    if d is None:
        if len(states) >= max_states:
            raise ShieldError(too_many)
        d = ids[key] = len(states)
        states.append(key)
    return d


def encode_action(joint: Sequence[int]) -> int:
    """The code of a joint action (base-``N_ACTIONS`` digits, first agent most significant)."""
    code = 0
    for a in joint:
        code = code * N_ACTIONS + int(a)
    return code


def decode_action(code: int, m: int) -> tuple[int, ...]:
    """The joint action of ``m`` agents with ``code``."""
    out = []
    for _ in range(m):
        code, a = divmod(code, N_ACTIONS)
        out.append(a)
    return tuple(reversed(out))


@dataclass
class MealyMachine:
    """The explicit Mealy machine of one k-step shield (module docstring).

    ``monitors`` names the spec obligations with memory that the shield carries;
    ``memory[n]`` is their automaton states in state ``n`` (empty tuples when none).
    """

    group: tuple[int, ...]
    states: list[tuple[int, Cells]]
    edges: list[tuple[int, int, int, tuple[int, ...]]]
    monitors: tuple[str, ...] = ()
    memory: list[tuple[int, ...]] = field(default_factory=list)

    def memory_of(self, n: int) -> tuple[int, ...]:
        return self.memory[n] if self.memory else ()

    def changed(self) -> tuple[int, list[int]]:
        """(inputs whose output differs, per agent of the group: inputs changing its action)."""
        m = len(self.group)
        total, per = 0, [0] * m
        for _src, out, _dst, inputs in self.edges:
            oa = decode_action(out, m)
            for code in inputs:
                if code == out:
                    continue
                total += 1
                for n, (p, a) in enumerate(zip(decode_action(code, m), oa, strict=True)):
                    per[n] += p != a
        return total, per


def enumerate_mealy(
    allowed: Callable[..., frozenset],
    base: GridworldAbstraction,
    group: Sequence[int],
    start: Cells,
    k: int,
    *,
    monitors: Sequence[Obligation] = (),
    memory: tuple[int, ...] = (),
    max_states: int = 20_000,
) -> MealyMachine:
    """Enumerate a k-step shield's Mealy machine from its anchor ``start`` (``t = 0``).

    Args:
        allowed: ``(t, cells, memory) -> safe joint actions`` of the shield (``memory``:
            the automaton states of ``monitors``; ``(t, cells)`` when there are none).
        base: the gridworld (for successors).
        group: the agents (global ids) the machine is for.
        start: their cells.
        k: the horizon.
        monitors: the carried obligations with memory, stepped explicitly on each
            successor (their automaton states are part of the machine's states).
        memory: their automaton states at the anchor.
        max_states: refuse larger machines (ShieldError) — lower ``k`` or the agents.
    """
    m = len(group)
    group = tuple(group)
    ranks = [{a: a for a in range(N_ACTIONS)} for _ in range(m)]
    first = (0, tuple(start), tuple(memory))
    ids: dict[tuple[int, Cells, tuple[int, ...]], int] = {first: 0}
    states: list[tuple[int, Cells, tuple[int, ...]]] = [first]
    edges: list[tuple[int, int, int, tuple[int, ...]]] = []
    props = list(itertools.product(range(N_ACTIONS), repeat=m))
    too_many = (
        f"the Mealy machine has more than {max_states} states: lower k or the number of agents"
    )
    n = 0
    while n < len(states):
        t, cells, mem = states[n]
        ok = allowed(t, cells, mem) if monitors else allowed(t, cells)
        if not ok:
            raise ShieldError(f"no safe joint action at step {t} in cells {cells}")
        by_out: dict[tuple[int, ...], list[int]] = {}
        for p in props:
            by_out.setdefault(nearest(p, ok, ranks), []).append(encode_action(p))
        for out in sorted(by_out):
            nxt = tuple(base.move(c, a) for c, a in zip(cells, out, strict=True))
            if t + 1 < k:
                if monitors:
                    val = base.valuation(tuple((c,) for c in nxt), group)
                    nmem = tuple(o.step(q, val) for o, q in zip(monitors, mem, strict=True))
                else:
                    nmem = ()
                dst = intern_state((t + 1, nxt, nmem), ids, states, max_states, too_many)
            else:
                dst = -1
            edges.append((n, encode_action(out), dst, tuple(by_out[out])))
        n += 1
    return MealyMachine(
        group,
        [(t, c) for t, c, _ in states],
        edges,
        tuple(o.name for o in monitors),
        [q for *_, q in states] if monitors else [],
    )


# ---------------------------------------------------------------- DOT


def machine_dot(
    states: Sequence[str],
    edges: Sequence[tuple[int, Sequence[int], str, Sequence[int] | None]],
    max_inputs: int = 6,
) -> str:
    """Graphviz DOT of a machine: one box per state label, one node ``recompute``, and
    per edge ``(source, inputs, output label, targets)`` an arrow ``inputs / output``
    to each target state (to ``recompute`` where ``targets`` is None). Long input lists are
    cut to ``max_inputs`` codes followed by ``…(+n)``."""
    lines = ["digraph shield {", "  rankdir=LR;", '  node [shape=box, fontname="monospace"];']
    for n, label in enumerate(states):
        lines.append(f'  s{n} [label="{label}"];')
    lines.append('  end [shape=doublecircle, label="recompute"];')
    for src, inputs, out_s, targets in edges:
        shown = ",".join(str(c) for c in inputs[:max_inputs])
        if len(inputs) > max_inputs:
            shown += f"…(+{len(inputs) - max_inputs})"
        for target in ["end"] if targets is None else [f"s{d}" for d in targets]:
            lines.append(f'  s{src} -> {target} [label="{shown} / {out_s}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def to_dot(mm: MealyMachine, cols: int, *, max_inputs: int = 6) -> str:
    """The Mealy machine in Graphviz DOT: nodes ``t: (r,c) ..``, edges ``inputs / output``.

    Long input lists are cut to ``max_inputs`` codes followed by ``…(+n)``.
    """
    m = len(mm.group)
    labels = [
        f"t={t}: " + " ".join(f"({c // cols},{c % cols})" for c in cells) for t, cells in mm.states
    ]
    edges = [
        (src, inputs, "".join(str(a) for a in decode_action(out, m)), None if dst < 0 else [dst])
        for src, out, dst, inputs in mm.edges
    ]
    return machine_dot(labels, edges, max_inputs)


# ---------------------------------------------------------------- independent check


def verify_machine(sf: ShieldFile, mm: MealyMachine) -> list | None:
    """Explore the machine from its start over every proposal, against the explicit gridworld
    and the explicit automata of the file's spec.

    Uses only the map (``GridworldAbstraction.move``, its obstacles) and the spec's
    automata stepped on the cells (:class:`~mbds_formal.shields.obligations.Obligation`)
    — never the BDDs. A violation is: an output that puts an agent on an obstacle or two
    agents in one cell, two agents swapping cells, an obligation of the group's agents
    whose automaton reaches its sink, a missing or repeated input, or an edge whose
    target is not the successor state (at ``t + 1`` with the stepped automaton states,
    or ``-1`` at the horizon).

    Returns:
        ``None`` if none is reachable, else the trace ``[(t, cells, input, output), ..]``
        leading to it, its last element followed by a one-line reason string.
    """
    ab = GridworldAbstraction(sf.grid, sf.agents)
    m = len(mm.group)
    group = tuple(mm.group)
    compiled = sf.compiled(ab)
    carried = [] if compiled is None else compiled.carried(group, builtin=False)
    by_name = {o.name: o for o in carried}
    missing = [x for x in mm.monitors if x not in by_name]
    if missing:
        return [(0, mm.states[0][1], None, None), f"unknown obligation {missing[0]} in the machine"]
    lacking = [o.name for o in carried if o.kind == "monitor" and o.name not in mm.monitors]
    if lacking:
        return [(0, mm.states[0][1], None, None), f"no automaton states for {lacking[0]}"]
    where = {x: n for n, x in enumerate(mm.monitors)}
    out_edges: dict[int, list] = {}
    for e in mm.edges:
        out_edges.setdefault(e[0], []).append(e)
    parent: dict[int, tuple[int, int, int] | None] = {0: None}

    def trace(n: int, last: tuple, why: str) -> list[tuple | str]:
        steps: list[tuple | str] = [last]
        while parent[n] is not None:
            src, inp, out = parent[n]  # type: ignore[misc]
            t, cells = mm.states[src]
            steps.append((t, cells, decode_action(inp, m), decode_action(out, m)))
            n = src
        return [*reversed(steps), why]

    def val(cells: Cells) -> dict:
        return ab.valuation(tuple((c,) for c in cells), group)

    # the automaton state of every carried obligation: stored for the monitors; for the
    # memoryless ones (invariants, one-step formulas) a function of the last cells
    def automata(n: int) -> dict[str, int]:
        cells = mm.states[n][1]
        mem = mm.memory_of(n)
        out = {}
        for o in carried:
            out[o.name] = mem[where[o.name]] if o.name in where else o.start(val(cells))
        return out

    todo = [0]
    while todo:
        n = todo.pop()
        t, cells = mm.states[n]
        here = (t, cells, None, None)
        if len(set(cells)) != m or any(c in ab.obstacle_cells for c in cells):
            return trace(n, here, "unsafe state")
        qs = automata(n)
        bad = [o.name for o in carried if o.violated(qs[o.name])]
        if bad:
            return trace(n, here, f"obligation {bad[0]} violated")
        codes = sorted(c for e in out_edges.get(n, []) for c in e[3])
        if codes != list(range(N_ACTIONS**m)):
            return trace(n, here, "inputs missing or repeated")
        for _src, out, dst, inputs in out_edges.get(n, []):
            act = decode_action(out, m)
            nxt = tuple(ab.move(c, a) for c, a in zip(cells, act, strict=True))
            step = (t, cells, decode_action(inputs[0], m), act)
            if len(set(nxt)) != m or any(c in ab.obstacle_cells for c in nxt):
                return trace(n, step, f"collision or obstacle after {act}: cells {nxt}")
            for i, j in itertools.combinations(range(m), 2):
                if nxt[i] == cells[j] and nxt[j] == cells[i]:
                    return trace(n, step, f"agents {mm.group[i]} and {mm.group[j]} swap cells")
            v_next = val(nxt)
            after = {o.name: o.step(qs[o.name], v_next) for o in carried}
            broken = [o for o in carried if o.violated(after[o.name])]
            if broken:
                o = broken[0]
                return trace(n, step, f"obligation {o.name} ({o.where()}) violated after {act}")
            nmem = tuple(after[x] for x in mm.monitors)
            want = (t + 1, nxt, nmem) if t + 1 < sf.k else None
            got = None if dst < 0 else (*mm.states[dst], mm.memory_of(dst))
            if got != want:
                return trace(n, step, f"edge leads to {got}, the gridworld to {want}")
            if dst >= 0 and dst not in parent:
                parent[dst] = (n, inputs[0], out)
                todo.append(dst)
    return None
