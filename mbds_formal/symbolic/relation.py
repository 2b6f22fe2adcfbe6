"""Conjunctively partitioned transition relations with early quantification.

A relation ``T = T_1 & ... & T_n`` is kept as its parts. The relational product
``\\E q: T & u`` is computed part by part with simultaneous conjunction and
quantification (CUDD's AndAbstract), quantifying each variable right after the
last part that mentions it (Burch, Clarke & Long 1991 early quantification;
the "simultaneous conjunction and abstraction" heuristic of Firman, Maoz &
Ringert 2020). Parts are first clustered up to a node budget, so that small
constraints do not cost one pass each.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from mbds_formal.symbolic.backend import BDDManager, BDDNode, and_exists

__all__ = ["PartitionedRelation", "cluster"]


def cluster(bdd: BDDManager, parts: Sequence[BDDNode], max_nodes: int = 2000) -> list[BDDNode]:
    """Conjoin neighbouring parts while the conjunction stays below ``max_nodes`` nodes.

    Constant ``true`` parts are dropped; a ``false`` part collapses the relation.
    """
    out: list[BDDNode] = []
    cur = None
    for p in parts:
        if p == bdd.true:
            continue
        if p == bdd.false:
            return [bdd.false]
        if cur is None:
            cur = p
            continue
        joined = cur & p
        if len(joined) <= max_nodes:
            cur = joined
        else:
            out.append(cur)
            cur = p
    if cur is not None:
        out.append(cur)
    return out or [bdd.true]


class PartitionedRelation:
    """A conjunction of parts and the quantification schedule for a fixed set of variables.

    Args:
        bdd: the manager.
        parts: the conjuncts.
        qvars: the bits that :meth:`and_exists` quantifies (for a preimage: the
            next-state bits of the mover).
        max_nodes: clustering budget (``0`` keeps the parts as given).
    """

    def __init__(
        self,
        bdd: BDDManager,
        parts: Sequence[BDDNode],
        qvars: Iterable[str],
        *,
        max_nodes: int = 2000,
    ) -> None:
        self.bdd = bdd
        self.qvars = frozenset(qvars)
        parts = list(parts)
        self.parts: list[BDDNode] = cluster(bdd, parts, max_nodes) if max_nodes else parts
        if not self.parts:
            self.parts = [bdd.true]
        supports = [set(bdd.support(p)) & self.qvars for p in self.parts]
        # Order: parts with the fewest quantified bits first (they are cheap to absorb),
        # then for each part the bits it is the last to mention.
        order = sorted(range(len(self.parts)), key=lambda k: len(supports[k]))
        self.parts = [self.parts[k] for k in order]
        supports = [supports[k] for k in order]
        later: set[str] = set()
        sched: list[frozenset[str]] = [frozenset()] * len(self.parts)
        for k in range(len(self.parts) - 1, -1, -1):
            sched[k] = frozenset(supports[k] - later)
            later |= supports[k]
        self.schedule = sched
        self.unmentioned = self.qvars - later
        self._mono: BDDNode | None = None

    @property
    def monolithic(self) -> BDDNode:
        """The conjunction of all parts (computed once, on demand)."""
        if self._mono is None:
            u = self.bdd.true
            for p in self.parts:
                u &= p
            self._mono = u
        return self._mono

    def and_exists(self, u: BDDNode) -> BDDNode:
        """``\\E qvars: (parts) & u`` with early quantification."""
        bdd = self.bdd
        if self.unmentioned:
            supp = bdd.support(u)
            early = self.unmentioned & set(supp)
            if early:
                u = bdd.exist(early, u)
        for p, q in zip(self.parts, self.schedule, strict=True):
            if u == bdd.false:
                return u
            u = and_exists(bdd, u, p, q)
        return u
