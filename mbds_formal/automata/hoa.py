"""HOA v1 (Hanoi Omega-Automata) output and input for safety automata.

Output follows Spot's conventions for monitors (``spot.translate(f,
'monitor', 'det')``): ``acc-name: all``, ``Acceptance: 0 t``,
``properties: trans-labels explicit-labels state-acc deterministic``, and no
rejecting sink: a violation is the absence of an enabled edge. With
``keep_sink=True`` the sink is written as an ordinary state (then the
automaton is ``complete``). Guards are irredundant sums of cubes
(Minato-Morreale) over AP numbers, e.g. ``[0&!1 | 2]``.

Input (:func:`read_hoa`) accepts deterministic automata whose acceptance is
trivially all-accepting (``Acceptance: 0 t``, or any condition satisfied by the
one set of marks carried by every state and edge), with explicit, state-based
or implicit labels, aliases ``@name``, and ``controllable-AP:``, in ``HOA: v1`` or
``v1.1``. As the format says, comments nest, headers that start in lowercase
(dotted ones such as ``spot.highlight.edges:`` too) are ignored when unknown, a
file without ``Start:`` has the empty language, and a ``Start:`` repeated with the
same state is one initial state. Missing edges
mean rejection: the automaton is completed with an explicit sink and pruned
(:func:`~.minimize.prune`), not minimised.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

from mbds_formal.errors import FormatError, SpecError
from mbds_formal.ltl.ast import AP, Atom, Cmp
from mbds_formal.ltl.parser import parse_formula
from mbds_formal.symbolic.backend import BDDManager, BDDNode, drops_frames_on_error, new_manager

from .dfa import SafetyAutomaton, atom_label, guard_to_expr
from .labels import parse_label
from .minimize import prune

__all__ = ["to_hoa", "read_hoa", "parse_atom_label"]


def _quote(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def to_hoa(aut: SafetyAutomaton, *, keep_sink: bool = False, name: str | None = None) -> str:
    """The automaton in HOA v1, Spot's monitor form.

    Args:
        keep_sink: write the rejecting sink as a state instead of dropping it
            (then every state has an edge for every letter of the care set).
        name: the ``name:`` header (default: :attr:`SafetyAutomaton.name`).
    """
    mgr = aut.manager
    drop = aut.sink is not None and not keep_sink
    # a dropped sink disappears, unless it is the initial state: then it stays, without edges
    keep = [s for s in aut.states if not (drop and s == aut.sink and s != aut.initial)]
    number = {s: i for i, s in enumerate(keep)}
    hoa_names = {v: str(i) for i, v in enumerate(aut.var_names)}
    order = {v: i for i, v in enumerate(aut.var_names)}
    complete = aut.care == mgr.true and not drop
    lines = ["HOA: v1"]
    title = aut.name if name is None else name
    if title is not None:
        lines.append(f"name: {_quote(title)}")
    lines.append(f"States: {len(keep)}")
    lines.append(f"Start: {number[aut.initial]}")
    lines.append(" ".join([f"AP: {len(aut.atoms)}", *(_quote(atom_label(x)) for x in aut.atoms)]))
    if drop or aut.sink is None:
        lines.append("acc-name: all")
        lines.append("Acceptance: 0 t")
    else:  # a kept sink must reject: Buchi, every other state accepting
        lines.append("acc-name: Buchi")
        lines.append("Acceptance: 1 Inf(0)")
    props = ["trans-labels", "explicit-labels", "state-acc", "deterministic"]
    if complete:
        props.append("complete")
    lines.append("properties: " + " ".join(props))
    if aut.controllable:
        lines.append("controllable-AP: " + " ".join(str(i) for i in aut.controllable))
    lines.append("--BODY--")
    for s in keep:
        mark = " {0}" if not drop and aut.sink is not None and s != aut.sink else ""
        lines.append(f"State: {number[s]}{mark}")
        if s == aut.sink and drop:
            continue
        for g, d in aut.edges[s]:
            if drop and d == aut.sink:
                continue
            expr = guard_to_expr(mgr, g, hoa_names, order=order)
            lines.append(f"[{expr}] {number[d]}")
    lines.append("--END--")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------- reader


@dataclass(slots=True)
class _Tok:
    kind: str  # HDR INT STR ID ALIAS PUNCT BODY END ABORT EOF
    text: str
    line: int
    col: int


# Header names and identifiers may contain dots: Spot writes ``HOA: v1.1`` and
# tool-specific headers such as ``spot.highlight.edges:``.
_TOKEN = re.compile(
    r"""(?P<ws>\s+)
      |(?P<BODY>--BODY--)|(?P<END>--END--)|(?P<ABORT>--ABORT--)
      |(?P<HDR>[A-Za-z_][A-Za-z0-9_.-]*:)
      |(?P<INT>\d+)
      |(?P<STR>"(?:[^"\\]|\\.)*")
      |(?P<ALIAS>@[A-Za-z0-9_.-]+)
      |(?P<ID>[A-Za-z_][A-Za-z0-9_.-]*)
      |(?P<PUNCT>[\[\]{}()!&|])""",
    re.VERBOSE,
)

VERSIONS = ("v1", "v1.1")
"""The HOA versions read (Spot writes ``v1.1`` when it uses its features)."""


def _comment_end(text: str, pos: int) -> int:
    """The end of the comment opening at ``pos``; comments nest (``/* a /* b */ c */``),
    as the HOA format says. -1 when it is not closed."""
    depth, i = 0, pos
    while True:
        op, cl = text.find("/*", i), text.find("*/", i)
        if cl < 0:
            return -1
        if 0 <= op < cl:
            depth, i = depth + 1, op + 2
        else:
            depth, i = depth - 1, cl + 2
            if depth == 0:
                return i


def _tokenize(text: str, file: str) -> list[_Tok]:
    toks: list[_Tok] = []
    pos = 0
    line, line_start = 1, 0
    while pos < len(text):
        col = pos - line_start + 1
        if text.startswith("/*", pos):
            end = _comment_end(text, pos)
            if end < 0:
                raise FormatError(
                    "unterminated comment: '/*' has no matching '*/' (comments nest)",
                    file=file,
                    line=line,
                    column=col,
                    source=text.splitlines()[line - 1],
                )
            chunk = text[pos:end]
            if "\n" in chunk:
                line += chunk.count("\n")
                line_start = pos + chunk.rindex("\n") + 1
            pos = end
            continue
        m = _TOKEN.match(text, pos)
        if m is None:
            raise FormatError(
                f"unexpected character {text[pos]!r} in HOA",
                file=file,
                line=line,
                column=col,
                source=text.splitlines()[line - 1] if text.splitlines() else None,
            )
        kind = m.lastgroup
        assert kind is not None
        if kind != "ws":
            toks.append(_Tok(kind, m.group(), line, col))
        chunk = m.group()
        nl = chunk.count("\n")
        if nl:
            line += nl
            line_start = pos + chunk.rindex("\n") + 1
        pos = m.end()
    toks.append(_Tok("EOF", "", line, pos - line_start + 1))
    return toks


def _unquote(s: str) -> str:
    return re.sub(r"\\(.)", r"\1", s[1:-1])


def parse_atom_label(name: str) -> Atom:
    """The atom an HOA AP name stands for: a comparison if the LTL parser reads one, else an AP.

    A name that does not parse (``"a < "``), or parses as something else than one
    comparison (``"x = 1 & y = 2"``), is a plain proposition of that name, as in Spot.
    """
    if not any(op in name for op in ("=", "<", ">")):
        return AP(name)
    try:
        f = parse_formula(name, file="<hoa>")
    except SpecError:
        return AP(name)
    return f if isinstance(f, Cmp) else AP(name)


_LABEL_PUNCT = frozenset("!&|()")


class _LabelCursor:
    """The reader's tokens as :class:`~.labels.LabelTokens`."""

    def __init__(self, reader: _Reader) -> None:
        self.r = reader

    def punct(self) -> str | None:
        t = self.r.peek()
        return t.text if t.kind == "PUNCT" and t.text in _LABEL_PUNCT else None

    def advance(self) -> None:
        self.r.next()

    def atom(self) -> BDDNode:
        return self.r.label_atom()

    def unclosed(self) -> FormatError:
        t = self.r.peek()
        return self.r.error(f"expected ')' to close the label, got {t.text or 'end of input'!r}")


class _Reader:
    def __init__(self, text: str, file: str) -> None:
        self.text = text
        self.file = file
        self.lines = text.splitlines()
        self.toks = _tokenize(text, file)
        self.i = 0

    # token helpers
    def peek(self) -> _Tok:
        return self.toks[self.i]

    def next(self) -> _Tok:
        t = self.toks[self.i]
        self.i += 1
        return t

    def error(self, msg: str, tok: _Tok | None = None) -> FormatError:
        t = tok or self.peek()
        src = self.lines[t.line - 1] if 0 < t.line <= len(self.lines) else None
        return FormatError(msg, file=self.file, line=t.line, column=t.col, source=src)

    def expect(self, kind: str, text: str | None = None) -> _Tok:
        t = self.next()
        if t.kind != kind or (text is not None and t.text != text):
            want = text or kind.lower()
            got = t.text or "end of input"
            raise self.error(f"expected {want}, got {got!r}", t)
        return t

    def integer(self) -> int:
        return int(self.expect("INT").text)

    # label expressions: the grammar of .labels, over this reader's tokens
    def label(self) -> BDDNode:
        return parse_label(self.mgr, _LabelCursor(self))

    def label_atom(self) -> BDDNode:
        t = self.peek()
        if t.kind == "ID" and t.text in ("t", "f"):
            self.next()
            return self.mgr.true if t.text == "t" else self.mgr.false
        if t.kind == "INT":
            self.next()
            k = int(t.text)
            if k >= self.num_aps:
                raise self.error(f"AP number {k} out of range (AP: {self.num_aps})", t)
            return self.mgr.var(self.vars[k])
        if t.kind == "ALIAS":
            self.next()
            if t.text not in self.aliases:
                raise self.error(f"undefined alias {t.text}", t)
            return self.aliases[t.text]
        raise self.error(f"expected a label expression, got {t.text or 'end of input'!r}", t)

    def acc_sig(self) -> frozenset[int]:
        if not (self.peek().kind == "PUNCT" and self.peek().text == "{"):
            return frozenset()
        self.next()
        out = set()
        while self.peek().kind == "INT":
            out.add(self.integer())
        self.expect("PUNCT", "}")
        return frozenset(out)

    # acceptance conditions, evaluated on one uniform set of marks
    def acc_cond(self) -> object:
        left = self.acc_conj()
        while self.peek().kind == "PUNCT" and self.peek().text == "|":
            self.next()
            left = ("|", left, self.acc_conj())
        return left

    def acc_conj(self) -> object:
        left = self.acc_atom()
        while self.peek().kind == "PUNCT" and self.peek().text == "&":
            self.next()
            left = ("&", left, self.acc_atom())
        return left

    def acc_atom(self) -> object:
        t = self.next()
        if t.kind == "ID" and t.text in ("t", "f"):
            return t.text == "t"
        if t.kind == "PUNCT" and t.text == "(":
            c = self.acc_cond()
            self.expect("PUNCT", ")")
            return c
        if t.kind == "ID" and t.text in ("Inf", "Fin"):
            self.expect("PUNCT", "(")
            neg = False
            if self.peek().kind == "PUNCT" and self.peek().text == "!":
                self.next()
                neg = True
            k = self.integer()
            self.expect("PUNCT", ")")
            return (t.text, k, neg)
        raise self.error(f"expected an acceptance condition, got {t.text or 'end of input'!r}", t)

    def read(self) -> SafetyAutomaton:
        t = self.next()
        if t.kind != "HDR" or t.text != "HOA:":
            raise self.error("not an HOA file: it must start with 'HOA: v1'", t)
        v = self.expect("ID")
        if v.text not in VERSIONS:
            raise self.error(
                f"unsupported HOA version {v.text!r}; only {' and '.join(VERSIONS)} are read", v
            )
        num_states: int | None = None
        start: int | None = None
        start_tok: _Tok | None = None
        aps: list[str] | None = None
        alias_src: list[tuple[str, int]] = []
        acc: object = True
        acc_tok: _Tok | None = None
        name: str | None = None
        controllable: list[int] = []
        self.mgr: BDDManager = new_manager()
        self.aliases: dict[str, BDDNode] = {}
        self.vars: list[str] = []
        self.num_aps = 0
        while self.peek().kind not in ("BODY", "EOF"):
            h = self.next()
            if h.kind != "HDR":
                raise self.error(f"expected a header item, got {h.text!r}", h)
            key = h.text[:-1]
            if key == "States":
                num_states = self.integer()
            elif key == "Start":
                s_tok = self.peek()
                k = self.integer()
                if start is not None and k != start:
                    raise self.error(
                        f"Start: {k} after Start: {start}: several initial states, "
                        "the automaton is not deterministic",
                        s_tok,
                    )
                start, start_tok = k, s_tok  # the same state twice is one initial state
                if self.peek().kind == "PUNCT" and self.peek().text == "&":
                    raise self.error(
                        "a conjunction of initial states (alternating automaton) is not supported"
                    )
            elif key == "AP":
                n = self.integer()
                aps = []
                while self.peek().kind == "STR":
                    aps.append(_unquote(self.next().text))
                if len(aps) != n:
                    raise self.error(f"AP: announces {n} propositions but lists {len(aps)}", h)
                self.vars = [f"p{i}" for i in range(n)]
                if self.vars:
                    self.mgr.declare(*self.vars)
                self.num_aps = n
            elif key == "Alias":
                a = self.expect("ALIAS")
                if aps is None:
                    raise self.error("Alias: before AP:", a)
                self.aliases[a.text] = self.label()
                alias_src.append((a.text, a.line))
            elif key == "Acceptance":
                acc_tok = h
                self.integer()
                acc = self.acc_cond()
            elif key == "name":
                name = _unquote(self.expect("STR").text)
            elif key == "controllable-AP":
                while self.peek().kind == "INT":
                    controllable.append(self.integer())
            elif key[0].isupper() and key not in ("HOA",):
                raise self.error(
                    f"unsupported HOA header {key}: (capitalised headers must be understood)", h
                )
            else:  # acc-name, tool, properties, ...: informational
                while self.peek().kind not in ("HDR", "BODY", "EOF"):
                    self.next()
        if self.peek().kind != "BODY":
            raise self.error("missing --BODY--")
        self.next()
        if aps is None:
            aps = []
        # body
        edges: dict[int, list[tuple[BDDNode, int, frozenset[int], _Tok]]] = {}
        marks_seen: set[frozenset[int]] = set()
        while self.peek().kind == "HDR" and self.peek().text == "State:":
            self.next()
            state_label = None
            if self.peek().kind == "PUNCT" and self.peek().text == "[":
                self.next()
                state_label = self.label()
                self.expect("PUNCT", "]")
            st_tok = self.peek()
            s = self.integer()
            if s in edges:
                raise self.error(f"state {s} is defined twice", st_tok)
            if self.peek().kind == "STR":
                self.next()
            state_marks = self.acc_sig()
            out: list[tuple[BDDNode, int, frozenset[int], _Tok]] = []
            implicit = 0
            while self.peek().kind == "INT" or (
                self.peek().kind == "PUNCT" and self.peek().text == "["
            ):
                e_tok = self.peek()
                if self.peek().kind == "PUNCT":
                    if state_label is not None:
                        raise self.error("an edge label on a state that has a state label", e_tok)
                    self.next()
                    g = self.label()
                    self.expect("PUNCT", "]")
                elif state_label is not None:
                    g = state_label
                else:
                    g = self._letter(implicit)
                    implicit += 1
                d_tok = self.peek()
                d = self.integer()
                if self.peek().kind == "PUNCT" and self.peek().text == "&":
                    raise self.error(
                        "a conjunction of destinations (alternating automaton) is not supported"
                    )
                marks = state_marks | self.acc_sig()
                out.append((g, d, marks, d_tok))
            if implicit and implicit != 2 ** len(aps):
                raise self.error(
                    f"state {s} has {implicit} implicitly labelled edges; "
                    f"{2 ** len(aps)} are needed",
                    st_tok,
                )
            edges[s] = out
        end = self.next()
        if end.kind == "ABORT":
            raise self.error("the HOA stream was aborted (--ABORT--)", end)
        if end.kind != "END":
            raise self.error(f"expected --END-- or State:, got {end.text or 'end of input'!r}", end)
        if self.peek().kind != "EOF":
            raise self.error("only one automaton per file is read; text after --END--")
        n = (
            num_states
            if num_states is not None
            else (
                max(
                    [
                        -1 if start is None else start,
                        *edges,
                        *(d for es in edges.values() for _, d, _, _ in es),
                    ]
                )
                + 1
            )
        )
        if start is not None and not 0 <= start < n:
            raise self.error(f"Start: {start} is not a state (States: {n})", start_tok)
        rejecting_sinks: set[int] = set()
        for s, es in edges.items():
            if not 0 <= s < n:
                raise self.error(f"state {s} out of range (States: {n})")
            for _, d, _, tok in es:
                if not 0 <= d < n:
                    raise self.error(f"edge to state {d} out of range (States: {n})", tok)
            own = {m for _, _, m, _ in es}
            if (
                acc is not True
                and es
                and all(d == s for _, d, _, _ in es)
                and len(own) == 1
                and not _acc_eval(acc, next(iter(own)))
            ):
                rejecting_sinks.add(s)  # an absorbing rejecting state: a sink
                continue
            marks_seen |= own
        for s in rejecting_sinks:
            edges[s] = []
        # acceptance must be trivially true: apart from absorbing rejecting sinks, every
        # edge carries the same marks M, and M satisfies the condition
        if acc is not True:
            ok = not marks_seen or (len(marks_seen) == 1 and _acc_eval(acc, next(iter(marks_seen))))
            if not ok:
                raise FormatError(
                    "the acceptance condition is not trivially all-accepting; only safety "
                    "automata (monitors, 'Acceptance: 0 t') can be read",
                    file=self.file,
                    line=acc_tok.line if acc_tok else None,
                    column=acc_tok.col if acc_tok else None,
                )
        return self._build(n, start, edges, aps, name, controllable)

    def _letter(self, i: int) -> BDDNode:
        u = self.mgr.true
        for j, v in enumerate(self.vars):
            x = self.mgr.var(v)
            u = u & (x if (i >> j) & 1 else ~x)
        return u

    def _build(
        self,
        n: int,
        start: int | None,
        edges: dict[int, list[tuple[BDDNode, int, frozenset[int], _Tok]]],
        aps: list[str],
        name: str | None,
        controllable: Iterable[int],
    ) -> SafetyAutomaton:
        mgr = self.mgr
        sink = n  # explicit sink for missing edges
        out: list[list[tuple[BDDNode, int]]] = []
        for s in range(n):
            merged: dict[int, BDDNode] = {}
            union = mgr.false
            for g, d, _, tok in edges.get(s, []):
                if g == mgr.false:
                    continue
                if (union & g) != mgr.false:
                    raise self.error(
                        f"state {s} has overlapping edge labels: "
                        "the automaton is not deterministic",
                        tok,
                    )
                union = union | g
                merged[d] = merged[d] | g if d in merged else g
            if union != mgr.true:
                merged[sink] = ~union
            out.append(sorted(((g, d) for d, g in merged.items()), key=lambda e: e[1]))
        out.append([(mgr.true, sink)])
        atoms = [parse_atom_label(a) for a in aps]
        if len(set(atoms)) != len(atoms):
            raise FormatError("two APs have the same name", file=self.file)
        aut = SafetyAutomaton(
            mgr,
            atoms,
            self.vars,
            num_states=n + 1,
            initial=sink if start is None else start,  # no Start: the empty language
            sink=sink,
            edges=out,
            name=name,
            controllable=controllable,
            check=False,
        )
        return prune(aut)


def _acc_eval(cond: object, marks: frozenset[int]) -> bool:
    if isinstance(cond, bool):
        return cond
    assert isinstance(cond, tuple), cond
    if cond[0] in ("&", "|"):
        a, b = _acc_eval(cond[1], marks), _acc_eval(cond[2], marks)
        return (a and b) if cond[0] == "&" else (a or b)
    kind, k, neg = cond
    present = (k in marks) != neg  # seen infinitely often on every run
    return present if kind == "Inf" else not present


@drops_frames_on_error
def read_hoa(text: str, *, file: str = "<hoa>") -> SafetyAutomaton:
    """Read one deterministic, all-accepting automaton (a monitor) from HOA v1 text.

    Returns a complete automaton with an explicit sink (missing edges are
    rejection), bad states pruned into the sink; not minimised.

    Raises:
        FormatError: malformed HOA, nondeterminism, alternation, or a
            non-trivial acceptance condition, with ``file:line:col``.
    """
    return _Reader(text, file).read()
