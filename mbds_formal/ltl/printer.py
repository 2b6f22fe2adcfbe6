"""Printing formulas in Spot's syntax.

``to_string(f)`` parenthesises every binary sub-formula (Spot's
``full_parens``), so other tools read it unambiguously; ``full_parens=False``
prints the fewest parentheses that :func:`~mbds_formal.ltl.parser.parse_formula`
(and Spot) read back as the same tree. Atomic propositions whose names are not
plain identifiers, or that Spot's lexer would read differently (``Fa`` as
``F a``, ``U``, ``true``, ``xor``), are double-quoted, as Spot does.
Comparison atoms print as ``x + 1 <= y``; Spot cannot read those, so
``quote_cmp=True`` prints each one as a quoted proposition (``"x + 1 <= y"``),
which is also what :func:`atom_label` gives HOA output.
"""

from __future__ import annotations

from mbds_formal.errors import NotAFormulaError
from mbds_formal.ltl.ast import (
    AP,
    Arith,
    Atom,
    BinOp,
    Bounded,
    Cmp,
    Const,
    EnumLit,
    Formula,
    Int,
    Not,
    Term,
    UnOp,
    Var,
    fold,
)
from mbds_formal.ltl.lexer import IDENT_RE

__all__ = ["to_string", "term_to_string", "atom_label", "quote_name"]

# precedence levels for printing (higher binds tighter); right-assoc ops
_LEVEL = {"->": 1, "<->": 1, "|": 2, "xor": 3, "&": 4, "U": 5, "R": 5, "W": 5, "M": 5}
_RIGHT = {"->", "<->", "U", "R", "W", "M"}
_UNARY_LEVEL = 6
_ATOM_LEVEL = 8
_RESERVED = {"U", "R", "V", "W", "M", "xor"}


_FORMULA_NODES = "Const, AP, Cmp, Not, BinOp, UnOp or Bounded"


def _not_a(what: str, x: object, nodes: str) -> NotAFormulaError:
    """The error for printing ``x`` where a ``what`` is expected."""
    shown = repr(x)
    if len(shown) > 60:
        shown = shown[:57] + "..."
    return NotAFormulaError(
        f"cannot print {shown} (a {type(x).__name__}) as a {what}: it is not one",
        hint=f"build it from mbds_formal.ltl.ast ({nodes}) or read it with parse_formula",
    )


def quote_name(name: str) -> str:
    """``name`` as Spot reads it back: bare if it lexes as one proposition, else quoted."""
    if _is_bare(name):
        return name
    return '"' + name.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _is_bare(name: str) -> bool:
    if not IDENT_RE.fullmatch(name) or name in _RESERVED:
        return False
    if name.lower() in ("true", "false"):
        return False
    if name[0] in "FGX" and (len(name) == 1 or not name[1].isdigit()):
        return False
    return True


def term_to_string(t: Term) -> str:
    """A term: ``x + 1``, ``x - (y + 1)``, ``-3``."""

    def kids(u: Term) -> list[Term]:
        if isinstance(u, Arith):
            return [u.lhs, u.rhs]
        if not isinstance(u, Var | EnumLit | Int):
            raise _not_a("term", u, "Var, Int, EnumLit or Arith")
        return []

    def show(u: Term, args: list[str]) -> str:
        if isinstance(u, Var | EnumLit):
            return quote_name(u.name)
        if isinstance(u, Int):
            return str(u.value)
        assert isinstance(u, Arith), u
        lhs, rhs = args
        return f"{lhs} {u.op} ({rhs})" if isinstance(u.rhs, Arith) else f"{lhs} {u.op} {rhs}"

    return fold(t, kids, show)


def atom_label(atom: Atom) -> str:
    """The Spot proposition name of an atom: an AP's name, or the comparison (``x + 1 <= y``)."""
    if isinstance(atom, AP):
        return atom.name
    if isinstance(atom, Cmp):
        return f"{term_to_string(atom.lhs)} {atom.op} {term_to_string(atom.rhs)}"
    raise _not_a("atom", atom, "AP or Cmp")


def to_string(f: Formula, *, full_parens: bool = True, quote_cmp: bool = False) -> str:
    """``f`` in Spot's syntax.

    Args:
        f: the formula.
        full_parens: parenthesise every binary sub-formula (and every comparison
            under an operator); otherwise use the fewest parentheses.
        quote_cmp: print comparisons as quoted propositions, for Spot.
    """
    return _Printer(full_parens, quote_cmp).show(f, top=True)[0]


class _Printer:
    """Prints without recursion: the pieces go onto a list, written once at the end,
    so that a formula thousands of operators deep prints in linear time."""

    def __init__(self, full: bool, quote_cmp: bool) -> None:
        self.full = full
        self.quote_cmp = quote_cmp

    def level(self, f: Formula) -> int:
        """The precedence level of ``f`` as printed (it depends on ``f``'s own operator only)."""
        if isinstance(f, Const | AP):
            return _ATOM_LEVEL
        if isinstance(f, Cmp):
            return _ATOM_LEVEL if self.quote_cmp else _ATOM_LEVEL - 1
        if isinstance(f, Not | UnOp | Bounded):
            return _UNARY_LEVEL
        if isinstance(f, BinOp):
            return _LEVEL[f.op]
        raise _not_a("formula", f, _FORMULA_NODES)

    def show(self, f: Formula, top: bool = False) -> tuple[str, int]:
        """Text and precedence level of ``f``."""
        out: list[str] = []
        todo: list[Formula | str] = [f]
        while todo:
            g = todo.pop()
            if isinstance(g, str):
                out.append(g)
            elif isinstance(g, Const):
                out.append("true" if g.value else "false")
            elif isinstance(g, AP):
                out.append(quote_name(g.name))
            elif isinstance(g, Cmp):
                text = atom_label(g)
                out.append(quote_name(text) if self.quote_cmp else text)
            elif isinstance(g, Not | UnOp | Bounded):
                if isinstance(g, Not):
                    head = "!"
                elif isinstance(g, UnOp):
                    head = g.op + " " if g.op != "X[!]" else "X[!] "
                elif g.op == "X":
                    head = f"X[{g.lo}] "
                else:
                    head = f"{g.op}[{g.lo}..{g.hi}] "
                lvl = self.level(g.arg)
                if lvl < _UNARY_LEVEL or lvl == _ATOM_LEVEL - 1:  # binary operand or comparison
                    todo += [")", g.arg, head.rstrip() + "("]
                else:
                    todo += [g.arg, head]
            elif isinstance(g, BinOp):
                lvl = _LEVEL[g.op]
                ll, rl = self.level(g.lhs), self.level(g.rhs)
                if self.full:
                    lpar = ll <= _ATOM_LEVEL - 1 and not isinstance(g.lhs, Not | UnOp | Bounded)
                    rpar = rl <= _ATOM_LEVEL - 1 and not isinstance(g.rhs, Not | UnOp | Bounded)
                else:
                    right = g.op in _RIGHT
                    lpar = ll < lvl or (ll == lvl and right)
                    rpar = rl < lvl or (rl == lvl and not right)
                todo += [")", g.rhs, "("] if rpar else [g.rhs]
                todo.append(f" {g.op} ")
                todo += [")", g.lhs, "("] if lpar else [g.lhs]
            else:
                raise _not_a("formula", g, _FORMULA_NODES)
        return "".join(out), self.level(f)
