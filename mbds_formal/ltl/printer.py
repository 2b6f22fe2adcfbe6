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
)
from mbds_formal.ltl.parser import IDENT_RE

__all__ = ["to_string", "term_to_string", "atom_label", "quote_name"]

# precedence levels for printing (higher binds tighter); right-assoc ops
_LEVEL = {"->": 1, "<->": 1, "|": 2, "xor": 3, "&": 4, "U": 5, "R": 5, "W": 5, "M": 5}
_RIGHT = {"->", "<->", "U", "R", "W", "M"}
_UNARY_LEVEL = 6
_ATOM_LEVEL = 8
_RESERVED = {"U", "R", "V", "W", "M", "xor"}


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
    if isinstance(t, Var):
        return quote_name(t.name)
    if isinstance(t, EnumLit):
        return quote_name(t.name)
    if isinstance(t, Int):
        return str(t.value)
    if isinstance(t, Arith):
        rhs = term_to_string(t.rhs)
        if isinstance(t.rhs, Arith):
            rhs = f"({rhs})"
        return f"{term_to_string(t.lhs)} {t.op} {rhs}"
    raise TypeError(f"not a term: {t!r}")


def atom_label(atom: Atom) -> str:
    """The Spot proposition name of an atom: an AP's name, or the comparison (``x + 1 <= y``)."""
    if isinstance(atom, AP):
        return atom.name
    if isinstance(atom, Cmp):
        return f"{term_to_string(atom.lhs)} {atom.op} {term_to_string(atom.rhs)}"
    raise TypeError(f"not an atom: {atom!r}")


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
    def __init__(self, full: bool, quote_cmp: bool) -> None:
        self.full = full
        self.quote_cmp = quote_cmp

    def show(self, f: Formula, top: bool = False) -> tuple[str, int]:
        """Text and precedence level of ``f``."""
        if isinstance(f, Const):
            return ("true" if f.value else "false"), _ATOM_LEVEL
        if isinstance(f, AP):
            return quote_name(f.name), _ATOM_LEVEL
        if isinstance(f, Cmp):
            text = atom_label(f)
            if self.quote_cmp:
                return quote_name(text), _ATOM_LEVEL
            return text, _ATOM_LEVEL - 1
        if isinstance(f, Not | UnOp | Bounded):
            if isinstance(f, Not):
                head = "!"
            elif isinstance(f, UnOp):
                head = f.op + " " if f.op != "X[!]" else "X[!] "
            elif f.op == "X":
                head = f"X[{f.lo}] "
            else:
                head = f"{f.op}[{f.lo}..{f.hi}] "
            arg, lvl = self.show(f.arg)
            if lvl < _UNARY_LEVEL or lvl == _ATOM_LEVEL - 1:  # binary operand or comparison
                return f"{head.rstrip()}({arg})", _UNARY_LEVEL
            return head + arg, _UNARY_LEVEL
        if isinstance(f, BinOp):
            lvl = _LEVEL[f.op]
            ls, ll = self.show(f.lhs)
            rs, rl = self.show(f.rhs)
            if self.full:
                lpar = ll <= _ATOM_LEVEL - 1 and not isinstance(f.lhs, Not | UnOp | Bounded)
                rpar = rl <= _ATOM_LEVEL - 1 and not isinstance(f.rhs, Not | UnOp | Bounded)
            else:
                right = f.op in _RIGHT
                lpar = ll < lvl or (ll == lvl and right)
                rpar = rl < lvl or (rl == lvl and not right)
            if lpar:
                ls = f"({ls})"
            if rpar:
                rs = f"({rs})"
            return f"{ls} {f.op} {rs}", lvl
        raise TypeError(f"not a formula: {f!r}")
