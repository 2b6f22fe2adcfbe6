"""JSON output and input of safety automata (a versioned, validated schema).

Schema, version 1::

    {"format": "mbds-safety-automaton", "version": 1,
     "name": "G(a -> X b)" | null,
     "atoms": [{"ap": "a"},
               {"cmp": "!=", "lhs": {"var": "pos0"}, "rhs": {"var": "pos1"}}, ...],
     "states": 3, "initial": 0, "sink": 2 | null,
     "care": "t",                       # optional, a guard expression
     "controllable": [1],               # optional, atom indices
     "edges": [[0, "!0 | 1", 0], [0, "0&!1", 1], ...]}

Terms are ``{"var": name}``, ``{"int": n}``, ``{"enum": name}`` and
``{"arith": "+"|"-", "lhs": term, "rhs": term}``. Guard expressions use the HOA
label syntax over atom indices: ``t f ! & | ( )`` and integers. Loading
validates every field and the automaton invariants (deterministic, complete
over the care set, absorbing sink) and raises :class:`FormatError` naming the
offending field. Nothing is ever unpickled.
"""

from __future__ import annotations

import json
import re
from typing import Any

from mbds_formal.errors import FormatError
from mbds_formal.ltl.ast import AP, Arith, Atom, Cmp, EnumLit, Int, Term, Var
from mbds_formal.symbolic.backend import BDDManager, BDDNode, drops_frames_on_error, new_manager

from .dfa import SafetyAutomaton, guard_to_expr
from .labels import parse_label

__all__ = ["FORMAT", "VERSION", "to_json", "to_dict", "from_json", "from_dict"]

FORMAT = "mbds-safety-automaton"
VERSION = 1


def _term_to(t: Term) -> dict[str, Any]:
    if isinstance(t, Var):
        return {"var": t.name}
    if isinstance(t, Int):
        return {"int": t.value}
    if isinstance(t, EnumLit):
        return {"enum": t.name}
    return {"arith": t.op, "lhs": _term_to(t.lhs), "rhs": _term_to(t.rhs)}


def _atom_to(a: Atom) -> dict[str, Any]:
    if isinstance(a, AP):
        return {"ap": a.name}
    return {"cmp": a.op, "lhs": _term_to(a.lhs), "rhs": _term_to(a.rhs)}


def to_dict(aut: SafetyAutomaton) -> dict[str, Any]:
    """The JSON-ready dict of the schema above."""
    mgr = aut.manager
    names = {v: str(i) for i, v in enumerate(aut.var_names)}
    order = {v: i for i, v in enumerate(aut.var_names)}

    def expr(g: BDDNode) -> str:
        return guard_to_expr(mgr, g, names, order=order)

    out: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "name": aut.name,
        "atoms": [_atom_to(a) for a in aut.atoms],
        "states": aut.num_states,
        "initial": aut.initial,
        "sink": aut.sink,
    }
    if aut.care != mgr.true:
        out["care"] = expr(aut.care)
    if aut.controllable:
        out["controllable"] = list(aut.controllable)
    out["edges"] = [[s, expr(g), d] for s in aut.states for g, d in aut.edges[s]]
    return out


def to_json(aut: SafetyAutomaton, *, indent: int | None = 1) -> str:
    """The automaton as JSON text."""
    return json.dumps(to_dict(aut), indent=indent) + "\n"


# ------------------------------------------------------------------ loading


class _Bad(Exception):
    pass


def _term_from(x: Any, where: str) -> Term:
    if not isinstance(x, dict) or len(x) not in (1, 3):
        raise _Bad(f'{where}: a term must be an object like {{"var": "x"}}')
    if "var" in x and isinstance(x["var"], str):
        return Var(x["var"])
    if "int" in x and isinstance(x["int"], int) and not isinstance(x["int"], bool):
        return Int(x["int"])
    if "enum" in x and isinstance(x["enum"], str):
        return EnumLit(x["enum"])
    if x.get("arith") in ("+", "-"):
        return Arith(
            x["arith"],
            _term_from(x.get("lhs"), where + ".lhs"),
            _term_from(x.get("rhs"), where + ".rhs"),
        )
    raise _Bad(f"{where}: unknown term {json.dumps(x)}")


def _atom_from(x: Any, where: str) -> Atom:
    if isinstance(x, dict) and set(x) == {"ap"} and isinstance(x["ap"], str):
        return AP(x["ap"])
    if (
        isinstance(x, dict)
        and set(x) == {"cmp", "lhs", "rhs"}
        and x["cmp"] in ("=", "!=", "<", "<=", ">", ">=")
    ):
        return Cmp(
            x["cmp"], _term_from(x["lhs"], where + ".lhs"), _term_from(x["rhs"], where + ".rhs")
        )
    raise _Bad(
        f'{where}: an atom must be {{"ap": name}} or {{"cmp": op, "lhs": term, "rhs": term}}'
    )


_EXPR_TOK = re.compile(r"\s*(?:(\d+)|([tf])|([!&|()]))")


_PUNCT = frozenset("!&|()")


class _GuardCursor:
    """A guard string's tokens as :class:`~.labels.LabelTokens` (HOA label syntax)."""

    def __init__(self, text: str, mgr: BDDManager, names: list[str], where: str) -> None:
        self.text, self.mgr, self.names, self.where = text, mgr, names, where
        self.toks: list[str] = []
        pos = 0
        while pos < len(text):
            if text[pos:].strip() == "":
                break
            m = _EXPR_TOK.match(text, pos)
            if m is None:
                raise _Bad(f"{where}: bad guard {text!r} at character {pos + 1}")
            self.toks.append(m.group(m.lastindex or 0))
            pos = m.end()
        self.i = 0

    def punct(self) -> str | None:
        t = self.toks[self.i] if self.i < len(self.toks) else None
        return t if t in _PUNCT else None

    def advance(self) -> None:
        self.i += 1

    def atom(self) -> BDDNode:
        t = self.toks[self.i] if self.i < len(self.toks) else None
        self.i += 1
        if t in ("t", "f"):
            return self.mgr.true if t == "t" else self.mgr.false
        if t is not None and t.isdigit():
            k = int(t)
            if k >= len(self.names):
                raise _Bad(f"{self.where}: atom index {k} out of range ({len(self.names)} atoms)")
            return self.mgr.var(self.names[k])
        raise _Bad(f"{self.where}: bad guard {self.text!r}")

    def unclosed(self) -> _Bad:
        return _Bad(f"{self.where}: unbalanced parentheses in guard {self.text!r}")


def _parse_expr(text: Any, mgr: BDDManager, names: list[str], where: str) -> BDDNode:
    if not isinstance(text, str):
        raise _Bad(f"{where}: a guard must be a string")
    cur = _GuardCursor(text, mgr, names, where)
    u = parse_label(mgr, cur)
    if cur.i != len(cur.toks):
        raise _Bad(f"{where}: trailing text in guard {text!r}")
    return u


def _int(x: Any, where: str, lo: int = 0, hi: int | None = None) -> int:
    if not isinstance(x, int) or isinstance(x, bool) or x < lo or (hi is not None and x >= hi):
        rng = f" in {lo}..{hi - 1}" if hi is not None else f" >= {lo}"
        raise _Bad(f"{where}: expected an integer{rng}, got {json.dumps(x)}")
    return x


def from_dict(
    d: Any, *, file: str = "<json>", manager: BDDManager | None = None
) -> SafetyAutomaton:
    """Validate and load the dict of the schema above.

    Raises:
        FormatError: a wrong format tag or version, a missing or ill-typed
            field, or an automaton that is not deterministic and complete.
    """
    try:
        if not isinstance(d, dict):
            raise _Bad("the top level must be an object")
        if d.get("format") != FORMAT:
            raise _Bad(f"format: expected {FORMAT!r}, got {d.get('format')!r}")
        if d.get("version") != VERSION:
            raise _Bad(
                f"version: this reader understands version {VERSION}, got {d.get('version')!r}"
            )
        known = {
            "format",
            "version",
            "name",
            "atoms",
            "states",
            "initial",
            "sink",
            "care",
            "controllable",
            "edges",
        }
        extra = set(d) - known
        if extra:
            raise _Bad(f"unknown field(s): {', '.join(sorted(extra))}")
        for key in ("atoms", "states", "initial", "sink", "edges"):
            if key not in d:
                raise _Bad(f"missing field {key!r}")
        if not isinstance(d["atoms"], list):
            raise _Bad("atoms: expected a list")
        atoms = [_atom_from(x, f"atoms[{i}]") for i, x in enumerate(d["atoms"])]
        if len(set(atoms)) != len(atoms):
            raise _Bad("atoms: an atom is listed twice")
        n = _int(d["states"], "states", 1)
        initial = _int(d["initial"], "initial", 0, n)
        sink = None if d["sink"] is None else _int(d["sink"], "sink", 0, n)
        name = d.get("name")
        if name is not None and not isinstance(name, str):
            raise _Bad("name: expected a string or null")
        mgr = manager if manager is not None else new_manager()
        names = [f"p{i}" for i in range(len(atoms))]
        missing = [v for v in names if v not in mgr.vars]
        if missing:
            mgr.declare(*missing)
        care = _parse_expr(d["care"], mgr, names, "care") if "care" in d else mgr.true
        ctrl = d.get("controllable", [])
        if not isinstance(ctrl, list):
            raise _Bad("controllable: expected a list of atom indices")
        ctrl = [_int(x, f"controllable[{i}]", 0, len(atoms)) for i, x in enumerate(ctrl)]
        if not isinstance(d["edges"], list):
            raise _Bad("edges: expected a list of [src, guard, dst]")
        edges: list[dict[int, BDDNode]] = [{} for _ in range(n)]
        for i, e in enumerate(d["edges"]):
            where = f"edges[{i}]"
            if not isinstance(e, list) or len(e) != 3:
                raise _Bad(f"{where}: expected [src, guard, dst]")
            s, dst = _int(e[0], where + "[0]", 0, n), _int(e[2], where + "[2]", 0, n)
            g = _parse_expr(e[1], mgr, names, where + "[1]") & care
            if g == mgr.false:
                continue
            edges[s][dst] = edges[s][dst] | g if dst in edges[s] else g
        for s in range(n):
            union = mgr.false
            total = 0
            for g in edges[s].values():
                if (union & g) != mgr.false:
                    raise _Bad(f"edges: state {s} has overlapping guards (not deterministic)")
                union = union | g
                total += 1
            if union != care:
                raise _Bad(f"edges: state {s} has no edge for some letters (not complete)")
        if sink is not None and set(edges[sink]) != {sink}:
            raise _Bad(f"sink: state {sink} is not absorbing")
        return SafetyAutomaton(
            mgr,
            atoms,
            names,
            num_states=n,
            initial=initial,
            sink=sink,
            edges=[sorted(((g, t) for t, g in es.items()), key=lambda x: x[1]) for es in edges],
            care=care,
            name=name,
            controllable=ctrl,
            check=False,
        )
    except _Bad as e:
        msg = str(e)
    # raised outside the frame holding BDD nodes (see hoa.read_hoa)
    raise FormatError(f"invalid safety automaton JSON: {msg}", file=file)


@drops_frames_on_error
def from_json(
    text: str, *, file: str = "<json>", manager: BDDManager | None = None
) -> SafetyAutomaton:
    """Parse and validate JSON text (see the module docstring for the schema).

    Raises:
        FormatError: malformed JSON (with ``file:line:col``) or an invalid automaton.
    """
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(
            f"malformed JSON: {e.msg}", file=file, line=e.lineno, column=e.colno
        ) from None
    return from_dict(d, file=file, manager=manager)
