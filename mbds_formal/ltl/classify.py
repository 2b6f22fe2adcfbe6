"""Classification of formulas: negation normal form, syntactic safety, GR(1) shapes.

Semantics are Spot's LTL over infinite words, where ``X`` and ``X[!]``
coincide. :func:`nnf` keeps ``X`` and ``X[!]`` as written when not negated,
and turns a negated next of either kind into the weak ``X`` (``!X[!] a`` is
``X !a``): that keeps ``!X[!] a`` a safety formula, as in Spot's classes,
which are defined with negation swapping safety and guarantee. The bounded
sugar is kept (``!F[a..b] f`` is ``G[a..b] !f``, ``!X[n] f`` is ``X[n] !f``).

Syntactic safety is Spot's class: in negation normal form, no ``U``, ``F``,
``M`` (bounded ``F[a..b]`` is fine: it unfolds to ``X`` and ``|``; so is the
strong next ``X[!]``, which on infinite words is ``X``). Syntactic guarantee is
the dual: no ``G``, ``R``, ``W`` (bounded ``G[a..b]`` is fine).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, TypeAlias

from mbds_formal.errors import NotSafetyError
from mbds_formal.ltl.ast import AP, BinOp, Bounded, Cmp, Const, Formula, Not, UnOp, atoms, fold
from mbds_formal.ltl.printer import to_string

__all__ = [
    "nnf",
    "nnf_children",
    "first_unsafe",
    "is_syntactic_safety",
    "is_syntactic_guarantee",
    "safety_rewrite",
    "check_safety",
    "gr1_kind",
    "GR1Kind",
    "Classification",
    "classify",
    "conjuncts",
    "temporal_depth",
    "next_depth",
    "is_state_formula",
]

GR1Kind: TypeAlias = Literal["init", "invariant", "transition", "justice"]

_DUAL = {"&": "|", "|": "&", "U": "R", "R": "U", "W": "M", "M": "W"}


def nnf(f: Formula) -> Formula:
    """Negation normal form: ``!`` only on atoms; ``-> <-> xor`` expanded.

    Each new node keeps the position of the node it comes from, so errors
    about a sub-formula of the NNF point into the user's text.
    """
    return _nnf(f, False)


_Item = tuple[Formula, bool]  # a sub-formula and whether it is negated


def nnf_children(item: _Item) -> list[_Item]:
    """The children of a (sub-formula, negated) item in the NNF walk: negations pushed
    through ``!``, ``->``, ``<->`` and ``xor`` (shared with the translator's NNF)."""
    f, neg = item
    if isinstance(f, Not):
        return [(f.arg, not neg)]
    if isinstance(f, UnOp | Bounded):
        return [(f.arg, neg)]
    if isinstance(f, BinOp):
        a, b = f.lhs, f.rhs
        if f.op == "->":
            return [(a, not neg), (b, neg)]
        if f.op in ("<->", "xor"):
            if (f.op == "<->") != neg:  # (a & b) | (!a & !b)
                return [(a, False), (b, False), (a, True), (b, True)]
            return [(a, False), (b, True), (a, True), (b, False)]  # (a & !b) | (!a & b)
        return [(a, neg), (b, neg)]
    return []


def _nnf_combine(item: _Item, args: list[Formula]) -> Formula:
    f, neg = item
    p = f.pos
    if isinstance(f, Const):
        return Const(f.value != neg, pos=p)
    if isinstance(f, AP | Cmp):
        return Not(f, pos=p) if neg else f
    if isinstance(f, Not):
        return args[0]
    if isinstance(f, UnOp):
        if f.op in ("X", "X[!]"):
            return UnOp("X" if neg else f.op, args[0], pos=p)
        uop = f.op if not neg else ("G" if f.op == "F" else "F")
        return UnOp(uop, args[0], pos=p)
    if isinstance(f, Bounded):
        bop = f.op if not neg or f.op == "X" else ("G" if f.op == "F" else "F")
        return Bounded(bop, f.lo, f.hi, args[0], pos=p)
    assert isinstance(f, BinOp), f
    op = f.op
    if op == "->":
        # a -> b == !a | b ; !(a -> b) == a & !b
        return BinOp("&" if neg else "|", args[0], args[1], pos=p)
    if op in ("<->", "xor"):
        return BinOp(
            "|", BinOp("&", args[0], args[1], pos=p), BinOp("&", args[2], args[3], pos=p), pos=p
        )
    return BinOp(_DUAL[op] if neg else op, args[0], args[1], pos=p)  # type: ignore[arg-type]


def _nnf(f: Formula, neg: bool) -> Formula:
    # memoised by the identity of the sub-formula, so that the two copies of each side
    # of a `<->` are not walked again (nested `<->` would be exponential otherwise);
    # distinct occurrences stay distinct nodes, which error positions rely on
    memo: dict = {}
    return fold((f, neg), nnf_children, _nnf_combine, memo=memo, key=lambda it: (id(it[0]), it[1]))


def _first_bad(g: Formula, bad_unary: frozenset[str], bad_binary: frozenset[str]) -> Formula | None:
    """The first offending node of an NNF formula, pre-order, left to right."""
    stack = [g]
    seen: set[int] = set()  # the NNF shares the two copies of each side of a `<->`
    while stack:
        h = stack.pop()
        if id(h) in seen:
            continue
        seen.add(id(h))
        if isinstance(h, UnOp):
            if h.op in bad_unary:
                return h
            stack.append(h.arg)
        elif isinstance(h, BinOp):
            if h.op in bad_binary:
                return h
            stack.append(h.rhs)
            stack.append(h.lhs)
        elif isinstance(h, Not | Bounded):
            stack.append(h.arg)
    return None


_UNSAFE_UNARY = frozenset({"F"})
_UNSAFE_BINARY = frozenset({"U", "M"})


def first_unsafe(g: Formula) -> Formula | None:
    """The first sub-formula of ``g`` outside the safety fragment (``F``, ``U``, ``M``),
    pre-order, left to right, or ``None`` when ``g`` is syntactic safety.

    ``g`` must be in negation normal form (:func:`nnf`); the one search that
    :func:`is_syntactic_safety`, :func:`check_safety` and the translators use.
    """
    return _first_bad(g, _UNSAFE_UNARY, _UNSAFE_BINARY)


def is_syntactic_safety(f: Formula) -> bool:
    """Spot's syntactic safety: in NNF no ``U``, ``F``, ``M`` (``X[!]`` is ``X`` here)."""
    return first_unsafe(nnf(f)) is None


def is_syntactic_guarantee(f: Formula) -> bool:
    """Spot's syntactic guarantee (co-safety): in NNF no ``G``, ``R``, ``W``."""
    return _first_bad(nnf(f), frozenset({"G"}), frozenset({"R", "W"})) is None


def check_safety(f: Formula, *, file: str | None = None) -> None:
    """Raise :class:`NotSafetyError` unless ``f`` is syntactic safety.

    The error names the first offending sub-formula of the NNF (printed), its
    position in the source (the node it came from), and how to fix it.

    Raises:
        NotSafetyError: ``f`` is not syntactic safety.
    """
    g = nnf(f)
    bad = first_unsafe(g)
    if bad is None:
        return
    text = to_string(bad)
    under_g = _is_under(g, bad, "G")
    if isinstance(bad, UnOp) and bad.op == "F":
        arg = to_string(bad.arg, full_parens=True)
        arg = arg if isinstance(bad.arg, AP | Const | Not | UnOp | Bounded) else f"({arg})"
        where = "under G is a liveness obligation" if under_g else "is an eventuality"
        hint = f"F {arg} {where}; bound it: F[0..k] {arg}"
    elif isinstance(bad, BinOp) and bad.op == "U":
        hint = "a U b requires b to happen eventually; use the weak until a W b, or bound the wait"
    else:
        hint = "a M b requires a to happen eventually; use the weak release a R b"
    negated = not _occurs(f, bad)
    note = " (from a negation: the NNF of the formula contains it)" if negated else ""
    pos = bad.pos
    better = safety_rewrite(f)
    if better is not None:
        shown = to_string(better, full_parens=False)
        raise NotSafetyError(
            f"{to_string(f, full_parens=False)} is a safety property semantically but not "
            f"syntactically: its sub-formula {text}{note} is outside Spot's syntactic "
            "safety class, which the translation needs",
            subformula=text,
            file=(pos.file if pos and pos.file else file),
            line=pos.line if pos else None,
            column=pos.col if pos else None,
            hint=f"rewrite it as the equivalent syntactic safety formula {shown}",
        )
    raise NotSafetyError(
        f"not a safety formula: {text}{note}",
        subformula=text,
        file=(pos.file if pos and pos.file else file),
        line=pos.line if pos else None,
        column=pos.col if pos else None,
        hint=hint,
    )


_MAX_VALID_ATOMS = 12  # the validity check of a side condition enumerates 2^n valuations


def _valid(f: Formula) -> bool:
    """Whether a state formula is true under every valuation of its atoms, each atom an
    independent boolean (sound: a formula valid so is valid for comparisons too)."""
    names = atoms(f)
    if len(names) > _MAX_VALID_ATOMS:
        return False

    def value(g: Formula, v: dict) -> bool:
        def combine(h: Formula, args: list[bool]) -> bool:
            if isinstance(h, Const):
                return h.value
            if isinstance(h, AP | Cmp):
                return v[h]
            if isinstance(h, Not):
                return not args[0]
            assert isinstance(h, BinOp)
            a, b = args
            return {"&": a and b, "|": a or b, "->": not a or b, "<->": a == b, "xor": a != b}[h.op]

        return fold(g, _kids, combine)

    for bits in range(2 ** len(names)):
        v = {x: bool((bits >> k) & 1) for k, x in enumerate(names)}
        if not value(f, v):
            return False
    return True


def _rewrite_or(f: BinOp) -> Formula:
    """``f = l | r`` in NNF, rewritten to syntactic safety by one of two equivalences:

    - ``(a U b) | G a`` is ``a W b``;
    - ``(a U c) | G d`` with ``d`` and ``c`` state formulas and ``d | c`` valid is
      ``(a | G d) W c`` (``F r -> (!p U r)``, i.e. ``G !r | (!p U r)``, is
      ``(!p | G !r) W r``): before the first ``c`` either ``a`` holds, or ``d``
      holds from there on, and since ``!d`` implies ``c`` it held before too.
    """
    p = f.pos
    for u, g in ((f.lhs, f.rhs), (f.rhs, f.lhs)):
        if not (isinstance(u, BinOp) and u.op == "U" and isinstance(g, UnOp) and g.op == "G"):
            continue
        a, c, d = u.lhs, u.rhs, g.arg
        if d == a:
            return BinOp("W", a, c, pos=p)
        if is_state_formula(d) and is_state_formula(c) and _valid(BinOp("|", d, c)):
            return BinOp("W", BinOp("|", a, g, pos=p), c, pos=p)
    return f


def _rewrite_combine(f: Formula, args: list[Formula]) -> Formula:
    if isinstance(f, BinOp):
        g = BinOp(f.op, args[0], args[1], pos=f.pos)
        return _rewrite_or(g) if g.op == "|" else g
    if isinstance(f, Not):
        return Not(args[0], pos=f.pos)
    if isinstance(f, UnOp):
        return UnOp(f.op, args[0], pos=f.pos)
    if isinstance(f, Bounded):
        return Bounded(f.op, f.lo, f.hi, args[0], pos=f.pos)
    return f


def safety_rewrite(f: Formula) -> Formula | None:
    """An equivalent syntactic safety formula for ``f`` found by the rewrites of
    :func:`_rewrite_or` on its NNF, or ``None`` (``f`` is then not syntactic safety
    and not known to be safety at all: deciding that needs an automaton)."""
    g = fold(nnf(f), _kids, _rewrite_combine)
    return g if first_unsafe(g) is None else None


def _occurs(f: Formula, g: Formula) -> bool:
    from mbds_formal.ltl.ast import subformulas

    return any(h is g or h == g for h in subformulas(f))


def _is_under(root: Formula, target: Formula, op: str) -> bool:
    """Whether ``target`` (by identity) sits under a unary ``op`` in ``root``."""
    stack: list[tuple[Formula, bool]] = [(root, False)]
    seen: set[tuple[int, bool]] = set()
    while stack:
        h, under = stack.pop()
        if (id(h), under) in seen:
            continue
        seen.add((id(h), under))
        if h is target:
            return under
        if isinstance(h, UnOp | Bounded):
            stack.append((h.arg, under or (isinstance(h, UnOp) and h.op == op)))
        elif isinstance(h, Not):
            stack.append((h.arg, under))
        elif isinstance(h, BinOp):
            stack.append((h.lhs, under))
            stack.append((h.rhs, under))
    return False


# ------------------------------------------------------------------ GR(1)


def is_state_formula(f: Formula) -> bool:
    """No temporal operator (only atoms, constants and boolean connectives)."""
    stack = [f]
    while stack:
        g = stack.pop()
        if isinstance(g, Const | AP | Cmp):
            continue
        if isinstance(g, Not):
            stack.append(g.arg)
        elif isinstance(g, BinOp) and g.op in ("&", "|", "->", "<->", "xor"):
            stack += (g.rhs, g.lhs)
        else:
            return False
    return True


def _one_step(f: Formula) -> bool:
    """Boolean combination of state formulas and ``X`` of state formulas."""
    stack = [f]
    while stack:
        g = stack.pop()
        if isinstance(g, Const | AP | Cmp):
            continue
        if isinstance(g, UnOp) and g.op == "X":
            if not is_state_formula(g.arg):
                return False
        elif isinstance(g, Bounded) and g.op == "X" and g.lo <= 1:
            if not is_state_formula(g.arg):
                return False
        elif isinstance(g, Not):
            stack.append(g.arg)
        elif isinstance(g, BinOp) and g.op in ("&", "|", "->", "<->", "xor"):
            stack += (g.rhs, g.lhs)
        else:
            return False
    return True


def gr1_kind(f: Formula) -> GR1Kind | None:
    """The GR(1) shape of ``f``, or ``None``.

    - ``init``: a state formula (no temporal operator);
    - ``invariant``: ``G p`` with ``p`` a state formula;
    - ``transition``: ``G φ`` where ``φ`` applies ``X`` (or ``X[1]``) only to
      state formulas, with no other temporal operator;
    - ``justice``: ``G F p`` with ``p`` a state formula.

    Conjunctions are not split here: use :func:`conjuncts` first.
    """
    if is_state_formula(f):
        return "init"
    if isinstance(f, UnOp) and f.op == "G":
        a = f.arg
        if is_state_formula(a):
            return "invariant"
        if _one_step(a):
            return "transition"
        if isinstance(a, UnOp) and a.op == "F" and is_state_formula(a.arg):
            return "justice"
    return None


def conjuncts(f: Formula) -> list[Formula]:
    """The operands of the top-level ``&`` tree of ``f``, left to right."""
    out: list[Formula] = []
    stack = [f]
    while stack:
        g = stack.pop()
        if isinstance(g, BinOp) and g.op == "&":
            stack.append(g.rhs)
            stack.append(g.lhs)
        else:
            out.append(g)
    return out


# ---------------------------------------------------------- classification


def _kids(f: Formula) -> list[Formula]:
    if isinstance(f, Not | UnOp | Bounded):
        return [f.arg]
    if isinstance(f, BinOp):
        return [f.lhs, f.rhs]
    return []


def _temporal_depth(f: Formula, args: list[int]) -> int:
    if isinstance(f, UnOp | Bounded):
        return 1 + args[0]
    if isinstance(f, BinOp):
        return max(args) + (1 if f.op in ("U", "W", "R", "M") else 0)
    return args[0] if args else 0


def temporal_depth(f: Formula) -> int:
    """Nesting depth of temporal operators (each ``X F G U W R M``, bounded form counts 1)."""
    return fold(f, _kids, _temporal_depth)


def _next_depth(f: Formula, args: list[int]) -> int:
    if isinstance(f, UnOp):
        return args[0] + (1 if f.op in ("X", "X[!]") else 0)
    if isinstance(f, Bounded):
        return args[0] + f.hi
    return max(args) if args else 0


def next_depth(f: Formula) -> int:
    """How far ahead ``f`` looks through next-steps.

    ``X`` counts 1; ``X[n]``, ``F[a..b]`` and ``G[a..b]`` count their upper bound.
    """
    return fold(f, _kids, _next_depth)


@dataclass(frozen=True)
class Classification:
    """What a formula is.

    Attributes:
        safety: syntactic safety (Spot's class).
        guarantee: syntactic guarantee (co-safety).
        gr1: the GR(1) shape, or ``None``.
        temporal_depth: nesting depth of temporal operators.
        next_depth: look-ahead through next-steps (bounded forms count their bound).
        n_atoms: number of distinct atoms.
    """

    safety: bool
    guarantee: bool
    gr1: GR1Kind | None
    temporal_depth: int
    next_depth: int
    n_atoms: int


def classify(f: Formula) -> Classification:
    """Classify ``f``: safety, guarantee, GR(1) shape, depths."""
    return Classification(
        safety=is_syntactic_safety(f),
        guarantee=is_syntactic_guarantee(f),
        gr1=gr1_kind(f),
        temporal_depth=temporal_depth(f),
        next_depth=next_depth(f),
        n_atoms=len(atoms(f)),
    )
