"""Pruning, minimisation and language equivalence of safety automata.

- :func:`prune` merges every *bad* state (one from which every infinite path
  reaches the sink, e.g. the state after ``a`` in ``G a & X G !a``) into one
  explicit sink, drops unreachable states and renumbers (initial first, sink
  last), so the rejected words are exactly the bad prefixes of the language.
- :func:`minimize` is :func:`prune` followed by partition refinement (Moore):
  two states stay together while, for every block, the disjunction of their
  guards into that block is the same BDD. The result is the unique minimal
  complete deterministic monitor of the language (up to numbering).
- :func:`counterexample` / :func:`equivalent` explore the product of two
  automata symbolically (a pair of states and the conjunction of two guards per
  step), so the alphabet is never enumerated.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from mbds_formal.symbolic.backend import BDDManager, BDDNode, new_manager

from .dfa import Edge, SafetyAutomaton, StateId, atom_label, copy_guard

__all__ = ["prune", "minimize", "is_minimal", "equivalent", "counterexample", "bad_states"]


def bad_states(aut: SafetyAutomaton) -> set[StateId]:
    """States from which no infinite path avoids the sink (the sink included)."""
    n = aut.num_states
    sink = aut.sink
    alive = [s != sink for s in range(n)]
    preds: list[list[StateId]] = [[] for _ in range(n)]
    count = [0] * n
    for s, es in enumerate(aut.edges):
        if not alive[s]:
            continue
        for _, d in es:
            if d != sink:
                preds[d].append(s)
                count[s] += 1
    queue = deque(s for s in range(n) if alive[s] and count[s] == 0)
    while queue:
        s = queue.popleft()
        if not alive[s]:
            continue
        alive[s] = False
        for p in preds[s]:
            count[p] -= 1
            if count[p] == 0 and alive[p]:
                queue.append(p)
    return {s for s in range(n) if not alive[s]}


def _rebuild(
    aut: SafetyAutomaton,
    cls: Sequence[int],
    bad_class: int | None,
) -> SafetyAutomaton:
    """Quotient of ``aut`` by the class map ``cls`` (``bad_class`` becomes the sink).

    States are renumbered breadth first from the initial class; the sink, if
    reachable, is numbered last.
    """
    mgr = aut.manager
    rep: dict[int, StateId] = {}
    for s in range(aut.num_states):
        rep.setdefault(cls[s], s)

    def class_edges(c: int) -> list[tuple[int, BDDNode]]:
        if c == bad_class:
            return [(c, aut.care)]
        merged: dict[int, BDDNode] = {}
        order: list[int] = []
        for g, d in sorted(aut.edges[rep[c]], key=lambda e: e[1]):
            cd = cls[d]
            if cd in merged:
                merged[cd] = merged[cd] | g
            else:
                merged[cd] = g
                order.append(cd)
        return [(cd, merged[cd]) for cd in order]

    start = cls[aut.initial]
    number: dict[int, int] = {}
    out_edges: dict[int, list[tuple[int, BDDNode]]] = {}
    queue = deque([start])
    seen = {start}
    order: list[int] = []
    while queue:
        c = queue.popleft()
        order.append(c)
        es = class_edges(c)
        out_edges[c] = es
        for cd, _ in es:
            if cd not in seen:
                seen.add(cd)
                queue.append(cd)
    # sink last
    if bad_class in seen:
        order.remove(bad_class)
        order.append(bad_class)
    for i, c in enumerate(order):
        number[c] = i
    edges: list[list[Edge]] = []
    for c in order:
        ordered = sorted(((g, number[cd]) for cd, g in out_edges[c]), key=lambda e: e[1])
        edges.append(ordered)
    sink = number[bad_class] if bad_class in seen else None
    return SafetyAutomaton(
        mgr,
        aut.atoms,
        aut.var_names,
        num_states=len(order),
        initial=number[start],
        sink=sink,
        edges=edges,
        care=aut.care,
        name=aut.name,
        controllable=aut.controllable,
        check=False,
    )


def prune(aut: SafetyAutomaton) -> SafetyAutomaton:
    """Merge all bad states into one sink, drop unreachable states, renumber."""
    bad = bad_states(aut)
    bad_class = -1
    cls = [bad_class if s in bad else s for s in range(aut.num_states)]
    return _rebuild(aut, cls, bad_class if bad else None)


def minimize(aut: SafetyAutomaton) -> SafetyAutomaton:
    """The minimal complete deterministic monitor of ``aut``'s language.

    Works on any :class:`SafetyAutomaton` (translated, or read from HOA/JSON):
    prunes bad states into the sink first, then refines partitions.
    """
    aut = prune(aut)
    n = aut.num_states
    sink = aut.sink
    block = [1 if s == sink else 0 for s in range(n)]
    num_blocks = len(set(block))
    while True:
        sigs: dict[object, int] = {}
        new_block = [0] * n
        for s in range(n):
            merged: dict[int, BDDNode] = {}
            for g, d in aut.edges[s]:
                b = block[d]
                merged[b] = merged[b] | g if b in merged else g
            sig = (block[s], frozenset((b, int(g)) for b, g in merged.items()))
            new_block[s] = sigs.setdefault(sig, len(sigs))
        block = new_block
        if len(sigs) == num_blocks:
            break
        num_blocks = len(sigs)
    bad_class = block[sink] if sink is not None else None
    return _rebuild(aut, block, bad_class)


def is_minimal(aut: SafetyAutomaton) -> bool:
    """True iff no automaton with fewer states has the same language (and ``aut`` is pruned)."""
    return minimize(aut).num_states == aut.num_states and not (bad_states(aut) - {aut.sink})


# ------------------------------------------------------------- equivalence


def _common(
    a: SafetyAutomaton, b: SafetyAutomaton
) -> tuple[BDDManager, list[list[Edge]], list[list[Edge]], BDDNode, dict[str, str]]:
    """Guards of ``a`` and ``b`` in one manager, atoms matched by label.

    Returns the manager, both edge lists, the intersected care set and the
    variable -> atom label map.
    """
    union = a.var_of | b.var_of
    same = (
        a.manager is b.manager
        and all(b.var_of[x] == v for x, v in a.var_of.items() if x in b.var_of)
        and len(set(union.values())) == len(union)
        and len({atom_label(x) for x in union}) == len(union)
    )
    if same:
        names = {v: atom_label(x) for x, v in (a.var_of | b.var_of).items()}
        return (
            a.manager,
            [list(e) for e in a.edges],
            [list(e) for e in b.edges],
            a.care & b.care,
            names,
        )
    labels: list[str] = []
    for x in (*a.atoms, *b.atoms):
        lab = atom_label(x)
        if lab not in labels:
            labels.append(lab)
    mgr = new_manager()
    var = {lab: f"q{i}" for i, lab in enumerate(labels)}
    mgr.declare(*var.values())
    out = []
    cares = []
    for aut in (a, b):
        rename = {v: var[atom_label(x)] for x, v in aut.var_of.items()}
        memo: dict[object, BDDNode] = {}
        out.append([[(copy_guard(g, mgr, rename, memo), d) for g, d in es] for es in aut.edges])
        cares.append(copy_guard(aut.care, mgr, rename, memo))
    return mgr, out[0], out[1], cares[0] & cares[1], {v: lab for lab, v in var.items()}


def counterexample(a: SafetyAutomaton, b: SafetyAutomaton) -> list[dict[str, bool]] | None:
    """A shortest word rejected by exactly one of ``a``, ``b`` (letters by atom label), or ``None``.

    Atoms are matched by their labels; letters outside either care set are ignored.
    """
    mgr, ea, eb, care, names = _common(a, b)
    start = (a.initial, b.initial)
    parent: dict[tuple[StateId, StateId], tuple[tuple[StateId, StateId], BDDNode] | None] = {
        start: None
    }
    queue = deque([start])

    def word_to(p: tuple[StateId, StateId]) -> list[dict[str, bool]]:
        word: list[dict[str, bool]] = []
        while parent[p] is not None:
            prev, g = parent[p]  # type: ignore[misc]
            pick = mgr.pick(g, care_vars=set(mgr.support(g))) or {}
            word.append({names[v]: val for v, val in pick.items()})
            p = prev
        word.reverse()
        return word

    while queue:
        p = queue.popleft()
        s, t = p
        if (s == a.sink) != (t == b.sink):
            return word_to(p)
        if s == a.sink:
            continue  # both rejected: every extension agrees
        for g1, d1 in ea[s]:
            for g2, d2 in eb[t]:
                g = g1 & g2 & care
                if g == mgr.false:
                    continue
                q = (d1, d2)
                if q not in parent:
                    parent[q] = (p, g)
                    queue.append(q)
    return None


def equivalent(a: SafetyAutomaton, b: SafetyAutomaton) -> bool:
    """True iff ``a`` and ``b`` reject the same finite words (atoms matched by label)."""
    return counterexample(a, b) is None
