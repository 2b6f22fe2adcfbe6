"""Abstract syntax of LTL formulas with atoms over finite-domain variables.

Nodes are frozen dataclasses: hashable, compared structurally. Source positions
(``pos``) are carried for error messages but take no part in equality, so a
formula printed and parsed again compares equal to the original.

Formulas (:data:`Formula`):

- :class:`Const` ``true`` / ``false``
- :class:`AP` an atomic proposition (an identifier, a quoted name, or a
  boolean variable of a spec)
- :class:`Cmp` an atom comparing two finite-domain terms (``x + 1 <= y``)
- :class:`Not`, :class:`BinOp` (``& | -> <-> xor U W R M``),
  :class:`UnOp` (``X F G`` and Spot's strong next ``X[!]``),
  :class:`Bounded` (``X[n]``, ``F[a..b]``, ``G[a..b]``).

Terms (:data:`Term`): :class:`Var`, :class:`Int`, :class:`EnumLit`,
:class:`Arith` (``+ -``).

Domains of spec variables: :class:`BoolDomain`, :class:`IntRange`,
:class:`EnumDomain`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, TypeAlias

__all__ = [
    "Pos",
    "Const",
    "AP",
    "Cmp",
    "Not",
    "BinOp",
    "UnOp",
    "Bounded",
    "Var",
    "Int",
    "EnumLit",
    "Arith",
    "Formula",
    "Term",
    "Atom",
    "BoolDomain",
    "IntRange",
    "EnumDomain",
    "Domain",
    "Owner",
    "BINARY_OPS",
    "UNARY_OPS",
    "CMP_OPS",
    "is_atom",
    "subformulas",
    "atoms",
]


@dataclass(frozen=True, slots=True)
class Pos:
    """A 1-based source position."""

    line: int
    col: int
    file: str | None = None


def _pos() -> Pos | None:
    return field(default=None, compare=False, hash=False, repr=False)  # type: ignore[return-value]


# --------------------------------------------------------------------- terms


@dataclass(frozen=True, slots=True)
class Var:
    """A finite-domain variable used as a term."""

    name: str
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True)
class Int:
    """An integer literal."""

    value: int
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True)
class EnumLit:
    """A value of an enumerated domain (``RED`` in ``c = RED``)."""

    name: str
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True)
class Arith:
    """``lhs + rhs`` or ``lhs - rhs`` over integer terms."""

    op: Literal["+", "-"]
    lhs: Term
    rhs: Term
    pos: Pos | None = _pos()


Term: TypeAlias = Var | Int | EnumLit | Arith

# ------------------------------------------------------------------ formulas

BINARY_OPS = ("&", "|", "->", "<->", "xor", "U", "W", "R", "M")
UNARY_OPS = ("X", "F", "G", "X[!]")
CMP_OPS = ("=", "!=", "<", "<=", ">", ">=")


@dataclass(frozen=True, slots=True)
class Const:
    """``true`` or ``false``."""

    value: bool
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True)
class AP:
    """An atomic proposition."""

    name: str
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True)
class Cmp:
    """An atom over finite-domain terms: ``lhs op rhs`` with op in :data:`CMP_OPS`."""

    op: Literal["=", "!=", "<", "<=", ">", ">="]
    lhs: Term
    rhs: Term
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True)
class Not:
    """``! arg``."""

    arg: Formula
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True)
class BinOp:
    """A binary operator, one of :data:`BINARY_OPS`."""

    op: Literal["&", "|", "->", "<->", "xor", "U", "W", "R", "M"]
    lhs: Formula
    rhs: Formula
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True)
class UnOp:
    """A unary temporal operator: ``X`` (next), ``F``, ``G``, ``X[!]`` (strong next)."""

    op: Literal["X", "F", "G", "X[!]"]
    arg: Formula
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True)
class Bounded:
    """Spot's bounded sugar: ``X[n] f`` (``lo == hi == n``), ``F[lo..hi] f``, ``G[lo..hi] f``."""

    op: Literal["X", "F", "G"]
    lo: int
    hi: int
    arg: Formula
    pos: Pos | None = _pos()


Formula: TypeAlias = Const | AP | Cmp | Not | BinOp | UnOp | Bounded
Atom: TypeAlias = AP | Cmp
"""What edge guards of automata range over: atomic propositions and comparisons."""

Owner: TypeAlias = Literal["input", "output"]

# ------------------------------------------------------------------- domains


@dataclass(frozen=True, slots=True)
class BoolDomain:
    """``bool``."""

    def __len__(self) -> int:
        return 2


@dataclass(frozen=True, slots=True)
class IntRange:
    """``lo..hi`` (both inclusive)."""

    lo: int
    hi: int

    def __len__(self) -> int:
        return self.hi - self.lo + 1


@dataclass(frozen=True, slots=True)
class EnumDomain:
    """``{A, B, C}``: values in declaration order (encoded as 0, 1, 2 ...)."""

    values: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.values)


Domain: TypeAlias = BoolDomain | IntRange | EnumDomain

# ------------------------------------------------------------------- helpers


def is_atom(f: Formula) -> bool:
    """True for the nodes automata guards range over (:class:`AP`, :class:`Cmp`)."""
    return isinstance(f, AP | Cmp)


def subformulas(f: Formula) -> list[Formula]:
    """All sub-formulas of ``f`` in post-order (children before parents), ``f`` last."""
    out: list[Formula] = []
    stack: list[tuple[Formula, bool]] = [(f, False)]
    while stack:
        g, done = stack.pop()
        if done:
            out.append(g)
            continue
        stack.append((g, True))
        if isinstance(g, Not | UnOp | Bounded):
            stack.append((g.arg, False))
        elif isinstance(g, BinOp):
            stack.append((g.rhs, False))
            stack.append((g.lhs, False))
    return out


def atoms(f: Formula) -> list[Atom]:
    """The distinct atoms of ``f`` in order of first occurrence (left to right)."""
    seen: dict[Atom, None] = {}
    for g in subformulas(f):
        if isinstance(g, AP | Cmp):
            seen.setdefault(g, None)
    return list(seen)
