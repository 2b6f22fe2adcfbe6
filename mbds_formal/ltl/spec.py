"""Spec files: parameters, finite-domain variables, definitions, and LTL formulas.

The language is line-oriented (grammar and examples in ``docs/spec-language.md``)::

    # collision avoidance for N agents on a grid
    param N = 4
    param OBSTACLES = [5, 10]
    input  act[N] : {stay, up, down, left, right}
    output pos[N] : 0..N*N-1
    output grant : bool
    define collide(i, j) := pos[i] = pos[j]
    guarantee no_collision: forall i, j in 0..N-1, i < j: G !collide(i, j)

A statement starts in column 1; it continues on the following lines that are
indented, and on any line while a parenthesis or bracket is open. ``#``
starts a comment.

Decisions other stages rely on:

- An array ``pos[N]`` declares the variables ``pos0 .. pos{N-1}``;
  formulas write ``pos[i]`` (any constant index expression) or ``pos0``.
- ``forall`` expands to the conjunction of its instances, in order,
  left-nested (``exists`` to the disjunction); an empty range gives
  ``true`` (``false``). One spec formula stays one :class:`SpecFormula`.
- Definitions are expanded by substitution (lexically scoped: a body sees
  parameters and its own arguments); integer arguments bind indices.
- Parameters are folded: the formulas contain only :class:`Int`, and constant
  comparisons fold to :class:`Const`. Boolean variables appear as :class:`AP`,
  integer and enum variables as :class:`Var`, enum values as :class:`EnumLit`.
- Declared names are read as one word in formulas, even where Spot's lexer
  would split them (``GREEN`` is a name, not ``G REEN``); undeclared words
  follow Spot's rules.
- Unnamed formulas are named ``assume_1``, ``guarantee_2`` ... (1-based, per kind).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from mbds_formal import limits
from mbds_formal.errors import SpecError
from mbds_formal.fileio import read_text
from mbds_formal.ltl.ast import (
    BoolDomain,
    Domain,
    EnumDomain,
    Formula,
    IntRange,
    Owner,
    Pos,
)
from mbds_formal.ltl.lexer import IDENT_RE, Token, _Source, tokenize
from mbds_formal.ltl.parser import FormulaParser
from mbds_formal.ltl.templates import Define, Scope

__all__ = ["Spec", "SpecFormula", "Variable", "parse_spec", "load_spec"]

FormulaKind = Literal["assume", "guarantee"]
_KEYWORDS = ("param", "input", "output", "define", "assume", "guarantee")
_RESERVED = {"forall", "exists", "in", "bool"}
_OPERATOR_WORDS = {"U", "R", "V", "W", "M", "X", "F", "G", "xor"}
_FORMULA_RE = re.compile(r"(assume|guarantee)\b[ \t]*(?:([A-Za-z_][A-Za-z0-9_.]*)[ \t]*:(?!=))?")
_DEFINE_RE = re.compile(r"define[ \t]+([A-Za-z_][A-Za-z0-9_.]*)[ \t]*(?:\(([^)]*)\))?[ \t]*:=")
_PARAM_RE = re.compile(r"param[ \t]+([A-Za-z_][A-Za-z0-9_.]*)[ \t]*=")


@dataclass(frozen=True)
class Variable:
    """A declared finite-domain variable.

    Attributes:
        name: its name in formulas (``pos2`` for element 2 of array ``pos``).
        domain: ``bool``, ``lo..hi`` or an enum.
        owner: ``input`` (environment, proposed actions) or ``output`` (chosen by
            the shield or controller).
        pos: where it is declared.
        array: the array it belongs to, if any; ``index`` its index there.
    """

    name: str
    domain: Domain
    owner: Owner
    pos: Pos
    array: str | None = None
    index: int | None = None


@dataclass(frozen=True)
class SpecFormula:
    """One ``assume`` / ``guarantee`` statement, expanded."""

    name: str
    kind: FormulaKind
    formula: Formula
    pos: Pos


@dataclass
class Spec:
    """A parsed, type-checked spec file."""

    file: str
    params: dict[str, int] = field(default_factory=dict)
    variables: dict[str, Variable] = field(default_factory=dict)
    formulas: list[SpecFormula] = field(default_factory=list)
    lists: dict[str, tuple[int, ...]] = field(default_factory=dict)
    arrays: dict[str, int] = field(default_factory=dict)

    def guarantees(self) -> list[SpecFormula]:
        """The ``guarantee`` formulas, in file order."""
        return [f for f in self.formulas if f.kind == "guarantee"]

    def assumptions(self) -> list[SpecFormula]:
        """The ``assume`` formulas, in file order."""
        return [f for f in self.formulas if f.kind == "assume"]

    def domains(self) -> dict[str, Domain]:
        """Variable name -> domain, in declaration order."""
        return {n: v.domain for n, v in self.variables.items()}

    def inputs(self) -> list[str]:
        """Names of the ``input`` variables."""
        return [n for n, v in self.variables.items() if v.owner == "input"]

    def outputs(self) -> list[str]:
        """Names of the ``output`` variables."""
        return [n for n, v in self.variables.items() if v.owner == "output"]


def load_spec(path: str | Path, params: Mapping[str, int] | None = None) -> Spec:
    """Read and parse a spec file.

    Args:
        path: the file.
        params: values that replace the file's integer parameters of the same name
            (``{"N": 2}`` for ``param N = 4``): the same spec for another agent count.

    Raises:
        SpecError: the file cannot be read, or is malformed (with its position).
    """
    try:
        text = read_text(path, "a spec file", SpecError)
    except OSError as e:
        raise SpecError(f"cannot read spec file: {e.strerror or e}", file=str(path)) from None
    return parse_spec(text, str(path), params=params)


def parse_spec(text: str, file: str = "<spec>", params: Mapping[str, int] | None = None) -> Spec:
    """Parse and type-check a spec (``params``: see :func:`load_spec`).

    Raises:
        SpecError: with ``file:line:col``, the source line and a hint.
    """
    return _SpecParser(text, file, params).run()


def _code_part(line: str) -> str:
    """``line`` without its comment and quoted strings (for bracket counting)."""
    out, i, n = [], 0, len(line)
    while i < n:
        c = line[i]
        if c == "#":
            break
        if c == '"':
            j = i + 1
            while j < n and line[j] != '"':
                j += 2 if line[j] == "\\" else 1
            i = j + 1
            continue
        out.append(c)
        i += 1
    return "".join(out)


class _SpecParser:
    def __init__(self, text: str, file: str, params: Mapping[str, int] | None = None) -> None:
        self.file = file
        self.overrides = dict(params or {})
        self.lines = text.splitlines()
        self.src = _Source(file, self.lines)
        self.spec = Spec(file=file)
        self.scope = Scope(variables={})
        self.names: dict[str, Pos] = {}  # every declared name -> where
        self.counts = {"assume": 0, "guarantee": 0}

    # --------------------------------------------------------- statements
    def statements(self) -> list[tuple[int, int]]:
        """(first, last) 0-based line ranges of the statements."""
        out: list[tuple[int, int]] = []
        depth = 0
        for k, line in enumerate(self.lines):
            code = _code_part(line)
            if not code.strip():
                continue
            if depth <= 0 and not line[0].isspace():
                out.append((k, k))
                depth = 0
            elif not out:
                col = len(line) - len(line.lstrip()) + 1
                raise self.src.error(
                    "indented line outside a statement", k + 1, col,
                    hint="statements start in column 1; indented lines continue the previous one",
                )  # fmt: skip
            else:
                out[-1] = (out[-1][0], k)
            depth += sum(code.count(c) for c in "([{") - sum(code.count(c) for c in ")]}")
        return out

    def run(self) -> Spec:
        for first, last in self.statements():
            line = self.lines[first]
            word = re.match(r"[A-Za-z_]\w*", line)
            kw = word.group() if word else ""
            if kw not in _KEYWORDS:
                shown = kw or line.strip()[:1]
                raise self.src.error(
                    f"unknown statement '{shown}'",
                    first + 1,
                    1,
                    hint="statements start with param, input, output, define, assume or guarantee",
                )
            getattr(self, "stmt_" + kw)(first, last)
        return self.spec

    def rest(self, first: int, last: int, col: int, *, formula: bool) -> list[Token]:
        """Tokens of the statement from 0-based column ``col`` of its first line."""
        text = "\n".join([self.lines[first][col:]] + self.lines[first + 1 : last + 1])
        return tokenize(
            text,
            src=self.src,
            line_offset=first,
            col_offset=col,
            spot_words=formula,
            comments=True,
            names=self.names,
        )

    def parser(self, toks: list[Token]) -> FormulaParser:
        return FormulaParser(toks, self.scope, self.src)

    def declare(self, name: str, t: Token | Pos, what: str) -> None:
        line, col = (t.line, t.col)
        if name in self.names:
            p = self.names[name]
            raise self.src.error(
                f"duplicate declaration of '{name}' (first declared at {p.line}:{p.col})", line, col
            )
        bad = not IDENT_RE.fullmatch(name) or name in _RESERVED or name in _OPERATOR_WORDS
        if bad or name.lower() in ("true", "false"):
            if name in _OPERATOR_WORDS:
                hint = f"'{name}' is an LTL operator"
            elif IDENT_RE.fullmatch(name):
                hint = f"'{name}' is a keyword"
            else:
                hint = "a name is letters, digits, '_' and single inner dots"
            raise self.src.error(f"'{name}' cannot be used as {what} name", line, col, hint=hint)
        self.names[name] = Pos(line, col, self.file)

    # -------------------------------------------------------------- param
    def stmt_param(self, first: int, last: int) -> None:
        m = _PARAM_RE.match(self.lines[first])
        if not m:
            raise self.src.error(
                "malformed parameter", first + 1, 1, hint="write: param N = 4 (or param L = [1, 2])"
            )
        name = m.group(1)
        p = self.parser(self.rest(first, last, m.end(), formula=False))
        start = p.peek()
        if p.at("["):
            p.next()
            vals: list[int] = []
            while not p.at("]"):
                vals.append(p.constant("a list element"))
                if not p.at(","):
                    break
                p.next()
            p.expect("]", "to close the list")
            p.expect_end()
            self.declare(name, Pos(first + 1, m.start(1) + 1), "a parameter")
            self.spec.lists[name] = self.scope.lists[name] = tuple(vals)
            return
        if start.kind == "eof":
            raise p.err("missing value of the parameter", start, hint=f"param {name} = 4")
        value = p.constant("a parameter value")
        p.expect_end()
        value = self.overrides.get(name, value)
        self.declare(name, Pos(first + 1, m.start(1) + 1), "a parameter")
        self.spec.params[name] = self.scope.ints[name] = value

    # ----------------------------------------------------------- variables
    def stmt_input(self, first: int, last: int) -> None:
        self.variables(first, last, "input")

    def stmt_output(self, first: int, last: int) -> None:
        self.variables(first, last, "output")

    def variables(self, first: int, last: int, owner: Owner) -> None:
        p = self.parser(self.rest(first, last, len(owner), formula=False))
        decls: list[tuple[Token, int | None]] = []
        while True:
            t = p.expect_ident(f"after '{owner}'")
            size = None
            if p.at("["):
                lb = p.next()
                st = p.peek()
                size = p.constant("an array size")
                if size < 1:
                    raise p.err(f"array size must be at least 1, got {size}", st)
                if limits.MAX_ARRAY.exceeded(size):
                    raise p.err(
                        limits.MAX_ARRAY.message(f"the array size {size} of {t.value}"),
                        st,
                        hint=limits.MAX_ARRAY.hint,
                    )
                p.bracket_close(lb, t)
            decls.append((t, size))
            if not p.at(","):
                break
            p.next()
        p.expect(":", "before the domain (e.g. ': bool', ': 0..7', ': {A, B}')")
        dom = self.domain(p)
        p.expect_end()
        assert self.scope.variables is not None
        for t, size in decls:
            name: str = t.value  # type: ignore[assignment]
            pos = Pos(t.line, t.col, self.file)
            if size is None:
                self.declare(name, t, "a variable")
                self.spec.variables[name] = Variable(name, dom, owner, pos)
                self.scope.variables[name] = dom
                continue
            self.declare(name, t, "an array")
            for k in range(size):
                el = f"{name}{k}"
                self.declare(el, t, "a variable")
                self.spec.variables[el] = Variable(el, dom, owner, pos, array=name, index=k)
                self.scope.variables[el] = dom
            self.spec.arrays[name] = self.scope.arrays[name] = size

    def domain(self, p: FormulaParser) -> Domain:
        t = p.peek()
        if t.kind == "ident" and t.value == "bool":
            p.next()
            return BoolDomain()
        if p.at("{"):
            p.next()
            values: list[str] = []
            while True:
                v = p.expect_ident("in the enum")
                if v.value in values:
                    raise p.err(f"duplicate enum value '{v.value}'", v)
                if v.value in self.names and v.value not in self.scope.enum_values:
                    raise p.err(f"enum value '{v.value}' clashes with a declared name", v)
                if v.value not in self.scope.enum_values:
                    self.declare(v.value, v, "an enum value")  # type: ignore[arg-type]
                values.append(v.value)  # type: ignore[arg-type]
                if not p.at(","):
                    break
                p.next()
            p.expect("}", "to close the enum")
            dom = EnumDomain(tuple(values))
            for value in values:
                self.scope.enum_values.setdefault(value, dom)
            return dom
        if t.kind == "eof":
            raise p.err("missing domain", t, hint="bool, lo..hi, or {A, B, C}")
        lo_t = p.peek()
        lo = p.constant("a domain bound")
        if not p.at(".."):
            raise p.err(
                f"expected '..' in the range domain, found {p.peek().show()}",
                p.peek(),
                hint="bool, lo..hi, or {A, B, C}",
            )
        p.next()
        hi_t = p.peek()
        hi = p.constant("a domain bound")
        if hi < lo:
            raise p.err(f"empty domain {lo}..{hi}", hi_t)
        if limits.MAX_DOMAIN.exceeded(hi - lo + 1):
            raise p.err(
                limits.MAX_DOMAIN.message(f"the domain {lo}..{hi} ({hi - lo + 1} values)"),
                lo_t,
                hint=limits.MAX_DOMAIN.hint,
            )
        return IntRange(lo, hi)

    # --------------------------------------------------------- definitions
    def stmt_define(self, first: int, last: int) -> None:
        line = self.lines[first]
        m = _DEFINE_RE.match(line)
        if not m:
            raise self.src.error(
                "malformed definition", first + 1, 1,
                hint="write: define name := formula, or define name(i, j) := formula",
            )  # fmt: skip
        name = m.group(1)
        params: tuple[str, ...] = ()
        if m.group(2) is not None:
            params = tuple(x.strip() for x in m.group(2).split(",") if x.strip())
            col = m.start(2)
            for x in params:
                c = line.index(x, col)
                if not IDENT_RE.fullmatch(x) or x in self.names:
                    raise self.src.error(f"bad parameter name '{x}' of {name}", first + 1, c + 1)
                col = c + len(x)
            if len(set(params)) != len(params):
                raise self.src.error(
                    f"repeated parameter name in {name}", first + 1, m.start(2) + 1
                )
        toks = self.rest(first, last, m.end(), formula=True)
        if toks[0].kind == "eof":
            raise self.src.error(f"empty definition of {name}", first + 1, m.end() + 1)
        pos = Pos(first + 1, m.start(1) + 1, self.file)
        d = Define(name, params, toks, pos)
        if not params:  # check the body now; uses re-expand it
            p = self.parser(toks)
            d.value = p.expr(0)
            p.expect_end()
        self.declare(name, pos, "a definition")
        self.scope.defines[name] = d

    # ------------------------------------------------------------ formulas
    def stmt_assume(self, first: int, last: int) -> None:
        self.formula(first, last)

    def stmt_guarantee(self, first: int, last: int) -> None:
        self.formula(first, last)

    def formula(self, first: int, last: int) -> None:
        m = _FORMULA_RE.match(self.lines[first])
        assert m, self.lines[first]
        kind: FormulaKind = m.group(1)  # type: ignore[assignment]
        self.counts[kind] += 1
        name = m.group(2) or f"{kind}_{self.counts[kind]}"
        pos = Pos(first + 1, (m.start(2) if m.group(2) else 0) + 1, self.file)
        if any(f.name == name for f in self.spec.formulas):
            raise self.src.error(f"duplicate formula name '{name}'", pos.line, pos.col)
        toks = self.rest(first, last, m.end(), formula=True)
        if toks[0].kind == "eof":
            raise self.src.error(
                f"missing formula after '{kind}'", first + 1, m.end() + 1,
                hint=f"{kind} name: G(...)",
            )  # fmt: skip
        f = self.parser(toks).parse_formula_to_end()
        self.spec.formulas.append(SpecFormula(name, kind, f, pos))
