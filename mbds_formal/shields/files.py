"""Shield files: explicit Mealy machines of k-step shields, as versioned JSON or ``.npz``.

A shield file (``"format": "mbds-shield", "version": 1``)::

    {"format": "mbds-shield", "version": 1,
     "map": {"name": "ISR", "text": "<the map in the .map format>"},
     "agents": 4, "k": 3, "terminal": false,
     "scheme": "central" | "factored" | "dynamic",
     "config": {...},            # scheme parameters (radius, region_size, capacity)
     "spec": "builtin" | "<spec file>",
     "start": [[r, c], ...],     # every agent's start cell
     "machines": [{"group": [0, 1], "states": [[t, [cell, ...]], ...],
                   "edges": [[src, output, dst, [input, ...]], ...]}, ...]}

A machine is the explicit Mealy machine of one k-step shield enumerated from
its anchor (state 0, at ``t = 0``): states are ``(t, cells of the group's
agents)`` for ``t = 0 .. k-1`` (cells as ``row * cols + col``); an edge ``[src,
output, dst, inputs]`` says that in state ``src`` every proposed joint action in
``inputs`` is executed as ``output`` and leads to state ``dst`` (``-1`` after
the last step of the horizon, where the shield is recomputed). Joint actions are
codes: agent actions (0 stay, 1 up, 2 down, 3 left, 4 right) as base-5 digits,
the group's first agent most significant. In every state the inputs of all
edges are exactly ``0 .. 5^m - 1``, each once. ``central`` stores one machine over
every agent; ``factored`` and ``dynamic`` store the machine of each initial
group's shield (the region groups, resp. the initial clusters) plus their
``config``, from which :func:`build_scheme` rebuilds the scheme.

``.npz`` files hold the same data as arrays (``header``: the JSON without the
machines; per machine ``m{i}_group``, ``m{i}_states`` (t then cells),
``m{i}_edges`` (src, output, dst), ``m{i}_inptr``/``m{i}_inputs`` (the inputs,
CSR)) and are read with ``allow_pickle=False``. Loading validates every field
and raises :class:`~mbds_formal.errors.FormatError`; nothing is ever unpickled.
"""

from __future__ import annotations

import io
import itertools
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mbds_formal.envs.gridmap import GridMap, parse_map
from mbds_formal.envs.gridworld import GridworldAbstraction
from mbds_formal.errors import FormatError, ShieldError
from mbds_formal.shields.kstep import nearest_by_search
from mbds_formal.shields.obligations import CompiledSpec, Obligation

__all__ = [
    "FORMAT",
    "VERSION",
    "SCHEMES",
    "MealyMachine",
    "ShieldFile",
    "encode_action",
    "decode_action",
    "fast_nearest",
    "enumerate_mealy",
    "dump_json",
    "save",
    "load",
    "loads",
    "to_dot",
    "verify_machine",
    "build_scheme",
    "synthesize",
]

FORMAT = "mbds-shield"
VERSION = 1
SCHEMES = ("central", "factored", "dynamic")
N_ACTIONS = 5

Cells = tuple[int, ...]


def encode_action(joint: Sequence[int]) -> int:
    """The code of a joint action (base-5 digits, first agent most significant)."""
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


def fast_nearest(
    proposal: tuple[int, ...], allowed: frozenset, ranks: Sequence[dict[int, int]]
) -> tuple[int, ...]:
    """Same answer as :func:`mbds_formal.shields.kstep.nearest`, by search over changes
    (:func:`mbds_formal.shields.kstep.nearest_by_search` with set membership)."""
    return nearest_by_search(proposal, allowed.__contains__, ranks)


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


@dataclass
class ShieldFile:
    """The contents of a shield file."""

    grid: GridMap
    agents: int
    k: int
    scheme: str
    start: tuple[tuple[int, int], ...]
    machines: list[MealyMachine]
    terminal: bool = False
    spec: str = "builtin"
    config: dict[str, Any] = field(default_factory=dict)
    spec_text: str | None = None

    def compiled(self, ab: GridworldAbstraction | None = None) -> CompiledSpec | None:
        """The file's spec compiled for its map and agents (``None`` for ``builtin``).

        Raises:
            ShieldError: the stored spec no longer fits (positioned in the stored text).
        """
        if self.spec_text is None:
            return None
        from mbds_formal.ltl.spec import parse_spec
        from mbds_formal.shields.obligations import compile_spec

        spec = parse_spec(self.spec_text, self.spec, params={"N": self.agents})
        return compile_spec(spec, ab or GridworldAbstraction(self.grid, self.agents))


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
    n = 0
    while n < len(states):
        t, cells, mem = states[n]
        ok = allowed(t, cells, mem) if monitors else allowed(t, cells)
        if not ok:
            raise ShieldError(f"no safe joint action at step {t} in cells {cells}")
        by_out: dict[tuple[int, ...], list[int]] = {}
        for p in props:
            by_out.setdefault(fast_nearest(p, ok, ranks), []).append(encode_action(p))
        for out in sorted(by_out):
            nxt = tuple(base.move(c, a) for c, a in zip(cells, out, strict=True))
            if t + 1 < k:
                if monitors:
                    val = base.valuation(tuple((c,) for c in nxt), group)
                    nmem = tuple(o.step(q, val) for o, q in zip(monitors, mem, strict=True))
                else:
                    nmem = ()
                key = (t + 1, nxt, nmem)
                dst = ids.get(key)
                if dst is None:
                    if len(states) >= max_states:
                        raise ShieldError(
                            f"the Mealy machine has more than {max_states} states: "
                            "lower k or the number of agents"
                        )
                    dst = ids[key] = len(states)
                    states.append(key)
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


# ---------------------------------------------------------------- writing


def _header(sf: ShieldFile) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "version": VERSION,
        "map": {"name": sf.grid.name, "text": sf.grid.to_text()},
        "agents": sf.agents,
        "k": sf.k,
        "terminal": sf.terminal,
        "scheme": sf.scheme,
        "config": sf.config,
        "spec": sf.spec,
        "start": [list(c) for c in sf.start],
        **({"spec_text": sf.spec_text} if sf.spec_text is not None else {}),
    }


def dump_json(sf: ShieldFile) -> str:
    """The shield file as JSON text (one edge per line, so it diffs and greps well)."""
    head = json.dumps(_header(sf), indent=1)[:-2]
    parts = [head + ',\n "machines": [']
    for n, mm in enumerate(sf.machines):
        states = ",\n  ".join(
            json.dumps([t, list(c), list(mm.memory[i])] if mm.monitors else [t, list(c)])
            for i, (t, c) in enumerate(mm.states)
        )
        edges = ",\n  ".join(json.dumps([s, o, d, list(i)]) for s, o, d, i in mm.edges)
        sep = "," if n + 1 < len(sf.machines) else ""
        mon = f' "monitors": {json.dumps(list(mm.monitors))},\n' if mm.monitors else ""
        parts.append(
            f'\n {{"group": {json.dumps(list(mm.group))},\n{mon} "states": [\n  {states}],\n'
            f' "edges": [\n  {edges}]}}{sep}'
        )
    parts.append("]}\n")
    return "".join(parts)


def save(sf: ShieldFile, path: str | Path) -> None:
    """Write ``sf`` to ``path``: ``.npz`` arrays if it ends in ``.npz``, else JSON (atomic)."""
    from mbds_formal.fileio import atomic_write

    p = Path(path)
    if p.suffix != ".npz":
        atomic_write(dump_json(sf), p)
        return
    arrays: dict[str, np.ndarray] = {"header": np.array(json.dumps(_header(sf)))}
    for n, mm in enumerate(sf.machines):
        arrays[f"m{n}_group"] = np.array(mm.group, dtype=np.int64)
        arrays[f"m{n}_states"] = np.array([[t, *c] for t, c in mm.states], dtype=np.int64).reshape(
            len(mm.states), 1 + len(mm.group)
        )
        arrays[f"m{n}_edges"] = np.array(
            [[s, o, d] for s, o, d, _ in mm.edges], dtype=np.int64
        ).reshape(len(mm.edges), 3)
        arrays[f"m{n}_inptr"] = np.cumsum([0] + [len(i) for *_, i in mm.edges], dtype=np.int64)
        arrays[f"m{n}_inputs"] = np.array([c for *_, i in mm.edges for c in i], dtype=np.int64)
        if mm.monitors:
            arrays[f"m{n}_monitors"] = np.array(json.dumps(list(mm.monitors)))
            arrays[f"m{n}_memory"] = np.array(mm.memory, dtype=np.int64).reshape(
                len(mm.states), len(mm.monitors)
            )
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    atomic_write(buf.getvalue(), p)


# ---------------------------------------------------------------- reading


class _V:
    """Field validation with the file name and a JSON path in every message."""

    def __init__(self, file: str) -> None:
        self.file = file

    def fail(self, where: str, msg: str) -> FormatError:
        return FormatError(f"{where}: {msg}", file=self.file)

    def get(self, obj: Any, key: str, typ: type | tuple[type, ...], where: str) -> Any:
        if not isinstance(obj, dict):
            raise self.fail(where, "expected an object")
        if key not in obj:
            raise self.fail(where, f"missing field {key!r}")
        v = obj[key]
        if not isinstance(v, typ) or (typ is int and isinstance(v, bool)):
            names = typ.__name__ if isinstance(typ, type) else "/".join(t.__name__ for t in typ)
            raise self.fail(f"{where}.{key}", f"expected {names}, got {type(v).__name__}")
        return v

    def ints(self, v: Any, where: str, n: int | None = None) -> list[int]:
        if not isinstance(v, list) or not all(
            isinstance(x, int) and not isinstance(x, bool) for x in v
        ):
            raise self.fail(where, "expected a list of integers")
        if n is not None and len(v) != n:
            raise self.fail(where, f"expected {n} integers, got {len(v)}")
        return v


def _from_header(head: Any, v: _V) -> tuple[ShieldFile, GridworldAbstraction]:
    if not isinstance(head, dict):
        raise v.fail("$", "a shield file is a JSON object")
    fmt = v.get(head, "format", str, "$")
    if fmt != FORMAT:
        raise v.fail("$.format", f"expected {FORMAT!r}, got {fmt!r}")
    ver = v.get(head, "version", int, "$")
    if ver != VERSION:
        raise v.fail("$.version", f"unsupported version {ver} (this mbds reads version {VERSION})")
    mp = v.get(head, "map", dict, "$")
    v.get(mp, "name", str, "$.map")
    text = v.get(mp, "text", str, "$.map")
    try:
        grid = parse_map(text, file=f"{v.file}#map")
    except FormatError as e:
        raise v.fail("$.map.text", e.message) from None
    agents = v.get(head, "agents", int, "$")
    k = v.get(head, "k", int, "$")
    if agents < 1 or k < 1:
        raise v.fail("$", f"agents ({agents}) and k ({k}) must be >= 1")
    terminal = v.get(head, "terminal", bool, "$")
    scheme = v.get(head, "scheme", str, "$")
    if scheme not in SCHEMES:
        raise v.fail("$.scheme", f"expected one of {', '.join(SCHEMES)}, got {scheme!r}")
    config = v.get(head, "config", dict, "$")
    spec = v.get(head, "spec", str, "$")
    start_raw = v.get(head, "start", list, "$")
    if len(start_raw) != agents:
        raise v.fail("$.start", f"{len(start_raw)} cells for {agents} agents")
    start = []
    for n, c in enumerate(start_raw):
        r, col = v.ints(c, f"$.start[{n}]", 2)
        if not grid.is_free((r, col)):
            raise v.fail(f"$.start[{n}]", f"({r}, {col}) is not a free cell of the map")
        start.append((r, col))
    try:
        ab = GridworldAbstraction(grid, agents)
    except ShieldError as e:
        raise v.fail("$.agents", e.message) from None
    spec_text = head.get("spec_text")
    if spec_text is not None and not isinstance(spec_text, str):
        raise v.fail("$.spec_text", f"expected str, got {type(spec_text).__name__}")
    sf = ShieldFile(grid, agents, k, scheme, tuple(start), [], terminal, spec, config, spec_text)
    return sf, ab


def _check_machine(mm: MealyMachine, sf: ShieldFile, ab: GridworldAbstraction, v: _V, w: str):
    m = len(mm.group)
    if not mm.group or sorted(set(mm.group)) != list(mm.group) or mm.group[-1] >= sf.agents:
        raise v.fail(f"{w}.group", f"expected sorted distinct agents of 0..{sf.agents - 1}")
    if not mm.states:
        raise v.fail(f"{w}.states", "a machine needs at least its start state")
    for n, (t, cells) in enumerate(mm.states):
        if not 0 <= t < sf.k or len(cells) != m:
            raise v.fail(f"{w}.states[{n}]", f"expected [t in 0..{sf.k - 1}, {m} cells]")
        if any(not 0 <= c < ab.n_cells for c in cells):
            raise v.fail(f"{w}.states[{n}]", "cell index off the map")
    if mm.states[0][0] != 0:
        raise v.fail(f"{w}.states[0]", "the start state must have t = 0")
    if mm.monitors and (
        len(mm.memory) != len(mm.states)
        or any(len(q) != len(mm.monitors) or min(q, default=0) < 0 for q in mm.memory)
    ):
        raise v.fail(f"{w}.states", f"every state needs {len(mm.monitors)} automaton states")
    n_codes = N_ACTIONS**m
    seen: dict[int, int] = {}
    for n, (src, out, dst, inputs) in enumerate(mm.edges):
        where = f"{w}.edges[{n}]"
        if not 0 <= src < len(mm.states) or not -1 <= dst < len(mm.states):
            raise v.fail(where, "state index out of range")
        if not 0 <= out < n_codes or any(not 0 <= c < n_codes for c in inputs):
            raise v.fail(where, f"joint action code outside 0..{n_codes - 1}")
        seen[src] = seen.get(src, 0) + len(inputs)
    for n in range(len(mm.states)):
        if seen.get(n, 0) != n_codes:
            raise v.fail(f"{w}", f"state {n} has {seen.get(n, 0)} inputs, expected {n_codes}")


def _parse_machine(raw: Any, v: _V, w: str) -> MealyMachine:
    group = tuple(v.ints(v.get(raw, "group", list, w), f"{w}.group"))
    monitors: tuple[str, ...] = ()
    if isinstance(raw, dict) and "monitors" in raw:
        names = v.get(raw, "monitors", list, w)
        if not all(isinstance(x, str) for x in names):
            raise v.fail(f"{w}.monitors", "expected a list of obligation names")
        monitors = tuple(names)
    size = 3 if monitors else 2
    states = []
    memory = []
    for n, s in enumerate(v.get(raw, "states", list, w)):
        if not isinstance(s, list) or len(s) != size or not isinstance(s[0], int):
            shape = "[t, [cells], [automaton states]]" if monitors else "[t, [cells]]"
            raise v.fail(f"{w}.states[{n}]", f"expected {shape}")
        states.append((s[0], tuple(v.ints(s[1], f"{w}.states[{n}][1]"))))
        if monitors:
            memory.append(tuple(v.ints(s[2], f"{w}.states[{n}][2]", len(monitors))))
    edges = []
    for n, e in enumerate(v.get(raw, "edges", list, w)):
        if not isinstance(e, list) or len(e) != 4:
            raise v.fail(f"{w}.edges[{n}]", "expected [src, output, dst, [inputs]]")
        s, o, d = v.ints(e[:3], f"{w}.edges[{n}]", 3)
        edges.append((s, o, d, tuple(v.ints(e[3], f"{w}.edges[{n}][3]"))))
    return MealyMachine(group, states, edges, monitors, memory)


def loads(text: str, file: str = "<shield>") -> ShieldFile:
    """Parse and validate a JSON shield file.

    Raises:
        FormatError: not JSON, wrong format or version, a missing field or a bad type.
    """
    v = _V(file)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(f"not JSON: {e.msg}", file=file, line=e.lineno, column=e.colno) from None
    sf, ab = _from_header(doc, v)
    raws = v.get(doc, "machines", list, "$")
    for n, raw in enumerate(raws):
        mm = _parse_machine(raw, v, f"$.machines[{n}]")
        _check_machine(mm, sf, ab, v, f"$.machines[{n}]")
        sf.machines.append(mm)
    return sf


def _load_npz(path: Path) -> ShieldFile:
    v = _V(str(path))
    try:
        z = np.load(path, allow_pickle=False)
    except (ValueError, OSError):
        raise FormatError(
            "not a shield .npz archive (a zip of .npy arrays)", file=str(path)
        ) from None
    with z:
        if "header" not in z.files:
            raise v.fail("$", "missing array 'header'")
        try:
            head = json.loads(str(z["header"]))
        except (json.JSONDecodeError, ValueError) as e:
            raise v.fail("header", f"not JSON: {e}") from None
        sf, ab = _from_header(head, v)
        n = 0
        while f"m{n}_group" in z.files:
            w = f"m{n}"
            arrs = {}
            for name in ("group", "states", "edges", "inptr", "inputs"):
                key = f"{w}_{name}"
                if key not in z.files:
                    raise v.fail(w, f"missing array {key!r}")
                a = z[key]
                if a.dtype.kind not in "iu":
                    raise v.fail(key, f"expected integers, got {a.dtype}")
                arrs[name] = a.astype(np.int64)
            g, st, ed, ptr, inp = (arrs[x] for x in ("group", "states", "edges", "inptr", "inputs"))
            if st.ndim != 2 or st.shape[1] != 1 + len(g) or ed.ndim != 2 or ed.shape[1] != 3:
                raise v.fail(w, "states or edges array of the wrong shape")
            if (
                ptr.shape != (len(ed) + 1,)
                or ptr[0] != 0
                or ptr[-1] != len(inp)
                or (np.diff(ptr) < 0).any()
            ):
                raise v.fail(f"{w}_inptr", "not a valid offsets array for the inputs")
            mm = MealyMachine(
                tuple(int(x) for x in g),
                [(int(r[0]), tuple(int(x) for x in r[1:])) for r in st],
                [
                    (
                        int(e[0]),
                        int(e[1]),
                        int(e[2]),
                        tuple(int(x) for x in inp[ptr[i] : ptr[i + 1]]),
                    )
                    for i, e in enumerate(ed)
                ],
            )
            if f"{w}_monitors" in z.files:
                try:
                    names = json.loads(str(z[f"{w}_monitors"]))
                except (json.JSONDecodeError, ValueError) as e:
                    raise v.fail(f"{w}_monitors", f"not JSON: {e}") from None
                if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
                    raise v.fail(f"{w}_monitors", "expected a list of obligation names")
                mem = z[f"{w}_memory"] if f"{w}_memory" in z.files else None
                if mem is None or mem.dtype.kind not in "iu" or mem.ndim != 2:
                    raise v.fail(f"{w}_memory", "expected a 2-d integer array")
                mm.monitors = tuple(names)
                mm.memory = [tuple(int(x) for x in row) for row in mem]
            _check_machine(mm, sf, ab, v, w)
            sf.machines.append(mm)
            n += 1
    return sf


def load(path: str | Path) -> ShieldFile:
    """Read and validate a shield file (JSON, or ``.npz`` by its suffix).

    Raises:
        FormatError: the file is malformed (see :func:`loads`); OSError if unreadable.
    """
    p = Path(path)
    if p.suffix == ".npz":
        return _load_npz(p)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FormatError("not a UTF-8 text file", file=str(p)) from None
    return loads(text, str(p))


# ---------------------------------------------------------------- DOT


def to_dot(mm: MealyMachine, cols: int, *, max_inputs: int = 6) -> str:
    """The Mealy machine in Graphviz DOT: nodes ``t: (r,c) ..``, edges ``inputs / output``.

    Long input lists are cut to ``max_inputs`` codes followed by ``…(+n)``.
    """
    m = len(mm.group)
    lines = ["digraph shield {", "  rankdir=LR;", '  node [shape=box, fontname="monospace"];']
    for n, (t, cells) in enumerate(mm.states):
        where = " ".join(f"({c // cols},{c % cols})" for c in cells)
        lines.append(f'  s{n} [label="t={t}: {where}"];')
    lines.append('  end [shape=doublecircle, label="recompute"];')
    for src, out, dst, inputs in mm.edges:
        shown = ",".join(str(c) for c in inputs[:max_inputs])
        if len(inputs) > max_inputs:
            shown += f"…(+{len(inputs) - max_inputs})"
        out_s = "".join(str(a) for a in decode_action(out, m))
        target = "end" if dst < 0 else f"s{dst}"
        lines.append(f'  s{src} -> {target} [label="{shown} / {out_s}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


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

    def trace(n: int, last: tuple, why: str) -> list[tuple]:
        steps = [last]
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


# ---------------------------------------------------------------- schemes


def build_scheme(sf: ShieldFile, ab: GridworldAbstraction | None = None):
    """The shielding scheme a file's ``scheme``, ``config`` and spec describe.

    Raises:
        FormatError: a config field of the wrong type.
        ShieldError: the stored spec does not fit the map and agents.
    """
    from mbds_formal.shields.centralized import CentralizedShielding
    from mbds_formal.shields.dynamic import DynamicShielding
    from mbds_formal.shields.factored import FactoredShielding

    ab = ab or GridworldAbstraction(sf.grid, sf.agents)
    v = _V("<config>")
    spec = sf.compiled(ab)
    duration = sf.config.get("duration")
    if duration is not None and (not isinstance(duration, int) or isinstance(duration, bool)):
        raise v.fail("$.config.duration", "expected int")
    common: dict[str, Any] = {"terminal": sf.terminal, "spec": spec, "duration": duration}
    if sf.scheme == "central":
        return CentralizedShielding(ab, sf.k, **common)
    if sf.scheme == "factored":
        rs = v.get(sf.config, "region_size", int, "$.config")
        cap = v.get(sf.config, "capacity", int, "$.config")
        return FactoredShielding(ab, sf.k, region_size=rs, capacity=cap, **common)
    radius = v.get(sf.config, "radius", int, "$.config")
    return DynamicShielding(ab, sf.k, radius=radius, **common)


def synthesize(
    grid: GridMap,
    agents: int,
    k: int,
    scheme: str,
    start: Sequence[tuple[int, int]],
    *,
    terminal: bool = False,
    spec: Any = None,
    spec_name: str = "builtin",
    spec_text: str | None = None,
    radius: int | None = None,
    region_size: int = 3,
    capacity: int = 2,
    duration: int | None = None,
    max_states: int = 20_000,
) -> ShieldFile:
    """Synthesize the shields of a scheme from ``start`` and enumerate their Mealy machines.

    ``central``: one machine over all agents; ``factored``: one machine per non-empty
    region's shield; ``dynamic``: one per initial group. Every scheme keeps the
    gridworld's built-in predicate and carries the obligations of ``spec`` (a parsed
    spec; ``spec_text`` is stored in the file so that ``mbds check`` can rebuild its
    automata): a machine's states then include the automaton states of the obligations
    with memory.

    Raises:
        ShieldError: a bad scheme or start, a spec that does not fit, or a machine above
            ``max_states``.
    """
    from mbds_formal.shields.obligations import compile_spec

    if scheme not in SCHEMES:
        raise ShieldError(f"unknown scheme {scheme!r}: expected one of {', '.join(SCHEMES)}")
    ab = GridworldAbstraction(grid, agents)
    state = ab.abstract(start)
    if not ab.is_safe(state):
        raise ShieldError(f"start cells {list(start)} are not distinct free cells")
    compiled = None if spec is None else compile_spec(spec, ab)
    if compiled is not None and spec_text is None:
        raise ShieldError("a spec needs its text (spec_text) to be stored in the shield file")
    cells = tuple(int(s[0]) for s in state)
    sf = ShieldFile(grid, agents, k, scheme, tuple(start), [], terminal, spec_name)
    sf.spec_text = spec_text if compiled is not None else None
    if scheme == "factored":
        sf.config = {"region_size": region_size, "capacity": capacity}
    elif scheme == "dynamic":
        sf.config = {"radius": 2 * k if radius is None else radius}
    if duration is not None:
        sf.config["duration"] = duration
    scheme_obj = build_scheme(sf, ab)
    scheme_obj.reset(state)
    if scheme == "central":
        from mbds_formal.shields.local import GroupShieldFactory

        # the central shield on the cells reachable in k steps: the same machine, much faster
        group = tuple(range(agents))
        factory = GroupShieldFactory(ab, k, terminal=terminal, cache=False, spec=compiled)
        memory = dict(
            zip((o.index for o in scheme_obj.game.monitors), scheme_obj.memory, strict=True)
        )
        entries = [(group, factory.build(group, state, memory))]
    elif scheme == "factored":
        entries = [(g, gs) for g, gs, _t in scheme_obj.shields.values()]  # type: ignore[union-attr]
    else:
        entries = [(g, gs) for g, (gs, _t) in scheme_obj.shields.items()]  # type: ignore[union-attr]
    for g, gs in sorted(entries, key=lambda e: e[0]):
        mine = tuple(cells[i] for i in g)
        monitors = gs.shield.game.monitors
        mem = gs.shield.memory

        def allowed(t: int, cs: Cells, q: tuple[int, ...] = (), gs=gs) -> frozenset:
            return gs.allowed(t, tuple((c,) for c in cs), q)

        sf.machines.append(
            enumerate_mealy(
                allowed, ab, g, mine, k, monitors=monitors, memory=mem, max_states=max_states
            )
        )
    return sf
