"""Finite-domain variables over BDDs: bit-blasting, primed copies, expression compilation.

A :class:`SymbolicContext` owns one BDD manager. Every declared variable (bool,
``lo..hi``, enum) gets current bits and a primed ("next") copy of each bit; the
two copies are interleaved in the variable order (``x@0 x@0' x@1 x@1' ...``),
the order under which transition relations stay small. On dd.cudd each pair
``b, b'`` is also made a reordering group, so that dynamic reordering (sifting)
moves the pair as one block: the interleaving survives reordering, renaming
stays a swap of neighbours, and sifting has half the blocks to place.

Domain invariants: a domain whose size is not a power of two leaves bit patterns
that encode no value (``0..4`` in 3 bits leaves 5, 6, 7). :meth:`invariant`
gives the constraint that excludes them; games conjoin it into every relation,
so no solver ever produces such a pattern (the trap omega documents for its
``plus_one`` encodings).
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeAlias

from mbds_formal.errors import GameError
from mbds_formal.limits import MAX_DOMAIN
from mbds_formal.ltl.ast import (
    AP,
    Arith,
    BinOp,
    BoolDomain,
    Bounded,
    Cmp,
    Const,
    Domain,
    EnumDomain,
    EnumLit,
    Formula,
    Int,
    IntRange,
    Not,
    Term,
    UnOp,
    Var,
    fold,
)
from mbds_formal.symbolic.backend import BackendName, BDDManager, BDDNode, new_manager

__all__ = ["SymbolicContext", "FDVar", "Value", "Valuation", "StateBDD", "VarOwner"]

Value: TypeAlias = bool | int | str
"""A value of a finite domain: ``bool``, ``int`` or an enum name."""
Valuation: TypeAlias = dict[str, Value]
"""Variable name -> domain value."""
StateBDD: TypeAlias = BDDNode
"""A BDD over current-state bits (a set of states)."""
VarOwner: TypeAlias = Literal["env", "sys"]

_CMP = {
    "=": operator.eq,
    "!=": operator.ne,
    "<": operator.lt,
    "<=": operator.le,
    ">": operator.gt,
    ">=": operator.ge,
}


@dataclass(frozen=True)
class FDVar:
    """A declared finite-domain variable and its bits (least significant first)."""

    name: str
    domain: Domain
    owner: VarOwner
    bits: tuple[str, ...]
    pbits: tuple[str, ...]

    def values(self) -> list[Value]:
        """All values of the domain, in encoding order."""
        d = self.domain
        if isinstance(d, BoolDomain):
            return [False, True]
        if isinstance(d, IntRange):
            return list(range(d.lo, d.hi + 1))
        return list(d.values)

    def encode(self, value: Value) -> int:
        """The code (bit pattern as an int) of ``value``; raises GameError if not in the domain."""
        d = self.domain
        if isinstance(d, BoolDomain):
            if value in (0, 1) and not isinstance(value, str):
                return int(value)
        elif isinstance(d, IntRange):
            if isinstance(value, int) and not isinstance(value, bool) and d.lo <= value <= d.hi:
                return value - d.lo
        elif isinstance(value, str) and value in d.values:
            return d.values.index(value)
        raise GameError(f"value {value!r} is not in the domain of {self.name}")

    def decode(self, code: int) -> Value:
        d = self.domain
        if isinstance(d, BoolDomain):
            return bool(code)
        if isinstance(d, IntRange):
            return d.lo + code
        return d.values[code]


def _nbits(domain: Domain) -> int:
    return max(1, (len(domain) - 1).bit_length())


class SymbolicContext:
    """Finite-domain variables bit-blasted into one BDD manager.

    Args:
        backend: ``"cudd"``, ``"autoref"`` or ``None`` (cudd when available).
        reordering: enable dynamic variable reordering in the manager.
        bdd: use this existing manager instead of creating one.
        group_pairs: make every current/next bit pair a reordering group
            (dd.cudd only). ``None`` (the default) groups when the context
            creates its manager and leaves an existing ``bdd`` as it is.
    """

    def __init__(
        self,
        backend: BackendName | None = None,
        *,
        reordering: bool = False,
        bdd: BDDManager | None = None,
        group_pairs: bool | None = None,
    ) -> None:
        self.bdd: BDDManager = (
            bdd if bdd is not None else new_manager(backend, reordering=reordering)
        )
        if group_pairs is None:
            group_pairs = bdd is None
        self._group = bool(group_pairs) and hasattr(self.bdd, "group")
        self.vars: dict[str, FDVar] = {}
        self._bit_owner: dict[str, str] = {}
        self._inv: dict[tuple[str, bool], BDDNode] = {}
        self._prime_map: dict[str, str] = {}
        self._unprime_map: dict[str, str] = {}
        self._cases: dict[tuple[str, bool], dict[Value, BDDNode]] = {}

    # ------------------------------------------------------------ declaration
    def declare(self, name: str, domain: Domain, owner: VarOwner = "sys") -> FDVar:
        """Declare a variable (bits of current and next copy interleaved, appended last)."""
        if name in self.vars:
            raise GameError(f"variable {name} declared twice")
        if name.endswith("'"):
            raise GameError(f"variable name {name!r} must not end in a prime")
        if isinstance(domain, IntRange) and domain.hi < domain.lo:
            raise GameError(f"empty domain {domain.lo}..{domain.hi} for {name}")
        if isinstance(domain, EnumDomain) and not domain.values:
            raise GameError(f"empty enum domain for {name}")
        if isinstance(domain, IntRange) and MAX_DOMAIN.exceeded(domain.hi - domain.lo + 1):
            raise GameError(
                MAX_DOMAIN.message(
                    f"the domain {domain.lo}..{domain.hi} of {name} "
                    f"({domain.hi - domain.lo + 1} values)"
                ),
                hint=MAX_DOMAIN.hint,
            )
        if isinstance(domain, BoolDomain):
            bits: tuple[str, ...] = (name,)
        else:
            bits = tuple(f"{name}@{k}" for k in range(_nbits(domain)))
        pbits = tuple(b + "'" for b in bits)
        for b in bits + pbits:
            if b in self._bit_owner:
                raise GameError(
                    f"bit name {b} of {name} clashes with variable {self._bit_owner[b]}"
                )
        for b, pb in zip(bits, pbits, strict=True):
            fresh = b not in self.bdd.vars and pb not in self.bdd.vars
            self.bdd.declare(b, pb)
            if self._group and fresh:
                self.bdd.group({b: 2})  # type: ignore[attr-defined]
            self._bit_owner[b] = name
            self._bit_owner[pb] = name
            self._prime_map[b] = pb
            self._unprime_map[pb] = b
        v = FDVar(name, domain, owner, bits, pbits)
        self.vars[name] = v
        return v

    def var_names(self, owner: VarOwner | None = None) -> list[str]:
        """Declared variables (of one owner), in declaration order."""
        return [n for n, v in self.vars.items() if owner is None or v.owner == owner]

    def bits(self, names: Iterable[str] | None = None, *, primed: bool = False) -> list[str]:
        """The bits of ``names`` (all variables when ``None``), current or primed copy."""
        names = self.vars if names is None else names
        out: list[str] = []
        for n in names:
            v = self._get(n)
            out.extend(v.pbits if primed else v.bits)
        return out

    def _get(self, name: str) -> FDVar:
        try:
            return self.vars[name]
        except KeyError:
            raise GameError(f"unknown variable {name!r}") from None

    # ------------------------------------------------------------ constraints
    def invariant(self, names: Iterable[str] | None = None, *, primed: bool = False) -> BDDNode:
        """The domain constraint of ``names``: no unused bit pattern (``true`` for full domains)."""
        names = list(self.vars) if names is None else list(names)
        u = self.bdd.true
        for n in names:
            key = (n, primed)
            if key not in self._inv:
                v = self._get(n)
                size = len(v.domain)
                if size == 1 << len(v.bits):
                    self._inv[key] = self.bdd.true
                else:
                    bits = v.pbits if primed else v.bits
                    self._inv[key] = self._less_than(bits, size)
            u &= self._inv[key]
        return u

    def _less_than(self, bits: tuple[str, ...], bound: int) -> BDDNode:
        """``code(bits) < bound`` as a BDD (bits least significant first)."""
        bdd = self.bdd
        # Walk from the most significant bit: lt = (bit < b) | (bit == b & lt_rest).
        lt = bdd.false
        for k in range(len(bits)):  # from LSB up, building the comparison of the low k bits
            x = bdd.var(bits[k])
            if (bound >> k) & 1:
                lt = ~x | lt
            else:
                lt = ~x & lt
        return lt

    def eq(self, name: str, value: Value, *, primed: bool = False) -> BDDNode:
        """``name = value`` (``name' = value`` when ``primed``)."""
        v = self._get(name)
        code = v.encode(value)
        return self._code(v.pbits if primed else v.bits, code)

    def _code(self, bits: tuple[str, ...], code: int) -> BDDNode:
        u = self.bdd.true
        for k, b in enumerate(bits):
            x = self.bdd.var(b)
            u &= x if (code >> k) & 1 else ~x
        return u

    def cube(self, valuation: Mapping[str, Value], *, primed: bool = False) -> BDDNode:
        """The conjunction of ``name = value`` over ``valuation``."""
        u = self.bdd.true
        for n, val in valuation.items():
            u &= self.eq(n, val, primed=primed)
        return u

    # ------------------------------------------------------------ renaming
    def prime(self, u: BDDNode) -> BDDNode:
        """Rename current bits to next bits (``u`` must not mention next bits)."""
        supp = self.bdd.support(u)
        ren = {b: self._prime_map[b] for b in supp if b in self._prime_map}
        return self.bdd.let(ren, u) if ren else u

    def unprime(self, u: BDDNode) -> BDDNode:
        """Rename next bits to current bits (``u`` must not mention current bits)."""
        supp = self.bdd.support(u)
        ren = {b: self._unprime_map[b] for b in supp if b in self._unprime_map}
        return self.bdd.let(ren, u) if ren else u

    def exist(self, names: Iterable[str], u: BDDNode, *, primed: bool = False) -> BDDNode:
        """Existentially quantify the variables ``names`` (their current or next bits)."""
        bits = self.bits(names, primed=primed)
        return self.bdd.exist(bits, u) if bits else u

    def forall(self, names: Iterable[str], u: BDDNode, *, primed: bool = False) -> BDDNode:
        """Universally quantify the variables ``names`` (their current or next bits)."""
        bits = self.bits(names, primed=primed)
        return self.bdd.forall(bits, u) if bits else u

    # ------------------------------------------------------------ enumeration
    def decode(
        self, assignment: Mapping[str, bool], names: Iterable[str], *, primed: bool = False
    ) -> Valuation:
        """Turn a bit assignment into domain values of ``names`` (missing bits read as 0)."""
        out: Valuation = {}
        for n in names:
            v = self._get(n)
            bits = v.pbits if primed else v.bits
            code = sum(1 << k for k, b in enumerate(bits) if assignment.get(b, False))
            if code >= len(v.domain):
                raise GameError(f"bit pattern {code} of {n} encodes no value of its domain")
            out[n] = v.decode(code)
        return out

    def valuations(
        self, u: BDDNode, names: Iterable[str] | None = None, *, primed: bool = False
    ) -> Iterator[Valuation]:
        """Every valuation of ``names`` for which ``u`` holds for some value of the other bits.

        Only valuations inside the domains are produced (the invariant is conjoined).
        """
        names = list(self.vars) if names is None else list(names)
        care = self.bits(names, primed=primed)
        care_set = set(care)
        u = u & self.invariant(names, primed=primed)
        other = [b for b in self.bdd.support(u) if b not in care_set]
        if other:
            u = self.bdd.exist(other, u)
        if u == self.bdd.false:
            return
        for a in self.bdd.pick_iter(u, care_vars=care_set):
            yield self.decode(a, names, primed=primed)

    def count(self, u: BDDNode, names: Iterable[str] | None = None, *, primed: bool = False) -> int:
        """How many valuations of ``names`` satisfy ``u`` (projected, inside the domains)."""
        names = list(self.vars) if names is None else list(names)
        care = self.bits(names, primed=primed)
        u = u & self.invariant(names, primed=primed)
        other = [b for b in self.bdd.support(u) if b not in set(care)]
        if other:
            u = self.bdd.exist(other, u)
        if not care:
            return 0 if u == self.bdd.false else 1
        return int(self.bdd.count(u, nvars=len(care)))

    # ------------------------------------------------------------ compilation
    def compile(
        self,
        f: Formula | Term,
        *,
        primed: bool = False,
        atom: Callable[[Formula, bool], BDDNode] | None = None,
    ) -> BDDNode:
        """Compile a propositional formula over atoms to a BDD.

        Supported: ``true/false``, atomic propositions naming boolean variables,
        comparisons ``Cmp`` over terms with ``+ -``, ``! & | -> <-> xor``, and
        ``X`` (or ``X[1]``) applied to such a formula (or a name ending in ``'``)
        for the next-state copy. The formula is walked without recursion, so a line
        of a game file may be as long as it likes. ``atom(a, primed)``, if given,
        compiles every atom (``AP``, ``Cmp``) instead: a local abstraction maps a
        spec's global variables onto its own that way.

        Raises:
            GameError: unknown variable, type mismatch, nested ``X``, or a
                temporal operator other than one ``X``.
        """
        if atom is None:
            return fold((f, primed), self._compile_children, self._compile_combine)
        hook = atom

        def combine(item: tuple[Any, bool], args: list[BDDNode]) -> BDDNode:
            g, pr = item
            if isinstance(g, AP | Cmp):
                return hook(g, pr)
            return self._compile_combine(item, args)

        return fold((f, primed), self._compile_children, combine)

    @staticmethod
    def _compile_children(item: tuple[Any, bool]) -> list[tuple[Any, bool]]:
        f, primed = item
        if isinstance(f, Not):
            return [(f.arg, primed)]
        if isinstance(f, BinOp):
            return [(f.lhs, primed), (f.rhs, primed)]
        if (
            isinstance(f, UnOp)
            and f.op == "X"
            or (isinstance(f, Bounded) and f.op == "X" and f.lo == f.hi == 1)
        ):
            if primed:
                raise GameError("nested X: only one step of look-ahead is allowed", **_where(f))
            return [(f.arg, True)]
        if isinstance(f, Bounded) and f.op == "X" and f.lo == f.hi == 0:
            return [(f.arg, primed)]
        if isinstance(f, Const | AP | Var | Cmp):
            return []
        raise GameError(
            f"{type(f).__name__} is not allowed in a state or transition formula", **_where(f)
        )

    def _compile_combine(self, item: tuple[Any, bool], args: list[BDDNode]) -> BDDNode:
        f, primed = item
        bdd = self.bdd
        if isinstance(f, Const):
            return bdd.true if f.value else bdd.false
        if isinstance(f, AP | Var):  # a Var here is a boolean variable used as a formula
            name, pr = self._split_prime(f.name, primed, f)
            v = self._get(name)
            if not isinstance(v.domain, BoolDomain):
                raise GameError(f"{name} is not boolean; compare it with a value", **_where(f))
            return bdd.var(v.pbits[0] if pr else v.bits[0])
        if isinstance(f, Cmp):
            return self._compile_cmp(f, primed)
        if isinstance(f, Not):
            return ~args[0]
        if isinstance(f, BinOp):
            a, b = args
            if f.op == "&":
                return a & b
            if f.op == "|":
                return a | b
            if f.op == "->":
                return ~a | b
            if f.op == "<->":
                return bdd.apply("<->", a, b)
            if f.op == "xor":
                return bdd.apply("xor", a, b)
            raise GameError(
                f"temporal operator {f.op} in a state or transition formula", **_where(f)
            )
        return args[0]  # X: the argument compiled over the primed bits

    def _split_prime(self, name: str, primed: bool, node: object) -> tuple[str, bool]:
        if name.endswith("'"):
            if primed:
                raise GameError(f"{name} under X: only one step of look-ahead", **_where(node))
            return name[:-1], True
        return name, primed

    def term_cases(self, t: Term, *, primed: bool = False) -> dict[Value, BDDNode]:
        """A term as a map value -> BDD of the condition under which the term has that value."""
        return fold((t, primed), self._term_children, self._term_combine)

    @staticmethod
    def _term_children(item: tuple[Any, bool]) -> list[tuple[Any, bool]]:
        t, primed = item
        if isinstance(t, Arith):
            return [(t.lhs, primed), (t.rhs, primed)]
        if isinstance(t, UnOp) and t.op == "X":
            if primed:
                raise GameError("nested X", **_where(t))
            return [(t.arg, True)]
        return []

    def _term_combine(
        self, item: tuple[Any, bool], args: list[dict[Value, BDDNode]]
    ) -> dict[Value, BDDNode]:
        t, primed = item
        bdd = self.bdd
        if isinstance(t, Int):
            return {t.value: bdd.true}
        if isinstance(t, EnumLit):
            if t.name in self.vars and isinstance(self.vars[t.name].domain, BoolDomain):
                return self._term_combine((Var(t.name, t.pos), primed), [])
            return {t.name: bdd.true}
        if isinstance(t, Var):
            name, pr = self._split_prime(t.name, primed, t)
            if name not in self.vars:
                # an identifier that is no variable may be an enum value
                return {name: bdd.true}
            hit = self._cases.get((name, pr))
            if hit is None:  # built once per variable and copy: the big domains cost
                v = self.vars[name]
                bits = v.pbits if pr else v.bits
                hit = {}
                for code, val in enumerate(v.values()):
                    hit[int(val) if isinstance(val, bool) else val] = self._code(bits, code)
                self._cases[(name, pr)] = hit
            return hit
        if isinstance(t, Arith):
            a, b = args
            res: dict[Value, BDDNode] = {}
            for x, ux in a.items():
                for y, uy in b.items():
                    if isinstance(x, str) or isinstance(y, str):
                        raise GameError(f"arithmetic on an enum value in {t.op}", **_where(t))
                    z = x + y if t.op == "+" else x - y
                    res[z] = res.get(z, bdd.false) | (ux & uy)
            return res
        if isinstance(t, UnOp) and t.op == "X":
            return args[0]
        raise GameError(f"{type(t).__name__} is not a term", **_where(t))

    def _compile_cmp(self, f: Cmp, primed: bool) -> BDDNode:
        bdd = self.bdd
        op = _CMP[f.op]
        a = self.term_cases(f.lhs, primed=primed)
        b = self.term_cases(f.rhs, primed=primed)
        kinds = {isinstance(x, str) for x in a} | {isinstance(y, str) for y in b}
        if len(kinds) > 1:
            raise GameError("comparison of an enum value with a number", **_where(f))
        if True in kinds and f.op not in ("=", "!="):
            raise GameError(f"enum values are not ordered; {f.op} is not allowed", **_where(f))
        if f.op in ("=", "!=") and len(b) == 1 and isinstance(f.lhs, Var):
            # var = c, var != c: one code, not one disjunct per value of a big domain
            ((y, uy),) = b.items()
            if uy == bdd.true:
                name, pr = self._split_prime(f.lhs.name, primed, f.lhs)
                if name in self.vars:
                    hit = a[y] if y in a else bdd.false
                    return hit if f.op == "=" else self.invariant([name], primed=pr) & ~hit
        if f.op in ("=", "!=") and isinstance(f.lhs, Var) and isinstance(f.rhs, Var):
            # x = y over one domain: equal bits (linear), not one disjunct per value pair
            nx, px = self._split_prime(f.lhs.name, primed, f.lhs)
            ny, py = self._split_prime(f.rhs.name, primed, f.rhs)
            vx, vy = self.vars.get(nx), self.vars.get(ny)
            if vx is not None and vy is not None and vx.domain == vy.domain:
                same = bdd.true
                for bx, by in zip(
                    vx.pbits if px else vx.bits, vy.pbits if py else vy.bits, strict=True
                ):
                    same &= bdd.apply("<->", bdd.var(bx), bdd.var(by))
                both = self.invariant([nx], primed=px) & self.invariant([ny], primed=py)
                return both & (same if f.op == "=" else ~same)
        u = bdd.false
        for x, ux in a.items():
            for y, uy in b.items():
                if op(x, y):
                    u |= ux & uy
        return u


def _where(node: object) -> dict[str, Any]:
    pos = getattr(node, "pos", None)
    if pos is None:
        return {}
    return {"file": pos.file, "line": pos.line, "column": pos.col}
