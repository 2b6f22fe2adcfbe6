"""Group tables made of pair constraints: the search shared by the closed-form tables.

Some abstractions solve a group's bounded game in closed form, as a conjunction of
constraints on the joint actions of pairs of agents: a joint action of the group is
safe iff each pair may take its part of it (the particle worlds' pairwise tables,
:class:`~mbds_formal.envs.particle_abstraction.PairwiseTables`; the gridworld's
one-step tables, :class:`~mbds_formal.envs.gridworld_local.GridTables`).
:class:`PairConstraintTables` turns such constraints into the ``explicit tables`` of
:mod:`mbds_formal.shields.local`: whether a joint action is safe, each agent's safe
actions (a search with arc consistency), and the safe joint action nearest a proposal
in the tie-break order of :func:`mbds_formal.shields.kstep.nearest`. A subclass says
only what the pairs' constraints are at a local state and time.

The nearest safe joint action is a minimum-cost assignment of a sparse constraint graph
(a group of 12 agents has about 12 constrained pairs). The tie-break order is made a sum
of per-agent costs (changed, then changed to a non-first action, then the ranks as the
digits of one number), so the answer is the unique minimum of a sum over agents plus a
sum over pairs (a disallowed pair costs infinity): bucket elimination in a min-degree
order solves it exactly, in time exponential only in the width of the order
(:meth:`PairConstraintTables.nearest`). Where the width passes
:data:`MAX_ELIMINATION_WIDTH`, a branch and bound over the same order is used instead.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

from mbds_formal.envs.abstraction import JointAction

__all__ = [
    "MAX_ELIMINATION_WIDTH",
    "PairConstraintTables",
    "Supports",
    "Constraints",
    "Neighbours",
]

MAX_ELIMINATION_WIDTH = 4
"""The most neighbours an agent may have when it is eliminated (the table then joins
``width + 1`` agents: 6^5 entries with 6 actions); wider orders use the branch and bound."""

Supports = tuple[list[int], list[int]]
"""A pair constraint as two lookup tables over action masks (bit ``r``: the ``r``-th action
of :attr:`PairConstraintTables.actions`): for every mask ``d`` of the second agent's
actions, the mask of the first agent's actions allowed with one of them, and the reverse.
Arc consistency is then one lookup per directed pair."""

Neighbours = list[list[tuple[int, list[int]]]]
"""Per agent ``j``, its constrained neighbours ``i``, each with the table giving ``i``'s
actions allowed with some action of a mask of ``j``'s (a half of :data:`Supports`)."""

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
        self._index = {a: r for r, a in enumerate(self.actions)}
        self._low = [(d & -d).bit_length() - 1 for d in range(1 << len(self.actions))]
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
            index, low = self._index, self._low
            fwd, bwd = [0] * n, [0] * n  # per action index: the other agent's mask
            for a, b in ok:
                ra, rb = index[a], index[b]
                fwd[ra] |= 1 << rb
                bwd[rb] |= 1 << ra
            # first[d]: the first agent's actions allowed with some action of mask d, the
            # union over d's bits of bwd (built from d without its lowest bit); second alike
            first, second = [0] * (self._full + 1), [0] * (self._full + 1)
            for d in range(1, self._full + 1):
                r, rest = low[d], d & (d - 1)
                first[d] = first[rest] | bwd[r]
                second[d] = second[rest] | fwd[r]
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

    def _pruned(self, t: int, local: tuple) -> tuple[list[int], Neighbours, bool]:
        cons = self._cons(t, local)
        doms = [self._full] * self.size
        adj: Neighbours = [[] for _ in range(self.size)]
        if cons is None:
            return doms, adj, False
        for (i, n), ok in cons.items():
            first, second = self.supports(ok)
            adj[n].append((i, first))
            adj[i].append((n, second))
        return doms, adj, propagate(doms, adj, list(range(self.size)))

    def _set(self, mask: int) -> frozenset[int]:
        return frozenset(a for a in self.actions if self._bit[a] & mask)

    def candidates(self, t: int, local: tuple) -> tuple[frozenset[int], ...]:
        """Per agent, a superset of :meth:`options` (arc consistency over the pairs: every
        action of a safe joint action survives it); all empty if it proves there is none."""
        doms, _adj, ok = self._pruned(t, local)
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

        Bucket elimination over the pairs' constraints after arc consistency (module
        docstring; :meth:`eliminate`), or the branch and bound (:meth:`branch_and_bound`)
        where the elimination order is wider than :data:`MAX_ELIMINATION_WIDTH`. Not an
        enumeration of the levels: a group of 8 agents driven at each other can need half
        of them changed, 10^4 and more candidates per level. Tested equal to ``nearest``
        and to each other."""
        proposal = tuple(proposal)
        if self.safe(t, local, proposal):
            return proposal
        doms, adj, ok = self._pruned(t, local)
        if not ok:
            return None
        cons = self._cons(t, local) or {}
        out = self.eliminate(cons, doms, proposal, ranks)
        if out is not _TOO_WIDE:
            return out  # type: ignore[return-value]
        return self.branch_and_bound(doms, adj, proposal, ranks)

    def eliminate(
        self,
        cons: Constraints,
        doms: Sequence[int],
        proposal: JointAction,
        ranks: Sequence[dict[int, int]],
    ) -> JointAction | None | object:
        """The nearest joint action from the masks ``doms`` that meets ``cons``, by bucket
        elimination (module docstring); ``None`` if there is none, or the sentinel
        ``_TOO_WIDE`` if the min-degree order is wider than :data:`MAX_ELIMINATION_WIDTH`.

        Agent ``i``'s cost of action ``a`` is ``rank_i(a) * A^(n-1-i)``, plus
        ``(n+1) A^n`` if ``a`` changes the proposal, plus ``A^n`` more if that change
        is to an action of rank other than 0 (``A`` actions, ``n`` agents). The rank
        terms are the digits of one base-``A`` number, below ``A^n``, and there are at
        most ``n`` changes to a non-first action, so comparing sums compares
        :func:`~mbds_formal.shields.kstep.nearest`'s keys, and no two joint actions cost
        the same. Costs are Python integers (exact at every size).

        An agent with one neighbour left sends it a message (per neighbour action, the
        cheapest own action the pair allows with it); one with more joins its pair
        constraints and the joint factors over it into a factor over its neighbours."""
        n, na = self.size, len(self.actions)
        big2 = na**n
        big1 = (n + 1) * big2
        inf = math.inf
        cost: list[list] = []  # per agent and action index: own cost plus messages
        for i in range(n):
            digit = na ** (n - 1 - i)
            row: list = []
            mine, prop = doms[i], proposal[i]
            for r, a in enumerate(self.actions):
                rank = ranks[i].get(a)
                if rank is None or not mine >> r & 1:
                    row.append(inf)
                elif a == prop:
                    row.append(rank * digit)
                else:
                    row.append(rank * digit + big1 + (big2 if rank else 0))
            cost.append(row)
        # with[x][y]: per action index b of y, the mask of x's actions allowed with it; a
        # pair that allows every action left in both masks constrains nothing more
        with_: list[dict[int, list[int]]] = [{} for _ in range(n)]
        for (i, m), ok in cons.items():
            first, second = self.supports(ok)
            di = doms[i]
            d = doms[m]
            while d:
                low = d & -d
                if first[low] & di != di:
                    break
                d ^= low
            else:
                continue  # entailed
            single = [1 << r for r in range(na)]
            fi = [first[b] for b in single]
            fm = [second[b] for b in single]
            if m in with_[i]:  # the same pair twice: the conjunction
                fi = [x & y for x, y in zip(fi, with_[i][m], strict=True)]
                fm = [x & y for x, y in zip(fm, with_[m][i], strict=True)]
            with_[i][m] = fi
            with_[m][i] = fm
        graph = [set(w) for w in with_]
        wide: list[tuple[tuple[int, ...], dict[tuple[int, ...], Any]]] = []
        alive = set(range(n))
        steps: list[tuple[int, list[int], Any]] = []
        total: Any = 0
        while alive:
            x = min(alive, key=lambda v: (len(graph[v]), v))
            alive.discard(x)
            nb = sorted(graph[x])
            cx = cost[x]
            if not nb:
                c = min(cx)
                if c == inf:
                    return None
                total += c
                steps.append((x, nb, cx.index(c)))
                continue
            if len(nb) > MAX_ELIMINATION_WIDTH:
                return _TOO_WIDE
            mine_wide = [f for f in wide if x in f[0]]
            if len(nb) == 1 and not mine_wide:  # a leaf: a message to its neighbour
                y = nb[0]
                allowed = with_[x].pop(y)
                del with_[y][x]
                cheap = sorted((c, r) for r, c in enumerate(cx) if c != inf)
                cy = cost[y]
                best = [0] * na
                for b in range(na):
                    if cy[b] == inf:
                        continue
                    mask = allowed[b]
                    for c, r in cheap:
                        if mask >> r & 1:
                            cy[b] += c
                            best[b] = r
                            break
                    else:
                        cy[b] = inf
                steps.append((x, nb, best))
            else:
                tables = [with_[x].pop(y, None) for y in nb]
                for y in nb:
                    with_[y].pop(x, None)
                wide = [f for f in wide if x not in f[0]]
                ranges = [[r for r in range(na) if cost[y][r] != inf] for y in nb]
                where = [[nb.index(v) if v != x else -1 for v in sc] for sc, _ in mine_wide]
                joined: dict[tuple[int, ...], Any] = {}
                best_of: dict[tuple[int, ...], int] = {}
                for combo in itertools.product(*ranges):
                    mask = self._full
                    for table, r in zip(tables, combo, strict=True):
                        if table is not None:
                            mask &= table[r]
                    c_best, r_best = inf, -1
                    d = mask
                    while d:
                        low = d & -d
                        r = low.bit_length() - 1
                        d ^= low
                        c = cx[r]
                        if c == inf:
                            continue
                        for (_sc, f), pos in zip(mine_wide, where, strict=True):
                            c += f.get(tuple(r if q < 0 else combo[q] for q in pos), inf)
                        if c < c_best:
                            c_best, r_best = c, r
                    if c_best != inf:
                        joined[combo] = c_best
                        best_of[combo] = r_best
                steps.append((x, nb, best_of))
                if len(nb) == 1:
                    cy = cost[nb[0]]
                    for r in range(na):
                        cy[r] = cy[r] + joined[(r,)] if (r,) in joined else inf
                else:
                    wide.append((tuple(nb), joined))
            for v in nb:
                graph[v].discard(x)
                graph[v].update(w for w in nb if w != v)
            graph[x] = set()
        if total == inf:
            return None
        pick = [0] * n
        for x, nb, best in reversed(steps):
            if not nb:
                pick[x] = best
            elif isinstance(best, list):
                pick[x] = best[pick[nb[0]]]
            else:
                pick[x] = best[tuple(pick[v] for v in nb)]
        return tuple(self.actions[r] for r in pick)

    def branch_and_bound(
        self,
        doms: list[int],
        adj: Neighbours,
        proposal: JointAction,
        ranks: Sequence[dict[int, int]],
    ) -> JointAction | None:
        """:meth:`nearest`'s answer from the arc-consistent masks ``doms`` (their
        neighbours ``adj``: :meth:`_pruned`), by branch and bound.

        Agents are assigned in order, each trying its actions by rank, with arc
        consistency at every node; a node is cut when its lower bound (changes made,
        plus one per later agent whose proposed action has left its domain, and the same
        for changes to a non-first action) cannot beat the best found. Values in rank
        order visit complete assignments in the tie-break's own order, so the first one
        found at the best cost is the answer (a greedy first solution only seeds the
        bound)."""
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
            if not propagate(greedy, adj, [i]):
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
                if not propagate(trial, adj, [i]):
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
        doms, adj, ok = self._pruned(t, local)
        out = []
        for i in range(self.size):
            mine = 0
            for a in self.actions if ok else ():
                b = self._bit[a]
                if not b & doms[i]:
                    continue
                trial = list(doms)
                trial[i] = b
                if satisfiable(trial, adj, [i]):
                    mine |= b
            out.append(self._set(mine))
        hit = tuple(out)
        if len(self._options) >= 1 << 14:
            self._options.clear()
        self._options[key] = hit
        return hit


_TOO_WIDE = object()
"""What :meth:`PairConstraintTables.eliminate` returns where its order is too wide."""


def propagate(doms: list[int], adj: Neighbours, changed: list[int]) -> bool:
    """Prune the masks ``doms`` to arc consistency (in place), given that only the agents
    in ``changed`` may have lost actions since ``doms`` was last arc consistent (all of
    them, for fresh domains); ``False`` if a domain empties. The closure is the same in
    any order of revisions, so this is plain arc consistency, revisiting only the
    neighbours of an agent whose domain shrank."""
    queue = list(changed)
    waiting = set(queue)
    while queue:
        j = queue.pop()
        waiting.discard(j)
        dj = doms[j]
        for i, allowed in adj[j]:
            di = doms[i]
            keep = di & allowed[dj]
            if keep != di:
                if not keep:
                    return False
                doms[i] = keep
                if i not in waiting:
                    waiting.add(i)
                    queue.append(i)
    return True


def satisfiable(doms: list[int], adj: Neighbours, changed: list[int]) -> bool:
    """Whether one action per agent from the masks ``doms`` meets every pair constraint
    (backtracking with arc consistency at every choice; ``changed`` as in
    :func:`propagate`)."""
    if not propagate(doms, adj, changed):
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
        if satisfiable(trial, adj, [i]):
            return True
        d ^= low
    return False
