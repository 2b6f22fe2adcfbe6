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

A machine is a :class:`~mbds_formal.shields.mealy.MealyMachine` (states, edges and
joint-action codes are described in :mod:`mbds_formal.shields.mealy`). ``central``
stores one machine over every agent; ``factored`` and ``dynamic`` store the machine of
each initial group's shield (the region groups, resp. the initial clusters) plus their
``config``, from which :func:`mbds_formal.shields.schemes.from_file` rebuilds the
scheme; :func:`mbds_formal.shields.schemes.synthesize` writes them.

``.npz`` files hold the same data as arrays (``header``: the JSON without the
machines; per machine ``m{i}_group``, ``m{i}_states`` (t then cells),
``m{i}_edges`` (src, output, dst), ``m{i}_inptr``/``m{i}_inputs`` (the inputs,
CSR)) and are read with ``allow_pickle=False``. Loading validates every field
and raises :class:`~mbds_formal.errors.FormatError`; nothing is ever unpickled.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mbds_formal.envs.gridworld_abstraction import N_ACTIONS, GridworldAbstraction
from mbds_formal.envs.gridworld_maps import GridMap, parse_map
from mbds_formal.errors import FormatError, ShieldError
from mbds_formal.shields.mealy import MealyMachine
from mbds_formal.shields.obligations import CompiledSpec

__all__ = [
    "FORMAT",
    "VERSION",
    "ShieldFile",
    "dump_json",
    "save",
    "load",
    "loads",
]

FORMAT = "mbds-shield"
VERSION = 1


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


def machines_json(head: str, machines: list[tuple[Any, dict[str, Any], list, list]]) -> str:
    """JSON text of a header and its machines, one state and one edge per line (so that
    the file diffs and greps well). ``head``: the header's fields as JSON text, without
    the braces; each machine: its group, any further fields (before the states), its
    state rows and its edge rows (JSON values)."""
    parts = [head + ',\n "machines": [']
    for n, (group, extra, state_rows, edge_rows) in enumerate(machines):
        states = ",\n  ".join(json.dumps(r) for r in state_rows)
        edges = ",\n  ".join(json.dumps(r) for r in edge_rows)
        sep = "," if n + 1 < len(machines) else ""
        more = "".join(f" {json.dumps(k)}: {json.dumps(v)},\n" for k, v in extra.items())
        parts.append(
            f'\n {{"group": {json.dumps(list(group))},\n{more} "states": [\n  {states}],\n'
            f' "edges": [\n  {edges}]}}{sep}'
        )
    parts.append("]}\n")
    return "".join(parts)


def dump_json(sf: ShieldFile) -> str:
    """The shield file as JSON text (one edge per line, so it diffs and greps well)."""
    machines = [
        (
            mm.group,
            {"monitors": list(mm.monitors)} if mm.monitors else {},
            [
                [t, list(c), list(mm.memory[i])] if mm.monitors else [t, list(c)]
                for i, (t, c) in enumerate(mm.states)
            ],
            [[s, o, d, list(i)] for s, o, d, i in mm.edges],
        )
        for mm in sf.machines
    ]
    return machines_json(json.dumps(_header(sf), indent=1)[:-2], machines)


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


def _stored_schemes() -> tuple[str, ...]:
    """The registered schemes whose shields a file can hold (the registry builds schemes
    from files, so it imports this module: read lazily)."""
    from mbds_formal.shields.schemes import stored_names

    return stored_names()


class _V:
    """Field validation with the file name and a JSON path in every message."""

    def __init__(self, file: str) -> None:
        self.file = file

    def fail(self, where: str, msg: str) -> FormatError:
        return FormatError(f"{where}: {msg}", file=self.file)

    def json(self, text: str) -> Any:
        """``text`` parsed as JSON; a syntax error is a positioned :class:`FormatError`."""
        try:
            return json.loads(text)
        except json.JSONDecodeError as e:
            raise FormatError(
                f"not JSON: {e.msg}", file=self.file, line=e.lineno, column=e.colno
            ) from None

    def format_and_version(self, doc: Any, fmt: str, version: int) -> None:
        """``doc`` is a JSON object whose ``format`` is ``fmt`` and ``version`` is ``version``."""
        if not isinstance(doc, dict):
            raise self.fail("$", "a shield file is a JSON object")
        found = self.get(doc, "format", str, "$")
        if found != fmt:
            raise self.fail("$.format", f"expected {fmt!r}, got {found!r}")
        ver = self.get(doc, "version", int, "$")
        if ver != version:
            raise self.fail(
                "$.version", f"unsupported version {ver} (this mbds reads version {version})"
            )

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
    v.format_and_version(head, FORMAT, VERSION)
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
    known = _stored_schemes()
    if scheme not in known:
        raise v.fail("$.scheme", f"expected one of {', '.join(known)}, got {scheme!r}")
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
    doc = v.json(text)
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
    return loads(_read_text(p), str(p))


def _read_text(p: Path) -> str:
    """A shield file's text; not UTF-8 is a :class:`FormatError` (OSError if unreadable)."""
    try:
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FormatError("not a UTF-8 text file", file=str(p)) from None
