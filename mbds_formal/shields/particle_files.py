"""Particle-world shield files: the dynamic shields of a start state, as explicit machines.

``mbds synth --env spread|adversary`` writes one (JSON, ``"format":
"mbds-particle-shield", "version": 1``)::

    {"format": "mbds-particle-shield", "version": 1,
     "env": {"name": "spread", "agents": 4, "brake": false, "max_cycles": 25},
     "abstraction": {"kind": "given" | "learned", "position_resolution": 0.05,
                     "velocity_resolution": 0.25, "rest_cells": 6, "clearance": 0.01,
                     "extent": 8.0, "horizon": 25,
                     "model": {"file": "model.pt", "sha256": "..."}},   # learned only
     "k": 2, "duration": 1, "terminal": true, "radius": 4, "seed": 0,
     "start": {"positions": [[x, y], ...], "velocities": [[vx, vy], ...],
               "cells": [[x, y, vx, vy], ...]},
     "actions": 5,
     "machines": [{"group": [0, 2], "states": [[t, [[x, y, vx, vy], ...]], ...],
                   "edges": [[src, output, dst, [input, ...]], ...]}, ...]}

What a machine is. The particle worlds shield with dynamic shielding
(:class:`~mbds_formal.shields.dynamic.DynamicShielding`) over a finite abstraction of
the plane (:class:`~mbds_formal.envs.particle_abstraction.ParticleAbstraction`, or the
learned one of a world model). A machine is one group shield of the start state's
groups, *as it runs*: from the group's cells at the start (state 0, ``t = 0``) over
every joint proposal, for ``duration`` steps, after which the scheme re-clusters and
recomputes its shields (``dst = -1``). With the particle worlds' default
``duration = 1`` a machine is one state: the shield's answer to every proposal at the
start, which is exactly what runs (the look-ahead ``k`` is inside that answer).
States are ``(t, cells)`` with every agent's ``x, y, vx, vy`` cells in the abstraction's
global frame; joint actions are codes, agent actions (mpe2's 0 stay, 1 left, 2 right,
3 down, 4 up, and 5 brake when ``actions`` is 6) as base-``actions`` digits, the
group's first agent most significant. The abstraction is nondeterministic, so an edge
with ``t + 1 < duration`` lists every successor state (``dst`` a list of state
indices). The inputs of a state's edges are exactly ``0 .. actions^m - 1``, each once.

:func:`verify` checks a machine against the abstraction's explicit successors and
collision predicate, and the terminal condition's definition, never the tables the
shield was computed from (``mbds check``). Loading validates every field
(:class:`~mbds_formal.errors.FormatError`, with a JSON path); nothing is unpickled.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mbds_formal.envs.abstraction import Group
from mbds_formal.errors import ShieldError
from mbds_formal.shields.files import _V, _read_text, machines_json
from mbds_formal.shields.mealy import intern_state, machine_dot

__all__ = [
    "FORMAT",
    "VERSION",
    "ParticleMachine",
    "ParticleShieldFile",
    "is_particle_file",
    "synthesize",
    "verify",
    "dump_json",
    "save",
    "loads",
    "load",
    "summary",
    "to_dot",
]

FORMAT = "mbds-particle-shield"
VERSION = 1
ENVS = ("spread", "adversary")


def encode(joint: Sequence[int], base: int) -> int:
    """The code of a joint action (base-``base`` digits, first agent most significant)."""
    code = 0
    for a in joint:
        code = code * base + int(a)
    return code


def decode(code: int, m: int, base: int) -> tuple[int, ...]:
    """The joint action of ``m`` agents with ``code``."""
    out = []
    for _ in range(m):
        code, a = divmod(code, base)
        out.append(a)
    return tuple(reversed(out))


Cells = tuple[tuple[int, int, int, int], ...]
Edge = tuple[int, int, int | tuple[int, ...], tuple[int, ...]]
"""``(src, output code, -1 or the successor states' indices, input codes)``."""


@dataclass
class ParticleMachine:
    """One group shield as it runs for ``duration`` steps (module docstring)."""

    group: Group
    states: list[tuple[int, Cells]]
    edges: list[Edge]


@dataclass
class ParticleShieldFile:
    """The contents of a particle-world shield file (module docstring)."""

    env: str
    agents: int
    brake: bool
    max_cycles: int
    abstraction: dict[str, Any]
    k: int
    duration: int
    terminal: bool
    radius: int
    seed: int
    positions: list[list[float]]
    velocities: list[list[float]]
    cells: Cells
    actions: int
    machines: list[ParticleMachine] = field(default_factory=list)

    @property
    def learned(self) -> bool:
        return self.abstraction.get("kind") == "learned"


def abstraction_record(ab: Any) -> dict[str, Any]:
    """What a file records of the abstraction its shields ran on (its cells and frame)."""
    m = ab.model
    return {
        "position_resolution": float(m.hp),
        "velocity_resolution": float(m.hv),
        "rest_cells": int(m.rest_cells),
        "clearance": float(m.clearance),
        "extent": float(ab.extent),
        "horizon": int(ab.horizon),
    }


# ---------------------------------------------------------------- synthesis


def synthesize(
    ab: Any,
    start: Any,
    k: int,
    *,
    duration: int = 1,
    terminal: bool = True,
    radius: int | None = None,
    max_states: int = 20_000,
) -> tuple[int, list[ParticleMachine]]:
    """The machines of the dynamic shields at the abstract ``start`` (module docstring).

    Each group shield of :class:`~mbds_formal.shields.dynamic.DynamicShielding` reset at
    ``start`` is asked for every joint proposal (``decide``: what the scheme executes)
    in every state its group reaches under those answers for ``duration`` steps.

    Returns:
        the clustering radius used, and the machines, one per group, by group.

    Raises:
        ShieldError: a group with no safe joint action at some state (its shield would
            fall back to braking or coasting, which a machine does not hold: draw another
            start), or a machine above ``max_states``.
    """
    from mbds_formal.shields.dynamic import DynamicShielding
    from mbds_formal.shields.local import NoSafeJointAction

    sh = DynamicShielding(ab, k, duration=duration, terminal=terminal, radius=radius)
    state = tuple(start)
    sh.reset(state)
    out = []
    for g, (gs, _t) in sorted([*sh.shields.items(), *sh.free.items()], key=lambda e: e[0]):
        props = list(itertools.product(*(ab.actions(i) for i in g)))
        base = len(ab.actions(g[0]))
        first: tuple[int, Cells] = (0, tuple(state[i] for i in g))
        ids = {first: 0}
        states = [first]
        edges: list[Edge] = []
        too_many = (
            f"the machine of group {list(g)} has more than {max_states} states: lower "
            "--duration, or raise --max-states"
        )
        n = 0
        while n < len(states):
            t, cells = states[n]
            by_out: dict[tuple[int, ...], list[int]] = {}
            for p in props:
                try:
                    o = tuple(gs.decide(t, cells, p))
                except NoSafeJointAction:
                    raise ShieldError(
                        f"group {list(g)} has no safe joint action at step {t} in cells "
                        f"{[list(c) for c in cells]} (the shield would brake or coast there, "
                        "which a machine does not hold): draw another start with --seed"
                    ) from None
                by_out.setdefault(o, []).append(encode(p, base))
            for o in sorted(by_out):
                dst: int | tuple[int, ...] = -1
                if t + 1 < duration:
                    nxt = []
                    for s in sorted(ab.successors(cells, o, g)):
                        key = (t + 1, tuple(s))
                        nxt.append(intern_state(key, ids, states, max_states, too_many))
                    dst = tuple(nxt)
                edges.append((n, encode(o, base), dst, tuple(by_out[o])))
            n += 1
        out.append(ParticleMachine(tuple(g), states, edges))
    return sh.radius, out


# ---------------------------------------------------------------- the independent check


def verify(sf: ParticleShieldFile, mm: ParticleMachine, ab: Any) -> list | None:
    """Explore a machine from its start over every proposal, against the explicit abstraction.

    Uses only ``ab.successors`` and ``ab.is_safe`` (the cells and the collision
    predicate) and, with the terminal condition, the condition's definition ``T`` per
    pair (:meth:`~mbds_formal.envs.particle_abstraction.PairwiseTables.brake_invariant`:
    both agents braking, or coasting, from here on never collide): never the pair tables
    the shield decided with. A violation is: a state that is not the start's cells at
    ``t = 0``, an unsafe state, a missing or repeated input, an output after which some
    successor collides, with the terminal condition a pair that satisfies ``T`` before
    an output and not at some successor (certified pairs must stay certified: that is
    why the shield recomputed at the successor still has a safe joint action), a pair
    that plays the plain k-step game (no terminal condition, or a pair not certified:
    the coasting fallback's crowded starts) and may collide in the step after some
    successor while that step is within ``k``, with the brake a pair that does not
    satisfy ``T`` at the start, or an edge whose successor list is not the abstraction's
    successors (``-1`` exactly at ``t + 1 = duration``).

    The plain game's next step is checked over *every* action of both agents, on
    positions: an agent's next cells do not depend on its action (positions move with
    the old velocity), so for ``k = 2`` (the particle worlds' default) this is the
    game's whole horizon, exactly; for larger ``k`` the steps after it are not checked.

    Returns:
        ``None`` if none is reachable, else the trace ``[(t, cells, input, output), ..]``
        leading to it, followed by a one-line reason string.
    """
    from mbds_formal.envs.particle_abstraction import PairwiseTables

    g = tuple(mm.group)
    m = len(g)
    base = sf.actions
    tables = PairwiseTables(ab.model, 1, terminal=True, horizon=ab.horizon)

    memo: dict[tuple, bool] = {}

    def pair_ok(a: tuple, b: tuple) -> bool:
        """``T`` at the pair state of agents in cells ``a`` and ``b`` (memoised)."""
        p = (int(b[0]) - int(a[0]), int(b[1]) - int(a[1]))
        key = (p, (int(a[2]), int(a[3])), (int(b[2]), int(b[3])))
        hit = memo.get(key)
        if hit is None:
            hit = memo[key] = tables.brake_invariant(*key)
        return hit

    reach: dict[tuple[int, tuple], frozenset[tuple[int, int]]] = {}

    def positions_next(i: int, c: tuple) -> frozenset[tuple[int, int]]:
        """Agent ``g[i]``'s cells one step after ``c``, under any of its actions."""
        key = (i, tuple(c))
        hit = reach.get(key)
        if hit is None:
            hit = reach[key] = frozenset(
                (int(s[0]), int(s[1]))
                for a in ab.actions(g[i])
                for (s,) in ab.successors((c,), (a,), (g[i],))
            )
        return hit

    ahead: dict[tuple, bool] = {}

    def next_step_safe(i: int, j: int, a: tuple, b: tuple) -> bool:
        """Whether agents ``g[i]`` in ``a`` and ``g[j]`` in ``b`` cannot collide one step
        later, whatever they do (memoised on the relative cells and velocities)."""
        key = (i, j, int(b[0]) - int(a[0]), int(b[1]) - int(a[1]), tuple(a[2:]), tuple(b[2:]))
        hit = ahead.get(key)
        if hit is None:
            pa, pb = positions_next(i, a), positions_next(j, b)
            hit = ahead[key] = all(
                ab.is_safe(((x0, y0, 0, 0), (x1, y1, 0, 0)), (g[i], g[j]))
                for x0, y0 in pa
                for x1, y1 in pb
            )
        return hit

    def certified(cells: Cells) -> set[tuple[int, int]]:
        return {
            (i, j) for i, j in itertools.combinations(range(m), 2) if pair_ok(cells[i], cells[j])
        }

    out_edges: dict[int, list[Edge]] = {}
    for e in mm.edges:
        out_edges.setdefault(e[0], []).append(e)
    parent: dict[int, tuple[int, int, int] | None] = {0: None}

    def trace(n: int, last: tuple, why: str) -> list:
        steps: list = [last]
        while parent[n] is not None:
            src, inp, o = parent[n]  # type: ignore[misc]
            t, cells = mm.states[src]
            steps.append((t, cells, decode(inp, m, base), decode(o, m, base)))
            n = src
        return [*reversed(steps), why]

    t0, c0 = mm.states[0]
    want0 = tuple(tuple(sf.cells[i]) for i in g)
    if t0 != 0 or tuple(c0) != want0:
        return [(t0, c0, None, None), f"the start state is not the group's start cells {want0}"]
    if sf.terminal and sf.brake:
        every = set(itertools.combinations(range(m), 2))
        lacking = sorted(every - certified(c0))
        if lacking:
            i, j = lacking[0]
            return [
                (t0, c0, None, None),
                f"agents {g[i]} and {g[j]} cannot brake to rest without colliding at the start",
            ]
    todo = [0]
    while todo:
        n = todo.pop()
        t, cells = mm.states[n]
        here = (t, cells, None, None)
        if not ab.is_safe(cells, g):
            return trace(n, here, "unsafe state")
        codes = sorted(c for e in out_edges.get(n, []) for c in e[3])
        if codes != list(range(base**m)):
            return trace(n, here, "inputs missing or repeated")
        before = certified(cells) if sf.terminal else set()
        for _src, o, dst, inputs in out_edges.get(n, []):
            act = decode(o, m, base)
            step = (t, cells, decode(inputs[0], m, base), act)
            # the successors are the product of the agents' own; safety and T are pairwise,
            # so every successor passes iff every pair passes on its two agents' product
            per = [
                sorted(c for (c,) in ab.successors((cells[i],), (act[i],), (g[i],)))
                for i in range(m)
            ]
            for i, j in itertools.combinations(range(m), 2):
                for a, b in itertools.product(per[i], per[j]):
                    if not ab.is_safe((a, b), (g[i], g[j])):
                        why = f"agents {g[i]} and {g[j]} may collide after {list(act)}"
                        return trace(n, step, f"{why}: cells {list(a)}, {list(b)}")
                    if (i, j) not in before and t + 1 < sf.k and not next_step_safe(i, j, a, b):
                        return trace(
                            n,
                            step,
                            f"agents {g[i]} and {g[j]} may collide two steps after {list(act)} "
                            f"(from cells {list(a)}, {list(b)}), within the look-ahead k={sf.k}",
                        )
                    if (i, j) in before and not pair_ok(a, b):
                        return trace(
                            n,
                            step,
                            f"agents {g[i]} and {g[j]} lose the terminal condition after "
                            f"{list(act)} (at cells {list(a)}, {list(b)} their fallback "
                            "collides)",
                        )
            if t + 1 < sf.duration:
                listed = () if isinstance(dst, int) else dst
                got = {mm.states[d] for d in listed}
                sets = [set(x) for x in per]
                size = math.prod(len(x) for x in per)
                if (
                    len(listed) != size
                    or len(got) != size
                    or any(
                        u != t + 1 or any(c not in sets[i] for i, c in enumerate(cs))
                        for u, cs in got
                    )
                ):
                    return trace(n, step, "the edge's successors are not the abstraction's")
                for d in listed:
                    if d not in parent:
                        parent[d] = (n, inputs[0], o)
                        todo.append(d)
            elif dst != -1:
                return trace(n, step, f"an edge past the duration ({sf.duration} steps)")
    return None


# ---------------------------------------------------------------- writing


def _header(sf: ParticleShieldFile) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "version": VERSION,
        "env": {
            "name": sf.env,
            "agents": sf.agents,
            "brake": sf.brake,
            "max_cycles": sf.max_cycles,
        },
        "abstraction": sf.abstraction,
        "k": sf.k,
        "duration": sf.duration,
        "terminal": sf.terminal,
        "radius": sf.radius,
        "seed": sf.seed,
        "start": {
            "positions": sf.positions,
            "velocities": sf.velocities,
            "cells": [list(c) for c in sf.cells],
        },
        "actions": sf.actions,
    }


def dump_json(sf: ParticleShieldFile) -> str:
    """The file as JSON text (one state and one edge per line)."""
    head = ",\n".join(f" {json.dumps(k)}: {json.dumps(v)}" for k, v in _header(sf).items())
    machines: list[tuple[Any, dict[str, Any], list, list]] = [
        (
            mm.group,
            {},
            [[t, [list(c) for c in cells]] for t, cells in mm.states],
            [[s, o, d if d == -1 else list(d), list(i)] for s, o, d, i in mm.edges],  # type: ignore[arg-type]
        )
        for mm in sf.machines
    ]
    return machines_json("{\n" + head, machines)


def save(sf: ParticleShieldFile, path: str | Path) -> None:
    """Write ``sf`` to ``path`` as JSON (atomically).

    Raises:
        ShieldError: a path ending in ``.npz`` (particle shield files are JSON only).
    """
    from mbds_formal.fileio import atomic_write

    if Path(path).suffix == ".npz":
        raise ShieldError(
            "particle-world shield files are JSON: write to a .json file", file=str(path)
        )
    atomic_write(dump_json(sf), Path(path))


# ---------------------------------------------------------------- reading


def is_particle_file(doc: Any) -> bool:
    """Whether a parsed JSON document says it is a particle-world shield file."""
    return isinstance(doc, dict) and doc.get("format") == FORMAT


def _number(v: _V, x: Any, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise v.fail(where, f"expected a number, got {type(x).__name__}")
    return float(x)


def _pairs(v: _V, raw: Any, where: str, n: int) -> list[list[float]]:
    if not isinstance(raw, list) or len(raw) != n:
        raise v.fail(where, f"expected {n} [x, y] pairs")
    out = []
    for i, p in enumerate(raw):
        if not isinstance(p, list) or len(p) != 2:
            raise v.fail(f"{where}[{i}]", "expected [x, y]")
        out.append([_number(v, p[0], f"{where}[{i}]"), _number(v, p[1], f"{where}[{i}]")])
    return out


def _cells(v: _V, raw: Any, where: str, n: int | None = None) -> Cells:
    if not isinstance(raw, list) or (n is not None and len(raw) != n):
        raise v.fail(
            where, "expected a list of [x, y, vx, vy] cells" + ("" if n is None else f" ({n})")
        )
    return tuple(tuple(v.ints(c, f"{where}[{i}]", 4)) for i, c in enumerate(raw))  # type: ignore[misc]


def _from_doc(doc: Any, v: _V) -> ParticleShieldFile:
    v.format_and_version(doc, FORMAT, VERSION)
    env = v.get(doc, "env", dict, "$")
    name = v.get(env, "name", str, "$.env")
    if name not in ENVS:
        raise v.fail("$.env.name", f"expected one of {', '.join(ENVS)}, got {name!r}")
    agents = v.get(env, "agents", int, "$.env")
    if agents < 2:
        raise v.fail("$.env.agents", f"a particle world needs at least 2 agents, not {agents}")
    brake = v.get(env, "brake", bool, "$.env")
    max_cycles = v.get(env, "max_cycles", int, "$.env")
    ab = v.get(doc, "abstraction", dict, "$")
    kind = v.get(ab, "kind", str, "$.abstraction")
    if kind not in ("given", "learned"):
        raise v.fail("$.abstraction.kind", f"expected 'given' or 'learned', got {kind!r}")
    for key in ("position_resolution", "velocity_resolution", "clearance", "extent"):
        _number(v, v.get(ab, key, (int, float), "$.abstraction"), f"$.abstraction.{key}")
    for key in ("rest_cells", "horizon"):
        v.get(ab, key, int, "$.abstraction")
    if kind == "learned":
        model = v.get(ab, "model", dict, "$.abstraction")
        v.get(model, "file", str, "$.abstraction.model")
        v.get(model, "sha256", str, "$.abstraction.model")
    k = v.get(doc, "k", int, "$")
    duration = v.get(doc, "duration", int, "$")
    if k < 1 or not 1 <= duration <= k:
        raise v.fail("$", f"k ({k}) must be >= 1 and duration ({duration}) in 1..k")
    terminal = v.get(doc, "terminal", bool, "$")
    radius = v.get(doc, "radius", int, "$")
    seed = v.get(doc, "seed", int, "$")
    start = v.get(doc, "start", dict, "$")
    positions = _pairs(v, v.get(start, "positions", list, "$.start"), "$.start.positions", agents)
    velocities = _pairs(
        v, v.get(start, "velocities", list, "$.start"), "$.start.velocities", agents
    )
    cells = _cells(v, v.get(start, "cells", list, "$.start"), "$.start.cells", agents)
    actions = v.get(doc, "actions", int, "$")
    if actions != (6 if brake else 5):
        raise v.fail("$.actions", f"expected {6 if brake else 5} actions with brake={brake}")
    return ParticleShieldFile(
        name, agents, brake, max_cycles, ab, k, duration, terminal, radius, seed,
        positions, velocities, cells, actions,
    )  # fmt: skip


def _machine(raw: Any, sf: ParticleShieldFile, v: _V, w: str) -> ParticleMachine:
    group = tuple(v.ints(v.get(raw, "group", list, w), f"{w}.group"))
    if not group or sorted(set(group)) != list(group) or group[-1] >= sf.agents or group[0] < 0:
        raise v.fail(f"{w}.group", f"expected sorted distinct agents of 0..{sf.agents - 1}")
    m = len(group)
    states = []
    for n, s in enumerate(v.get(raw, "states", list, w)):
        if not isinstance(s, list) or len(s) != 2 or not isinstance(s[0], int):
            raise v.fail(f"{w}.states[{n}]", "expected [t, [[x, y, vx, vy], ...]]")
        if not 0 <= s[0] < sf.duration:
            raise v.fail(f"{w}.states[{n}]", f"t = {s[0]} outside 0..{sf.duration - 1}")
        states.append((s[0], _cells(v, s[1], f"{w}.states[{n}][1]", m)))
    if not states:
        raise v.fail(f"{w}.states", "a machine needs at least its start state")
    n_codes = sf.actions**m
    seen: dict[int, int] = {}
    edges: list[Edge] = []
    for n, e in enumerate(v.get(raw, "edges", list, w)):
        where = f"{w}.edges[{n}]"
        if not isinstance(e, list) or len(e) != 4:
            raise v.fail(where, "expected [src, output, dst, [inputs]]")
        src, out = v.ints(e[:2], where, 2)
        dst: int | tuple[int, ...]
        if isinstance(e[2], list):
            dst = tuple(v.ints(e[2], f"{where}[2]"))
            bad = [d for d in dst if not 0 <= d < len(states)]
        elif e[2] == -1 and not isinstance(e[2], bool):
            dst, bad = -1, []
        else:
            raise v.fail(f"{where}[2]", "expected -1 or a list of state indices")
        inputs = tuple(v.ints(e[3], f"{where}[3]"))
        if not 0 <= src < len(states) or bad:
            raise v.fail(where, "state index out of range")
        if not 0 <= out < n_codes or any(not 0 <= c < n_codes for c in inputs):
            raise v.fail(where, f"joint action code outside 0..{n_codes - 1}")
        seen[src] = seen.get(src, 0) + len(inputs)
        edges.append((src, out, dst, inputs))
    for n in range(len(states)):
        if seen.get(n, 0) != n_codes:
            raise v.fail(w, f"state {n} has {seen.get(n, 0)} inputs, expected {n_codes}")
    return ParticleMachine(group, states, edges)


def loads(text: str, file: str = "<shield>") -> ParticleShieldFile:
    """Parse and validate a particle-world shield file.

    Raises:
        FormatError: not JSON, wrong format or version, a missing field or a bad type.
    """
    v = _V(file)
    doc = v.json(text)
    sf = _from_doc(doc, v)
    for n, raw in enumerate(v.get(doc, "machines", list, "$")):
        sf.machines.append(_machine(raw, sf, v, f"$.machines[{n}]"))
    return sf


def load(path: str | Path) -> ParticleShieldFile:
    """Read and validate a particle-world shield file.

    Raises:
        FormatError: the file is malformed (see :func:`loads`); OSError if unreadable.
    """
    p = Path(path)
    return loads(_read_text(p), str(p))


def summary(sf: ParticleShieldFile) -> list[str]:
    """Lines for ``mbds inspect``: the setting, then per machine its states, edges and the
    proposals it replaces at the start."""
    kind = "learned" if sf.learned else "given"
    model = f" ({sf.abstraction['model']['file']})" if sf.learned else ""
    lines = [
        f"{sf.env} N={sf.agents}{'' if sf.brake else ', no brake'}, seed {sf.seed}: dynamic "
        f"shields, k={sf.k}, duration {sf.duration}, "
        f"{'terminal condition' if sf.terminal else 'plain k-step game'}, radius {sf.radius}, "
        f"{kind} abstraction{model}",
    ]
    for n, mm in enumerate(sf.machines):
        m = len(mm.group)
        replaced = sum(1 for s, o, _d, ins in mm.edges if s == 0 for c in ins if c != o)
        lines.append(
            f"machine {n}: agents {list(mm.group)}: {len(mm.states)} state(s), "
            f"{len(mm.edges)} edge(s); at the start it replaces {replaced} of "
            f"{sf.actions**m} joint proposals"
        )
    return lines


def to_dot(sf: ParticleShieldFile, mm: ParticleMachine, *, max_inputs: int = 6) -> str:
    """A machine in Graphviz DOT: nodes ``t: [x, y, vx, vy] ..``, edges ``inputs / output``
    (to every successor state, or to ``recompute``). Long input lists are cut to
    ``max_inputs`` codes followed by ``…(+n)``."""
    m = len(mm.group)
    labels = [
        f"t={t}: " + " ".join(str(list(c)).replace(" ", "") for c in cells)
        for t, cells in mm.states
    ]
    edges = [
        (
            src,
            inputs,
            "".join(str(a) for a in decode(out, m, sf.actions)),
            None if dst == -1 else list(dst),  # type: ignore[arg-type]
        )
        for src, out, dst, inputs in mm.edges
    ]
    return machine_dot(labels, edges, max_inputs)
