"""Group tables made of pair constraints: the search shared by the closed-form tables.

Some abstractions solve a group's bounded game in closed form, as a conjunction of
constraints on the joint actions of pairs of agents: a joint action of the group is
safe iff each pair may take its part of it (the particle worlds' pairwise tables,
:class:`~mbds_formal.envs.particle_abstraction.PairwiseTables`; the gridworld's
one-step tables, :class:`~mbds_formal.envs.gridworld_local.GridTables`).
:class:`PairConstraintTables` turns such constraints into the ``explicit tables`` of
:mod:`mbds_formal.shields.local`: whether a joint action is safe, each agent's safe
actions (a search with arc consistency), and the safe joint action nearest a proposal
(branch and bound in the tie-break order of :func:`mbds_formal.shields.kstep.nearest`).
A subclass says only what the pairs' constraints are at a local state and time.
"""

from __future__ import annotations

from collections.abc import Sequence

from mbds_formal.envs.abstraction import JointAction

__all__ = ["PairConstraintTables", "Supports", "Constraints"]

Supports = tuple[list[int], list[int]]
"""A pair constraint as two lookup tables over action masks (bit ``r``: the ``r``-th action
of :attr:`PairConstraintTables.actions`): for every mask ``d`` of the second agent's
actions, the mask of the first agent's actions allowed with one of them, and the reverse.
Arc consistency is then two lookups per pair."""

Constraints = dict[tuple[int, int], frozenset[tuple[int, int]]]
"""Per pair ``(i, n)`` of group members (``i < n``), the ``(a_i, a_n)`` it allows; a pair
that allows every joint action may be left out."""


class PairConstraintTables:
    """Explicit tables of one group size from pair constraints (module docstring).

    Subclasses set :attr:`k` and implement :meth:`constraints`. Domains are bit masks
    over :attr:`actions` inside the search.

    Args:
        actions: every agent's actions (one list for all).
        size: the group size.
    """

    k: int

    def __init__(self, actions: Sequence[int], size: int) -> None:
        self.actions = tuple(actions)
        self.size = size
        self._bit = {a: 1 << r for r, a in enumerate(self.actions)}
        self._full = (1 << len(self.actions)) - 1
        self._options: dict[tuple, tuple[frozenset[int], ...]] = {}
        self._supports: dict[frozenset, Supports] = {}
        self._last: tuple[tuple, Constraints | None] | None = None

    def constraints(self, t: int, local: tuple) -> Constraints | None:
        """The pairs' constraints at ``local``, time ``t`` (``None``: no joint action is
        safe there, whatever the pairs allow)."""
        raise NotImplementedError

    def _cons(self, t: int, local: tuple) -> Constraints | None:
        if self._last is not None and self._last[0] == (t, local):
            return self._last[1]  # a decision asks many candidates at one state
        cons = self.constraints(t, local)
        self._last = ((t, local), cons)
        return cons

    def supports(self, ok: frozenset[tuple[int, int]]) -> Supports:
        """``ok`` as :data:`Supports` (memoised)."""
        hit = self._supports.get(ok)
        if hit is None:
            n = len(self.actions)
            fwd, bwd = [0] * n, [0] * n  # per action index: the other agent's mask
            for a, b in ok:
                ra, rb = self._bit[a].bit_length() - 1, self._bit[b].bit_length() - 1
                fwd[ra] |= 1 << rb
                bwd[rb] |= 1 << ra
            # first[d]: the first agent's actions allowed with some action of mask d, the
            # union over d's bits of bwd (built from d without its lowest bit); second alike
            first, second = [0] * (self._full + 1), [0] * (self._full + 1)
            for d in range(1, self._full + 1):
                low = d & -d
                r = low.bit_length() - 1
                first[d] = first[d ^ low] | bwd[r]
                second[d] = second[d ^ low] | fwd[r]
            hit = (first, second)
            if len(self._supports) >= 1 << 14:
                self._supports.clear()
            self._supports[ok] = hit
        return hit

    def safe(self, t: int, local: tuple, joint: JointAction) -> bool:
        """Whether every pair of the group may take its part of ``joint``."""
        cons = self._cons(t, local)
        if cons is None:
            return False
        for (i, n), ok in cons.items():
            if (joint[i], joint[n]) not in ok:
                return False
        return True

    def _pruned(self, t: int, local: tuple) -> tuple[list[int], dict, bool]:
        cons = self._cons(t, local)
        doms = [self._full] * self.size
        if cons is None:
            return doms, {}, False
        sup = {e: self.supports(ok) for e, ok in cons.items()}
        return doms, sup, arc_consistent(doms, sup)

    def _set(self, mask: int) -> frozenset[int]:
        return frozenset(a for a in self.actions if self._bit[a] & mask)

    def candidates(self, t: int, local: tuple) -> tuple[frozenset[int], ...]:
        """Per agent, a superset of :meth:`options` (arc consistency over the pairs: every
        action of a safe joint action survives it); all empty if it proves there is none."""
        doms, _sup, ok = self._pruned(t, local)
        if not ok:
            return tuple(frozenset() for _ in doms)
        return tuple(self._set(d) for d in doms)

    def nearest(
        self, t: int, local: tuple, proposal: JointAction, ranks: Sequence[dict[int, int]]
    ) -> JointAction | None:
        """The safe joint action nearest ``proposal`` in the order of
        :func:`mbds_formal.shields.kstep.nearest` (fewest agents changed, then fewest
        changed to an action of rank other than 0, then the smallest ranks in order), or
        ``None`` if none is safe.

        Branch and bound over the pairs' constraints, not an enumeration of the levels
        (a group of 8 agents driven at each other can need half of them changed: 10^4
        and more candidates per level). Agents are assigned in order, each trying its
        actions by rank, with arc consistency at every node; a node is cut when its
        lower bound (changes made, plus one per later agent whose proposed action has
        left its domain, and the same for changes to a non-first action) cannot beat
        the best found. Values in rank order visit complete assignments in the
        tie-break's own order, so the first one found at the best cost is the answer
        (a greedy first solution only seeds the bound). Tested equal to ``nearest``."""
        proposal = tuple(proposal)
        if self.safe(t, local, proposal):
            return proposal
        doms, sup, ok = self._pruned(t, local)
        if not ok:
            return None
        n = self.size
        bit = self._bit
        order = [sorted(ranks[i], key=ranks[i].__getitem__) for i in range(n)]
        first = [o[0] for o in order]
        pbit = [bit[proposal[i]] for i in range(n)]
        fbit = [bit[first[i]] for i in range(n)]

        def cost(joint: Sequence[int]) -> tuple[int, int]:
            ch = [i for i in range(n) if joint[i] != proposal[i]]
            return (len(ch), sum(joint[i] != first[i] for i in ch))

        def bound(ds: list[int], i: int, base: tuple[int, int]) -> tuple[int, int]:
            ch, ns = base
            for m in range(i, n):
                if not pbit[m] & ds[m]:
                    ch += 1
                    ns += not fbit[m] & ds[m]
            return (ch, ns)

        # a first solution: the proposal wherever arc consistency keeps it
        greedy = list(doms)
        seed: list[int] = []
        for i in range(n):
            if pbit[i] & greedy[i]:
                pick = proposal[i]
            else:
                pick = min((a for a in order[i] if bit[a] & greedy[i]), key=ranks[i].__getitem__)
            greedy[i] = bit[pick]
            if not arc_consistent(greedy, sup):
                break
            seed.append(pick)
        best: list = [None, (n + 1, n + 1), False]  # answer, its cost, found in order
        if len(seed) == n:
            best[0], best[1] = tuple(seed), cost(seed)

        def search(ds: list[int], i: int, base: tuple[int, int], chosen: list[int]) -> None:
            if i == n:
                c = base
                if c < best[1] or (c == best[1] and not best[2]):
                    best[0], best[1], best[2] = tuple(chosen), c, True
                return
            for a in order[i]:
                b = bit[a]
                if not b & ds[i]:
                    continue
                step = base
                if a != proposal[i]:
                    step = (base[0] + 1, base[1] + (a != first[i]))
                trial = list(ds)
                trial[i] = b
                if not arc_consistent(trial, sup):
                    continue
                lb = bound(trial, i + 1, step)
                if lb > best[1] or (lb == best[1] and best[2]):
                    continue
                chosen.append(a)
                search(trial, i + 1, step, chosen)
                chosen.pop()

        search(doms, 0, (0, 0), [])
        return best[0]

    def options(self, t: int, local: tuple) -> tuple[frozenset[int], ...]:
        """Per agent, the actions it has in some safe joint action (exact: a search over
        the pairs' constraints, pruned by arc consistency; memoised)."""
        key = (t, local)
        hit = self._options.get(key)
        if hit is not None:
            return hit
        doms, sup, ok = self._pruned(t, local)
        out = []
        for i in range(self.size):
            mine = 0
            for a in self.actions if ok else ():
                b = self._bit[a]
                if not b & doms[i]:
                    continue
                trial = list(doms)
                trial[i] = b
                if satisfiable(trial, sup):
                    mine |= b
            out.append(self._set(mine))
        hit = tuple(out)
        if len(self._options) >= 1 << 14:
            self._options.clear()
        self._options[key] = hit
        return hit


def arc_consistent(doms: list[int], sup: dict[tuple[int, int], Supports]) -> bool:
    """Prune the masks ``doms`` to arc consistency (in place); ``False`` if one empties."""
    changed = True
    while changed:
        changed = False
        for (i, n), (first, second) in sup.items():
            di, dn = doms[i], doms[n]
            keep_i = di & first[dn]
            keep_n = dn & second[keep_i]
            if keep_i != di or keep_n != dn:
                doms[i], doms[n] = keep_i, keep_n
                changed = True
            if not keep_i or not keep_n:
                return False
    return all(doms)


def satisfiable(doms: list[int], sup: dict[tuple[int, int], Supports]) -> bool:
    """Whether one action per agent from the masks ``doms`` meets every pair constraint
    (backtracking with arc consistency at every choice)."""
    if not arc_consistent(doms, sup):
        return False
    free = [i for i, d in enumerate(doms) if d & (d - 1)]
    if not free:
        return True
    i = free[0]
    d = doms[i]
    while d:
        low = d & -d
        trial = list(doms)
        trial[i] = low
        if satisfiable(trial, sup):
            return True
        d ^= low
    return False
