"""Dynamic shielding (paper, Algorithm 1) and the local group shields it is built from.

Every step, :class:`DynamicShielding`

1. *clusters* the agents: the connected components of the graph "BFS distance
   on the free cells <= radius" (default ``radius = 2k``: agents whose k-step
   reachable sets can touch);
2. *reconstructs* shields: a group equal to a group of the previous step whose
   shield has not expired (fewer than ``k`` steps old) and still covers the
   group's state keeps that shield; every other group gets a new k-step shield
   anchored at its current state — a *merge* when its agents come from several
   previous groups, a *split* when it is a strict part of one previous group, a
   *recompute* otherwise (expiry, escape, or a first shield);
3. *shields*: each group's shield replaces its unsafe proposals (nearest safe
   joint action, see :func:`mbds_formal.shields.kstep.nearest`).

Safety for the step until the next clustering: two agents of different groups
are more than ``radius >= 2`` apart (BFS distance over free cells, which is at
least the number of moves between them), i.e. at least 3 moves. One step moves
each by at most one cell, so afterwards they are at least 1 apart (not in one
cell), and a swap needs them adjacent now. Within a group the k-step shield
keeps the group safe. Hence every executed joint action is safe; ``radius`` < 2
is refused.

Group shields come from :mod:`mbds_formal.shields.local`.
"""

from __future__ import annotations

from collections.abc import Sequence

from mbds_formal.envs.abstraction import Group, JointAction, State
from mbds_formal.envs.gridworld import GridworldAbstraction
from mbds_formal.errors import ShieldError
from mbds_formal.shields.local import (
    GroupShield,
    GroupShieldFactory,
    LocalGridAbstraction,
    agent_cells,
    reachable_cells,
)
from mbds_formal.symbolic.backend import BackendName

__all__ = [
    "DynamicShielding",
    "LocalGridAbstraction",
    "GroupShield",
    "GroupShieldFactory",
    "reachable_cells",
    "cluster_agents",
]

# ---------------------------------------------------------------- clustering


def cluster_agents(
    base: GridworldAbstraction,
    cells: Sequence[int],
    radius: int,
    balls: dict[int, dict[int, int]] | None = None,
) -> list[Group]:
    """Algorithm 1, clustering phase: connected components of "BFS distance <= radius".

    Args:
        base: the gridworld (distance is the number of moves over free cells).
        cells: every agent's cell index.
        radius: the clustering distance.
        balls: an optional cache ``cell -> {cell within radius: distance}``.

    Returns:
        The groups (sorted tuples), ordered by their smallest agent.
    """
    parent = list(range(len(cells)))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    def ball(c: int) -> dict[int, int]:
        hit = None if balls is None else balls.get(c)
        if hit is None:
            hit = reachable_cells(base, c, radius)
            if balls is not None:
                balls[c] = hit
        return hit

    # Candidate pairs from a spatial hash: the BFS distance is at least the Manhattan
    # distance, so two agents within `radius` moves lie in the same or adjacent blocks of
    # side `radius`. Only candidates are checked against a BFS ball (linear in N while the
    # agents are sparse; an agent with no candidate needs no BFS at all).
    side = max(radius, 1)
    cols = base.grid.cols
    blocks: dict[tuple[int, int], list[int]] = {}
    where = []
    for i, c in enumerate(cells):
        b = ((c // cols) // side, (c % cols) // side)
        where.append(b)
        blocks.setdefault(b, []).append(i)
    for i, c in enumerate(cells):
        br, bc = where[i]
        near: dict[int, int] | None = None
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                for j in blocks.get((br + dr, bc + dc), ()):
                    if j <= i:
                        continue
                    ri, rj = find(i), find(j)
                    if ri == rj:
                        continue
                    if near is None:
                        near = ball(c)
                    if cells[j] in near:
                        parent[max(ri, rj)] = min(ri, rj)
    comps: dict[int, list[int]] = {}
    for i in range(len(cells)):
        comps.setdefault(find(i), []).append(i)
    return sorted(tuple(g) for g in comps.values())


# ---------------------------------------------------------------- the scheme


class DynamicShielding:
    """Dynamic shielding (Algorithm 1): cluster, merge/split/recompute, shield.

    Args:
        abstraction: a gridworld (states are over all agents).
        k: look-ahead horizon and shield duration (>= 1).
        radius: clustering distance (BFS moves over free cells); default ``2k``; >= 2.
        terminal: the shields' terminal condition (see :mod:`mbds_formal.shields.kstep`).
        cache: reuse synthesized shields by relative configuration (module docstring).
        backend: BDD backend.

    Attributes:
        shields: ``group -> (GroupShield, t)``: the current shield set, ``t`` steps old.
        merges, splits, recomputes: shields built for a merged group, a split group,
            or a group that is new, expired or escaped its shield.
        interventions: agent actions replaced so far.

    Raises:
        ShieldError: not a gridworld, ``k < 1`` or ``radius < 2``.
    """

    def __init__(
        self,
        abstraction: GridworldAbstraction,
        k: int,
        *,
        radius: int | None = None,
        terminal: bool = False,
        cache: bool = True,
        backend: BackendName | None = None,
    ) -> None:
        if not isinstance(abstraction, GridworldAbstraction):
            raise ShieldError("dynamic shielding needs a GridworldAbstraction")
        if k < 1:
            raise ShieldError(f"the look-ahead k must be >= 1, not {k}")
        radius = 2 * k if radius is None else radius
        if radius < 2:
            raise ShieldError(
                f"clustering radius {radius} < 2: agents of different groups could meet in one step"
            )
        self.abstraction = abstraction
        self.k = k
        self.radius = radius
        self.terminal = terminal
        self.factory = GroupShieldFactory(
            abstraction, k, terminal=terminal, cache=cache, backend=backend
        )
        self.shields: dict[Group, tuple[GroupShield, int]] = {}
        self._balls: dict[int, dict[int, int]] = {}
        self.merges = self.splits = self.recomputes = self.interventions = 0

    # ------------------------------------------------------------ observation
    @property
    def cache_hits(self) -> int:
        """Shields served from the cache instead of being synthesized."""
        return self.factory.cache_hits

    @property
    def synthesized(self) -> int:
        """Shields actually synthesized."""
        return self.factory.synthesized

    def shield_set(self) -> list[tuple[Group, int]]:
        """The current groups and each shield's remaining duration (steps)."""
        return [(g, self.k - t) for g, (_gs, t) in sorted(self.shields.items())]

    def counters(self) -> dict[str, int]:
        """Merges, splits, recomputes, cache hits, syntheses and interventions so far."""
        return {
            "merges": self.merges,
            "splits": self.splits,
            "recomputes": self.recomputes,
            "cache_hits": self.cache_hits,
            "synthesized": self.synthesized,
            "interventions": self.interventions,
        }

    # ------------------------------------------------------------ Algorithm 1
    def _cells(self, state: State) -> list[int]:
        return agent_cells(self.abstraction, state)

    def clusters(self, state: State) -> list[Group]:
        """The groups of ``state`` (clustering phase)."""
        return cluster_agents(self.abstraction, self._cells(state), self.radius, self._balls)

    def _reconstruct(self, cells: list[int]) -> None:
        base = self.abstraction
        groups = cluster_agents(base, cells, self.radius, self._balls)
        old = self.shields
        owner = {a: g for g in old for a in g}
        new: dict[Group, tuple[GroupShield, int]] = {}
        for g in groups:
            mine = [cells[i] for i in g]
            hit = old.get(g)
            if hit is not None:
                gs, t = hit
                if t < self.k and gs.covers(base, t, mine):
                    new[g] = hit  # same group, not expired, still covered: reuse
                    continue
                self.recomputes += 1  # expired or escaped
            else:
                sources = {owner[a] for a in g if a in owner}
                if len(sources) > 1:
                    self.merges += 1
                elif sources and len(next(iter(sources))) > len(g):
                    self.splits += 1
                else:
                    self.recomputes += 1
            new[g] = (self.factory.build(g, mine), 0)
        self.shields = new

    def reset(self, state: State) -> None:
        """Start an episode in ``state``: one shield per initial group."""
        self.shields = {}
        cells = self._cells(tuple(state))
        if not self.abstraction.is_safe(tuple(state)):
            raise ShieldError(f"initial state {tuple(state)} is not safe")
        self._reconstruct(cells)

    def step(self, state: State, proposed: JointAction) -> tuple[JointAction, tuple[bool, ...]]:
        """The executed joint action and the per-agent "replaced" flags (Algorithm 1).

        Raises:
            ShieldError: malformed input, or a group has no safe joint action.
        """
        cells = self._cells(tuple(state))
        proposed = tuple(proposed)
        if len(proposed) != len(cells):
            raise ShieldError(f"a joint action of {len(proposed)} actions for {len(cells)} agents")
        self._reconstruct(cells)
        out = list(proposed)
        base = self.abstraction
        for g, (gs, t) in self.shields.items():
            prop = tuple(proposed[i] for i in g)
            for i, a in zip(g, gs.decide(base, t, [cells[i] for i in g], prop), strict=True):
                out[i] = a
        self.shields = {g: (gs, t + 1) for g, (gs, t) in self.shields.items()}
        flags = tuple(p != a for p, a in zip(proposed, out, strict=True))
        self.interventions += sum(flags)
        return tuple(out), flags

    def safe_actions(self, state: State) -> tuple[frozenset[int], ...]:
        """Per agent, the actions it has in some joint action :meth:`step` would execute
        unchanged in ``state`` now (see :class:`~mbds_formal.shields.check.MaskingShielding`).

        Groups are shielded independently and a group's proposal passes iff it is one of
        its shield's safe joint actions, so agent ``i``'s set is the projection of its
        group's safe joint actions. Does not advance the clock; it reconstructs the
        shields as :meth:`step` would (idempotent: the next ``step`` keeps them).

        Raises:
            ShieldError: malformed input, or a group has no safe joint action.
        """
        cells = self._cells(tuple(state))
        self._reconstruct(cells)
        out: list[frozenset[int]] = [frozenset()] * len(cells)
        base = self.abstraction
        for g, (gs, t) in self.shields.items():
            mine = [cells[i] for i in g]
            sets = gs.safe_actions(base, t, mine)
            if not all(sets):
                raise ShieldError(f"no safe joint action for group {g} at step {t}")
            for i, a in zip(g, sets, strict=True):
                out[i] = a
        return tuple(out)

    # the closed-loop checker branches on the manager's state through these
    def snapshot(self) -> tuple:
        """The current shield set (hashable)."""
        return tuple(sorted(self.shields.items()))

    def restore(self, snap: tuple) -> None:
        """Go back to a :meth:`snapshot`."""
        self.shields = dict(snap)
