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

Formulas can be deep (a ``forall`` over many indices is a left-nested
conjunction, ``F[0..n]`` unfolds to a chain of ``n`` next-steps), so nothing here
recurses on the depth: a node's hash is computed once, when it is built, from
its children's hashes; equality walks both trees with an explicit stack; and
:func:`fold` evaluates a function bottom-up for the other stages.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Literal, TypeAlias, TypeVar

__all__ = [
    "conjoin",
    "variables_of",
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
    "fold",
]


@dataclass(frozen=True, slots=True)
class Pos:
    """A 1-based source position."""

    line: int
    col: int
    file: str | None = None


def _pos() -> Pos | None:
    return field(default=None, compare=False, hash=False, repr=False)


_KEYS: dict[type, tuple[str, ...]] = {}


def _keys(cls: type) -> tuple[str, ...]:
    """The fields of a node class that take part in equality (all but ``pos``)."""
    k = _KEYS.get(cls)
    if k is None:
        k = _KEYS[cls] = tuple(f.name for f in fields(cls) if f.compare)
    return k


class _Node:
    """Base of the AST classes: hash cached at construction, equality without recursion."""

    __slots__ = ("_h",)
    _h: int

    def __post_init__(self) -> None:
        # children are built first, so their hashes are known: O(1) per node
        h = hash((type(self).__name__, *(getattr(self, k) for k in _keys(type(self)))))
        object.__setattr__(self, "_h", h)

    def __hash__(self) -> int:
        return self._h

    def __eq__(self, other: object) -> bool:
        if self is other:
            return True
        if type(other) is not type(self):
            return NotImplemented
        stack: list[tuple[Any, Any]] = [(self, other)]
        while stack:
            a, b = stack.pop()
            if a is b:
                continue
            if type(a) is not type(b) or a._h != b._h:
                return False
            for k in _keys(type(a)):
                x, y = getattr(a, k), getattr(b, k)
                if isinstance(x, _Node):
                    stack.append((x, y))
                elif x != y:
                    return False
        return True

    def __reduce__(self) -> tuple[type, tuple[Any, ...]]:
        # rebuild through __init__, which recomputes the cached hash (string hashes
        # differ between processes)
        return (type(self), tuple(getattr(self, f.name) for f in fields(self) if f.init))  # type: ignore[arg-type]


# --------------------------------------------------------------------- terms


@dataclass(frozen=True, slots=True, eq=False)
class Var(_Node):
    """A finite-domain variable used as a term."""

    name: str
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True, eq=False)
class Int(_Node):
    """An integer literal."""

    value: int
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True, eq=False)
class EnumLit(_Node):
    """A value of an enumerated domain (``RED`` in ``c = RED``)."""

    name: str
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True, eq=False)
class Arith(_Node):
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


@dataclass(frozen=True, slots=True, eq=False)
class Const(_Node):
    """``true`` or ``false``."""

    value: bool
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True, eq=False)
class AP(_Node):
    """An atomic proposition."""

    name: str
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True, eq=False)
class Cmp(_Node):
    """An atom over finite-domain terms: ``lhs op rhs`` with op in :data:`CMP_OPS`."""

    op: Literal["=", "!=", "<", "<=", ">", ">="]
    lhs: Term
    rhs: Term
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True, eq=False)
class Not(_Node):
    """``! arg``."""

    arg: Formula
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True, eq=False)
class BinOp(_Node):
    """A binary operator, one of :data:`BINARY_OPS`."""

    op: Literal["&", "|", "->", "<->", "xor", "U", "W", "R", "M"]
    lhs: Formula
    rhs: Formula
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True, eq=False)
class UnOp(_Node):
    """A unary temporal operator: ``X`` (next), ``F``, ``G``, ``X[!]`` (strong next)."""

    op: Literal["X", "F", "G", "X[!]"]
    arg: Formula
    pos: Pos | None = _pos()


@dataclass(frozen=True, slots=True, eq=False)
class Bounded(_Node):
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


def variables_of(f: Formula) -> set[str]:
    """The variables a formula's atoms mention (primes dropped)."""
    out: set[str] = set()
    for g in subformulas(f):
        if isinstance(g, AP):
            out.add(g.name.rstrip("'"))
        elif isinstance(g, Cmp):
            stack: list[object] = [g.lhs, g.rhs]
            while stack:
                t = stack.pop()
                if isinstance(t, Var):
                    out.add(t.name.rstrip("'"))
                elif isinstance(t, Arith):
                    stack += [t.lhs, t.rhs]
                elif isinstance(t, UnOp):
                    stack.append(t.arg)
    return out


def conjoin(fs: Iterable[Formula]) -> Formula:
    """``f1 & f2 & ...`` left-nested, in order (``true`` for none): the one formula
    conjunction helper."""
    out: Formula | None = None
    for f in fs:
        out = f if out is None else BinOp("&", out, f)
    return Const(True) if out is None else out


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


K = TypeVar("K")
R = TypeVar("R")


def fold(
    root: K,
    children: Callable[[K], Sequence[K]],
    combine: Callable[[K, list[R]], R],
    *,
    memo: dict[Hashable, R] | None = None,
    key: Callable[[K], Hashable] | None = None,
) -> R:
    """``combine(node, [results of its children])``, bottom-up, without recursion.

    The order of calls is that of the recursive definition: ``children(node)``
    before the node's sub-trees are visited (so checks made there fire in
    pre-order), the children left to right, ``combine`` after them. With
    ``memo``, a node whose ``key`` (default: the node itself) is in ``memo`` is
    not visited again, and every result is stored there.

    Args:
        root: where to start (a formula, a term, a BDD node, or a tuple with context).
        children: the sub-problems of a node, left to right (``[]`` for a leaf).
        combine: a node's result from its children's results.
        memo: results by key, shared between calls if the caller keeps it.
        key: the memo key of a node.
    """
    vals: list[R] = []
    stack: list[tuple[K, int]] = [(root, -1)]
    while stack:
        node, n = stack.pop()
        if n < 0:
            if memo is not None:
                k = node if key is None else key(node)
                if k in memo:
                    vals.append(memo[k])
                    continue
            kids = children(node)
            stack.append((node, len(kids)))
            stack.extend((c, -1) for c in reversed(kids))
            continue
        args = vals[len(vals) - n :]
        del vals[len(vals) - n :]
        r = combine(node, args)
        if memo is not None:
            memo[node if key is None else key(node)] = r
        vals.append(r)
    return vals[-1]
