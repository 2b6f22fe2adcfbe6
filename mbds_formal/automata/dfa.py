"""The deterministic safety automaton type: a complete deterministic monitor with BDD guards.

(Formerly ``automata/safety.py``, a name that read like the safety-game solvers of
:mod:`mbds_formal.games.safety`; that module is now a deprecated re-export of this one.)

A :class:`SafetyAutomaton` reads one *letter* per step, a valuation of its
atoms (:class:`~mbds_formal.ltl.ast.AP` or :class:`~mbds_formal.ltl.ast.Cmp`).
Each atom is a BDD variable of the automaton's manager (``p0, p1, ...`` by
default; :attr:`SafetyAutomaton.var_of` is the mapping). Every state has a list
of edges ``(guard, dst)`` whose guards are pairwise disjoint and cover the care
set (the consistent letters; ``true`` unless given), so the automaton is
deterministic and complete. At most one state is rejecting: the sink, absorbing,
with a single self-loop. A finite word is *rejected* when its run reaches the
sink; for automata made by :func:`~mbds_formal.automata.translate.translate` the
rejected words are exactly the bad prefixes of the formula.

This module also holds the small BDD helpers the automata stage shares (guard
evaluation without building BDDs, copying guards between managers, irredundant
sum-of-cubes covers for printing). BDDs are reached only through
:mod:`mbds_formal.symbolic.backend`.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any, TypeAlias

from mbds_formal.errors import AutomatonError, MbdsError
from mbds_formal.ltl.ast import Atom, fold
from mbds_formal.ltl.printer import atom_label as _printer_label
from mbds_formal.symbolic.backend import BDDManager, BDDNode

__all__ = [
    "SafetyAutomaton",
    "StateId",
    "Guard",
    "Edge",
    "Valuation",
    "Letter",
    "atom_label",
    "cover",
    "guard_to_expr",
    "copy_guard",
    "substitute_guard",
    "split_node",
]

StateId: TypeAlias = int
Guard: TypeAlias = BDDNode
"""An edge guard: a BDD over the automaton's atom variables."""
Edge: TypeAlias = tuple[Guard, StateId]
Valuation: TypeAlias = Mapping[Atom | str, bool]
"""A letter given by name: keys are atoms, their labels, or their BDD variable names."""
Letter: TypeAlias = Sequence[bool]
"""A letter given positionally: the value of ``atoms[i]`` at index ``i``."""


# ------------------------------------------------------------------ labels


def atom_label(atom: Atom) -> str:
    """The Spot AP name of an atom (``a``, ``pos0 != pos1``), as the LTL printer gives it."""
    return _printer_label(atom)


# ------------------------------------------------------------- BDD helpers


def split_node(u: BDDNode) -> tuple[str, BDDNode, BDDNode]:
    """``(var, low, high)`` of a non-constant node, complement edges resolved."""
    lo, hi = u.low, u.high
    if u.negated:
        lo, hi = ~lo, ~hi
    return u.var, lo, hi


def _eval(mgr: BDDManager, u: BDDNode, value: Mapping[str, bool]) -> bool:
    """Evaluate a BDD under an assignment of its variables (no BDD is built).

    Walks one path from the root; complement bits are tracked as a parity.
    """
    neg = False
    while u.var is not None:
        neg ^= bool(u.negated)
        u = u.high if value[u.var] else u.low
    return bool(u == mgr.true) != neg


def copy_guard(
    u: BDDNode,
    dst: BDDManager,
    rename: Mapping[str, str],
    memo: dict[Any, BDDNode] | None = None,
) -> BDDNode:
    """Copy a BDD into manager ``dst``, renaming variables by ``rename``.

    The source manager is ``u.bdd``; variables missing in ``dst`` must be
    declared by the caller. ``memo`` may be shared between calls on one source.
    """
    return substitute_guard(u, dst, _Renamed(dst, rename), memo)


class _Renamed:
    """``values[v]`` of :func:`substitute_guard` for a renaming: the variable ``rename[v]``."""

    def __init__(self, dst: BDDManager, rename: Mapping[str, str]) -> None:
        self.dst, self.rename = dst, rename

    def __getitem__(self, var: str) -> BDDNode:
        return self.dst.var(self.rename[var])


def substitute_guard(
    u: BDDNode,
    dst: BDDManager,
    values: Mapping[str, BDDNode] | _Renamed,
    memo: dict[Any, BDDNode] | None = None,
) -> BDDNode:
    """The guard ``u`` with every atom variable ``v`` replaced by the BDD ``values[v]`` of
    manager ``dst`` (Shannon expansion on ``u``'s nodes): how a product puts an automaton's
    guards over the variables of the states it reads. ``memo`` may be shared between
    calls on guards of one automaton with the same ``values``. No recursion: a guard
    over many atoms is as deep as its number of variables.
    """
    if memo is None:
        memo = {}
    src = u.bdd

    def children(w: BDDNode) -> list[BDDNode]:
        if w == src.true or w == src.false:
            return []
        _, lo, hi = split_node(w)
        return [hi, lo]

    def combine(w: BDDNode, args: list[BDDNode]) -> BDDNode:
        if w == src.true:
            return dst.true
        if w == src.false:
            return dst.false
        x = values[w.var]
        high, low = args
        return (x & high) | (~x & low)

    return fold(u, children, combine, memo=memo, key=int)


def _top(mgr: BDDManager, *us: BDDNode) -> str | None:
    best: tuple[int, str] | None = None
    for u in us:
        if u.var is not None:
            lv = mgr.level_of_var(u.var)
            if best is None or lv < best[0]:
                best = (lv, u.var)
    return None if best is None else best[1]


def cover(mgr: BDDManager, lower: BDDNode, upper: BDDNode | None = None) -> list[dict[str, bool]]:
    """An irredundant sum of cubes ``C`` with ``lower <= C <= upper``.

    Minato-Morreale ISOP. ``upper`` defaults to ``lower``; a wider ``upper``
    (``guard | ~care``) lets don't-care letters shorten the cover. Each cube is
    a ``{var: polarity}`` dict; ``[]`` is false, ``[{}]`` is true.
    """
    if upper is None:
        upper = lower
    memo: dict[tuple[int, int], tuple[list[dict[str, bool]], BDDNode]] = {}
    Result = tuple[list[dict[str, bool]], BDDNode]
    # The recursion isop(lo, up) = combine(isop(a), isop(b), isop(c)), where c depends on
    # the results of a and b, runs on an explicit stack of frames
    # [lo, up, stage, x, l0, l1, u0, u1, results so far]: a guard over many atoms is as
    # deep as its number of variables.
    stack: list[list] = [[lower, upper, 0, None, None, None, None, None, []]]
    ret: Result | None = None
    while stack:
        fr = stack[-1]
        lo, up, stage = fr[0], fr[1], fr[2]
        if stage == 0:
            if lo == mgr.false:
                ret = ([], mgr.false)
            elif up == mgr.true:
                ret = ([{}], mgr.true)
            else:
                ret = memo.get((int(lo), int(up)))
            if ret is not None:
                stack.pop()
                if stack:
                    stack[-1][8].append(ret)
                continue
            x = _top(mgr, lo, up)
            assert x is not None, (lo, up)
            l0, l1 = mgr.let({x: False}, lo), mgr.let({x: True}, lo)
            u0, u1 = mgr.let({x: False}, up), mgr.let({x: True}, up)
            fr[2:8] = [1, x, l0, l1, u0, u1]
            stack.append([l0 & ~u1, u0, 0, None, None, None, None, None, []])
            continue
        x, l0, l1, u0, u1, done = fr[3], fr[4], fr[5], fr[6], fr[7], fr[8]
        if stage == 1:
            fr[2] = 2
            stack.append([l1 & ~u0, u1, 0, None, None, None, None, None, []])
            continue
        if stage == 2:
            (_, f0), (_, f1) = done
            fr[2] = 3
            stack.append([(l0 & ~f0) | (l1 & ~f1), u0 & u1, 0, None, None, None, None, None, []])
            continue
        (c0, f0), (c1, f1), (c2, f2) = done
        xv = mgr.var(x)
        f = (~xv & f0) | (xv & f1) | f2
        cubes = [{**c, x: False} for c in c0] + [{**c, x: True} for c in c1] + c2
        ret = (cubes, f)
        memo[(int(lo), int(up))] = ret
        stack.pop()
        if stack:
            stack[-1][8].append(ret)
    memo.clear()
    assert ret is not None
    return ret[0]


def guard_to_expr(
    mgr: BDDManager,
    guard: BDDNode,
    names: Mapping[str, str],
    *,
    care: BDDNode | None = None,
    and_: str = "&",
    or_: str = " | ",
    not_: str = "!",
    true: str = "t",
    false: str = "f",
    order: Mapping[str, int] | None = None,
) -> str:
    """Print a guard as a sum of cubes, variables printed through ``names``.

    Args:
        names: BDD variable name -> printed name (``"0"`` for HOA, an atom label for DOT).
        care: letters outside ``care`` are don't-cares.
        order: sort key of variables inside a cube (default: BDD level).
    """
    upper = guard if care is None else (guard | ~care)
    cubes = cover(mgr, guard & (mgr.true if care is None else care), upper)
    if not cubes:
        return false
    if cubes == [{}]:
        return true
    key = order if order is not None else {v: mgr.level_of_var(v) for v in names}
    parts = []
    for cube in cubes:
        lits = [
            ("" if pol else not_) + names[v]
            for v, pol in sorted(cube.items(), key=lambda vp: key[vp[0]])
        ]
        parts.append(and_.join(lits))
    return or_.join(parts)


# ------------------------------------------------------------- automaton


class SafetyAutomaton:
    """A complete deterministic safety automaton (monitor) over atoms.

    Attributes:
        manager: the BDD manager holding the guards.
        atoms: the atoms, in order; ``atoms[i]`` is HOA AP number ``i``.
        var_names: the BDD variable of each atom (``var_names[i]`` for ``atoms[i]``).
        var_of: atom -> BDD variable name.
        num_states: states are ``0 .. num_states-1``.
        initial: the initial state.
        sink: the rejecting sink, or ``None`` when no word is ever rejected.
        edges: ``edges[s]`` is a tuple of ``(guard, dst)``; guards of one state
            are disjoint, non-false, and their union is :attr:`care`.
        care: the consistent letters (a BDD over the atom variables; ``true`` by default).
        name: a free-text name (HOA ``name:``), e.g. the printed formula.
        controllable: indices of atoms listed in HOA ``controllable-AP:``.
    """

    __slots__ = (
        "manager",
        "atoms",
        "var_names",
        "var_of",
        "num_states",
        "initial",
        "sink",
        "edges",
        "care",
        "name",
        "controllable",
        "_lookup",
    )

    def __init__(
        self,
        manager: BDDManager,
        atoms: Sequence[Atom],
        var_names: Sequence[str],
        *,
        num_states: int,
        initial: StateId,
        sink: StateId | None,
        edges: Sequence[Iterable[Edge]],
        care: BDDNode | None = None,
        name: str | None = None,
        controllable: Iterable[int] = (),
        check: bool = True,
    ) -> None:
        self.manager = manager
        self.atoms: tuple[Atom, ...] = tuple(atoms)
        self.var_names: tuple[str, ...] = tuple(var_names)
        assert len(self.atoms) == len(self.var_names), (self.atoms, self.var_names)
        self.var_of: dict[Atom, str] = dict(zip(self.atoms, self.var_names, strict=True))
        self.num_states = num_states
        self.initial = initial
        self.sink = sink
        self.edges: tuple[tuple[Edge, ...], ...] = tuple(tuple(es) for es in edges)
        self.care = manager.true if care is None else care
        self.name = name
        self.controllable: tuple[int, ...] = tuple(sorted(set(controllable)))
        lookup: dict[Any, str] = {}
        for a, v in zip(self.atoms, self.var_names, strict=True):
            lookup[v] = v
            lookup[a] = v
            lookup.setdefault(atom_label(a), v)
        self._lookup = lookup
        if check:
            self.check()

    # ---------------------------------------------------------- structure

    @property
    def num_edges(self) -> int:
        """Number of edges (one per (source, destination) pair), the sink's self-loop excluded."""
        return sum(len(es) for s, es in enumerate(self.edges) if s != self.sink)

    @property
    def states(self) -> range:
        """``range(num_states)``."""
        return range(self.num_states)

    def check(self) -> None:
        """Assert the invariants: deterministic, complete over ``care``, one absorbing sink."""
        mgr = self.manager
        n = self.num_states
        assert n >= 1 and len(self.edges) == n, (n, len(self.edges))
        assert 0 <= self.initial < n, self.initial
        assert self.sink is None or 0 <= self.sink < n, self.sink
        allowed = set(self.var_names)
        for s, es in enumerate(self.edges):
            union = mgr.false
            dsts = set()
            for g, d in es:
                assert 0 <= d < n, (s, d)
                assert g != mgr.false, ("false guard", s, d)
                assert d not in dsts, ("two edges to one destination", s, d)
                dsts.add(d)
                assert (union & g) == mgr.false, ("overlapping guards", s)
                assert mgr.support(g) <= allowed, (mgr.support(g), allowed)
                union = union | g
            assert union == self.care, ("incomplete state", s)
            if s == self.sink:
                assert dsts == {s}, ("sink is not absorbing", s, dsts)

    # ----------------------------------------------------------- running

    def _assignment(self, valuation: Valuation | Letter) -> dict[str, bool]:
        if isinstance(valuation, Mapping):
            out: dict[str, bool] = {}
            for k, val in valuation.items():
                v = self._lookup.get(k)
                if v is None:
                    raise AutomatonError(
                        f"the letter gives a value to {_show_key(k)}, which is not an atom "
                        f"of this automaton (its atoms: {self._atom_list()})",
                        hint="key a letter by the automaton's atoms, their labels, or "
                        "their BDD variables (SafetyAutomaton.var_of)",
                    )
                out[v] = bool(val)
            return out
        if len(valuation) != len(self.var_names):
            raise AutomatonError(
                f"a letter of this automaton has {len(self.var_names)} values, one per atom "
                f"({self._atom_list()}), got {len(valuation)}",
                hint="give one bool per atom, in the order of SafetyAutomaton.atoms",
            )
        return {v: bool(b) for v, b in zip(self.var_names, valuation, strict=True)}

    def _atom_list(self) -> str:
        labels = [atom_label(a) for a in self.atoms[:8]]
        more = f", ... ({len(self.atoms)} in all)" if len(self.atoms) > 8 else ""
        return (", ".join(labels) + more) if labels else "none"

    def _step(self, state: StateId, value: Mapping[str, bool]) -> StateId:
        for g, d in self.edges[state]:
            try:
                if _eval(self.manager, g, value):
                    return d
            except KeyError as e:
                var = e.args[0]
                atom = next((a for a, v in self.var_of.items() if v == var), None)
                shown = var if atom is None else f"{atom_label(atom)} (variable {var})"
                raise AutomatonError(
                    f"the letter gives no value to the atom {shown}, which state {state} tests",
                    hint="give every atom of the automaton a value",
                ) from None
        raise AutomatonError(
            f"the letter is outside the care set of the automaton (state {state} has no edge "
            "for it): it is inconsistent with the domains the automaton was built for",
            hint="give only letters of the care set (SafetyAutomaton.care)",
        )

    def step(self, state: StateId, valuation: Valuation | Letter) -> StateId:
        """The successor of ``state`` on one letter.

        Args:
            valuation: atom (or its label, or its BDD variable) -> bool; or a
                sequence of bools indexed like :attr:`atoms`.

        Raises:
            AutomatonError: a key that names no atom, an atom the guards test has no
                value, a sequence of the wrong length, or a letter outside the care set.
        """
        return self._step(state, self._assignment(valuation))

    successor = step
    """``successor(state, letter)``: the explicit view used by tests (same as :meth:`step`)."""

    def run(
        self, word: Iterable[Valuation | Letter], start: StateId | None = None
    ) -> Iterator[StateId]:
        """The states visited after each letter of ``word``."""
        s = self.initial if start is None else start
        for letter in word:
            s = self.step(s, letter)
            yield s

    def rejects(self, word: Iterable[Valuation | Letter]) -> bool:
        """True iff the run on the finite ``word`` reaches the sink (a bad prefix)."""
        if self.sink is None:
            return False
        s = self.initial
        if s == self.sink:
            return True
        for letter in word:
            s = self.step(s, letter)
            if s == self.sink:
                return True
        return False

    def letters(self) -> Iterator[tuple[bool, ...]]:
        """All ``2**len(atoms)`` letters as bool tuples (for tests over few atoms)."""
        k = len(self.atoms)
        for i in range(2**k):
            yield tuple(bool((i >> j) & 1) for j in range(k))

    def __repr__(self) -> str:
        sink = "none" if self.sink is None else str(self.sink)
        return (
            f"<SafetyAutomaton {self.num_states} states, {self.num_edges} edges, "
            f"initial {self.initial}, sink {sink}, atoms {[atom_label(a) for a in self.atoms]}>"
        )


def _show_key(k: object) -> str:
    if isinstance(k, str):
        return repr(k)
    try:
        return atom_label(k)  # type: ignore[arg-type]
    except MbdsError:
        return repr(k)
