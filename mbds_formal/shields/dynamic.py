"""Dynamic shielding (paper, Algorithm 1): per-group shields that merge, split and recompute.

Every step, :class:`DynamicShielding`

1. *reads* the new state into the explicit automata of the spec's obligations
   that have memory or span several agents (their automaton states are the
   scheme's, not a shield's: they survive every merge, split and recompute);
2. *clusters* the agents: the abstraction's groups at distance ``radius``
   (default ``2k``: agents whose k-step reachable sets can touch), then merges
   the groups of every obligation over several groups that is *active* — one
   that some joint moves of its agents could violate within ``k`` steps
   (:meth:`DynamicShielding.active`, an explicit over-approximation: each agent's
   ``k``-step reachable set, and every automaton state within ``k`` edges);
3. *reconstructs* shields: a group equal to a group of the previous step whose
   shield is younger than ``duration`` (default ``k``) and still covers the
   group's product state keeps that shield; every other group gets a new k-step
   shield anchored at its current state and automaton states — a *merge* when
   its agents come from several previous groups, a *split* when it is a strict
   part of one previous group, a *recompute* otherwise (expiry, escape, or a
   first shield);
4. *shields*: each group's shield replaces its unsafe proposals (nearest safe
   joint action, see :func:`mbds_formal.shields.kstep.nearest`).

A group that carries no obligation may get a shield that needs no synthesis
(:meth:`~mbds_formal.shields.local.GroupShieldFactory.build_free`: a lone agent on an
abstraction whose built-in predicate is pairwise, or the view's explicit tables) with
the same safe joint actions; those are kept in :attr:`DynamicShielding.free`, the
synthesized ones in :attr:`DynamicShielding.shields`.

A group shield carries exactly the obligations whose agents all lie in the group
(:meth:`~mbds_formal.shields.obligations.CompiledSpec.carried`), plus the
abstraction's own predicate. Why no obligation is lost: an obligation whose
agents lie in one group is kept by that group's k-step shield; one whose agents
lie in several groups is inactive (else step 2 would have merged them), so no
joint action can violate it within ``k >= 1`` steps, this step included. Two
agents of different groups are farther apart than ``radius >=
min_cluster_radius`` (2 on the gridworld), so the built-in predicate cannot be
violated between them in one step. Hence every executed joint action is safe
for the step, and an obligation that becomes active is merged with a full
``k``-step look-ahead left (it was not violable within ``k`` steps a step before).

Group shields come from :mod:`mbds_formal.shields.local`; the abstraction supplies
the distance and the local views (:class:`~mbds_formal.envs.abstraction.LocalizableAbstraction`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any, ClassVar

from mbds_formal.envs.abstraction import Group, JointAction, LocalizableAbstraction, State
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.spec import Spec
from mbds_formal.shields.interface import EVERY, Capabilities
from mbds_formal.shields.kstep import check_duration
from mbds_formal.shields.local import (
    AnyGroupShield,
    GroupShield,
    GroupShieldFactory,
    LightShield,
    NoSafeJointAction,
)
from mbds_formal.shields.obligations import (
    CompiledSpec,
    Memory,
    Obligation,
    ObligationTracker,
    compile_spec,
)
from mbds_formal.symbolic.backend import BackendName

__all__ = ["DynamicShielding", "GroupSchemeSnapshots", "ObligationWatch", "cluster_agents"]


class ObligationWatch:
    """The automaton states of a spec's tracked obligations, and which of them are active.

    Tracked: every obligation with memory (the group shields are anchored at their
    automaton states) and every obligation over two or more agents that the built-in
    predicate does not imply (those can force merges). Shared by the schemes that
    shield groups (dynamic and factored).

    Args:
        spec: the compiled spec.
        abstraction: the abstraction (its explicit view only).
        k: the look-ahead.
    """

    def __init__(self, spec: CompiledSpec, abstraction: LocalizableAbstraction, k: int) -> None:
        tracked = {o.index: o for o in spec.monitors()}
        for o in spec.coupling():
            tracked.setdefault(o.index, o)
        self.obligations = [tracked[i] for i in sorted(tracked)]
        self.coupling = [o for o in self.obligations if len(o.agents) > 1]
        self.tracker = ObligationTracker(self.obligations, abstraction)
        self.abstraction = abstraction
        self.k = k
        self.pending = False  # a step was taken: the next state given is read first
        self._reach: dict[tuple[int, object], frozenset] = {}
        self._aut_reach: dict[tuple[int, int], frozenset[int]] = {}
        self._active: dict[tuple, bool] = {}
        self._where = {o.index: n for n, o in enumerate(self.obligations)}

    def reset(self, state: State) -> None:
        self.tracker.reset(state)
        self.pending = False

    def read(self, state: State) -> None:
        """Read ``state`` if a step was taken since the last state read."""
        if self.pending:
            if self.obligations:
                self.tracker.advance(state)
            self.pending = False

    def memory(self) -> dict[int, int]:
        """Obligation index -> its automaton state now."""
        if not self.obligations:
            return {}
        return {o.index: q for o, q in zip(self.obligations, self.tracker.memory, strict=True)}

    def memory_of(self, gs: AnyGroupShield) -> Memory:
        """The automaton states of a group shield's monitors, in its order."""
        if not gs.monitors:
            return ()
        mem = self.tracker.memory
        return tuple(mem[self._where[i]] for i in gs.monitors)

    def violations(self) -> list[Obligation]:
        return [
            o for o, q in zip(self.obligations, self.tracker.memory, strict=True) if o.violated(q)
        ]

    # ------------------------------------------------------------ activity
    def _reach_within(self, agent: int, local: object) -> frozenset:
        """The agent's local states reachable within ``k`` steps (explicit successors)."""
        key = (agent, local)
        hit = self._reach.get(key)
        if hit is None:
            ab = self.abstraction
            seen = {local}
            frontier: list = [local]
            for _ in range(self.k):
                nxt = []
                for x in frontier:
                    for a in ab.actions(agent):
                        for s in ab.successors((x,), (a,), (agent,)):
                            if s[0] not in seen:
                                seen.add(s[0])
                                nxt.append(s[0])
                frontier = nxt
            hit = self._reach[key] = frozenset(seen)
        return hit

    def _automaton_within(self, o: Obligation, q: int) -> frozenset[int]:
        """Automaton states reachable from ``q`` within ``k - 1`` edges (any letters)."""
        key = (o.index, q)
        hit = self._aut_reach.get(key)
        if hit is None:
            seen = {q}
            frontier = [q]
            for _ in range(self.k - 1):
                frontier = [d for s in frontier for _g, d in o.automaton.edges[s] if d not in seen]
                seen.update(frontier)
            hit = self._aut_reach[key] = frozenset(seen)
        return hit

    def active(self, o: Obligation, state: State, q: int) -> bool:
        """Whether joint moves of ``o``'s agents could violate ``o`` within ``k`` steps.

        Over-approximated (sound for merging): some combination of states the agents can
        each reach within ``k`` steps sends some automaton state reachable from ``q``
        within ``k - 1`` edges to the sink. Obligations over more than three agents are
        always active (the combinations would be too many to enumerate).
        """
        if o.violated(q):
            return True
        if o.sink is None:
            return False
        sub = tuple(state[i] for i in o.agents)
        key = (o.index, sub, q)
        hit = self._active.get(key)
        if hit is not None:
            return hit
        if len(o.agents) > 3:
            hit = True
        else:
            ab = self.abstraction
            sets = [
                sorted(self._reach_within(i, x), key=repr)
                for i, x in zip(o.agents, sub, strict=True)
            ]
            qs = self._automaton_within(o, q)
            sink = o.sink
            hit = False
            for combo in itertools.product(*sets):
                val = ab.valuation(combo, o.agents)
                if any(o.step(p, val) == sink for p in qs):
                    hit = True
                    break
        if len(self._active) > 1 << 16:
            self._active.clear()
        self._active[key] = hit
        return hit

    def merge(self, groups: list[Group], state: State) -> list[Group]:
        """``groups`` with the groups of every active multi-group obligation merged."""
        if not self.coupling:
            return groups
        parent = {g: g for g in groups}
        owner = {a: g for g in groups for a in g}

        def find(g: Group) -> Group:
            while parent[g] != g:
                parent[g] = parent[parent[g]]
                g = parent[g]
            return g

        mem = self.tracker.memory
        for o in self.coupling:
            roots = {find(owner[a]) for a in o.agents}
            if len(roots) < 2:
                continue
            if self.active(o, state, mem[self._where[o.index]]):
                first, *rest = sorted(roots)
                for r in rest:
                    parent[r] = first
        merged: dict[Group, list[int]] = {}
        for g in groups:
            merged.setdefault(find(g), []).extend(g)
        return sorted(tuple(sorted(a)) for a in merged.values())


class GroupSchemeSnapshots:
    """``snapshot()``/``restore(snap)`` of the schemes that shield groups (dynamic and
    factored): their shield map (``shields``), the automaton states of their
    :class:`ObligationWatch` and whether a step is pending. The closed-loop checker
    branches on these (capability ``snapshot``)."""

    shields: dict[Any, Any]
    watch: ObligationWatch

    def snapshot(self) -> tuple:
        """The current shields (with their ages) and the automaton states (hashable)."""
        return (
            tuple(sorted(self.shields.items())),
            self.watch.tracker.memory,
            self.watch.pending,
        )

    def restore(self, snap: tuple) -> None:
        """Go back to a :meth:`snapshot`."""
        shields, self.watch.tracker.memory, self.watch.pending = snap
        self.shields = dict(shields)


class DynamicShielding(GroupSchemeSnapshots):
    """Dynamic shielding (Algorithm 1): cluster, merge/split/recompute, shield.

    Args:
        abstraction: a :class:`~mbds_formal.envs.abstraction.LocalizableAbstraction`
            (states are over all agents).
        k: look-ahead horizon (>= 1).
        spec: a spec file (parsed or compiled); ``None`` for the built-in predicate only.
        radius: clustering distance; default ``2k``; at least the abstraction's
            ``min_cluster_radius``.
        terminal: the shields' terminal condition (see :mod:`mbds_formal.shields.kstep`).
        duration: steps a shield is used before it is recomputed (default ``k``; see
            :func:`~mbds_formal.shields.kstep.check_duration`).
        merge_obligations: merge the groups of active obligations (module docstring);
            ``False`` only to show what goes wrong without it.
        cache: reuse synthesized shields (see :mod:`mbds_formal.shields.local`).
        backend: BDD backend.

    Attributes:
        shields: ``group -> (GroupShield, t)``: the current synthesized shields, ``t`` steps old.
        free: ``group -> (shield, t)``: the groups whose shields need no synthesis
            (:meth:`~mbds_formal.shields.local.GroupShieldFactory.build_free`).
        merges, splits, recomputes: shields built for a merged group, a split group,
            or a group that is new, expired or escaped its shield.
        interventions: agent actions replaced so far.

    Raises:
        ShieldError: not a localizable abstraction, ``k < 1``, ``radius`` too small, or
            a spec that does not fit the abstraction (positioned).
    """

    capabilities: ClassVar[Capabilities] = EVERY  # snapshot/restore, safe_actions, counters

    def __init__(
        self,
        abstraction: LocalizableAbstraction,
        k: int,
        *,
        spec: Spec | CompiledSpec | None = None,
        radius: int | None = None,
        terminal: bool = False,
        duration: int | None = None,
        merge_obligations: bool = True,
        cache: bool = True,
        backend: BackendName | None = None,
    ) -> None:
        if not callable(getattr(abstraction, "cluster", None)):
            raise ShieldError(
                f"dynamic shielding needs a LocalizableAbstraction (cluster, local_view); "
                f"{type(abstraction).__name__} is not one"
            )
        if k < 1:
            raise ShieldError(f"the look-ahead k must be >= 1, not {k}")
        radius = 2 * k if radius is None else radius
        least = int(getattr(abstraction, "min_cluster_radius", 2))
        if radius < least:
            raise ShieldError(
                f"clustering radius {radius} < {least}: agents of different groups could "
                "violate safety in one step"
            )
        self.abstraction = abstraction
        self.k = k
        self.radius = radius
        self.terminal = terminal
        self.duration = check_duration(k, duration)
        self.merge_obligations = merge_obligations
        compiled = compile_spec(spec, abstraction) if isinstance(spec, Spec) else spec
        self.spec = compiled
        self.watch = ObligationWatch(compiled or CompiledSpec("", []), abstraction, k)
        self.factory = GroupShieldFactory(
            abstraction, k, terminal=terminal, cache=cache, backend=backend, spec=compiled
        )
        self.shields: dict[Group, tuple[GroupShield, int]] = {}
        self.free: dict[Group, tuple[LightShield, int]] = {}
        self.merges = self.splits = self.recomputes = self.interventions = 0
        self.fallbacks = 0
        """Group decisions with no safe joint action, with or without the terminal
        condition, that executed the tables' fallback plan (every agent of the group
        braking, or coasting: :mod:`mbds_formal.shields.local`)."""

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
        return [(g, self.duration - t) for g, (_gs, t) in sorted(self._current())]

    def counters(self) -> dict[str, int]:
        """Merges, splits, recomputes, cache hits, syntheses, shields built without synthesis
        (``explicit``) and interventions so far."""
        return {
            "merges": self.merges,
            "splits": self.splits,
            "recomputes": self.recomputes,
            "cache_hits": self.cache_hits,
            "synthesized": self.synthesized,
            "explicit": self.factory.explicit,
            "interventions": self.interventions,
        }

    # ------------------------------------------------------------ Algorithm 1
    def _check(self, state: State) -> State:
        state = tuple(state)
        if len(state) != self.abstraction.n_agents:
            raise ShieldError(
                f"a state of {len(state)} agents for {self.abstraction.n_agents} agents"
            )
        return state

    def clusters(self, state: State) -> list[Group]:
        """The groups of ``state`` (clustering phase, obligations' merges included)."""
        state = self._check(state)
        groups = self.abstraction.cluster(state, self.radius)
        if self.merge_obligations:
            groups = self.watch.merge(groups, state)
        return groups

    def _reconstruct(self, state: State) -> None:
        self.watch.read(state)
        groups = self.clusters(state)
        old: dict[Group, tuple[AnyGroupShield, int]] = {**self.shields, **self.free}
        owner = {a: g for g in old for a in g}
        memory = self.watch.memory()
        new: dict[Group, tuple[GroupShield, int]] = {}
        free: dict[Group, tuple[LightShield, int]] = {}
        for g in groups:
            mine = tuple(state[i] for i in g)
            hit = old.get(g)
            if hit is not None:
                gs, t = hit
                if t < self.duration and gs.covers(t, mine, self.watch.memory_of(gs)):
                    # same group, not expired, still covered: reuse
                    if not isinstance(gs, GroupShield):
                        free[g] = (gs, t)
                    else:
                        new[g] = (gs, t)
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
            lone = self.factory.build_free(g, mine)
            if lone is not None:
                free[g] = (lone, 0)
            else:
                new[g] = (self.factory.build(g, mine, memory), 0)
        self.shields = new
        self.free = free

    def _current(self) -> list[tuple[Group, tuple[AnyGroupShield, int]]]:
        """Every group's shield and age: the synthesized ones and the free ones."""
        return [*self.shields.items(), *self.free.items()]

    def snapshot(self) -> tuple:
        """The current shields (synthesized and free, with their ages) and the automaton
        states (hashable)."""
        return (*super().snapshot(), tuple(sorted(self.free.items())))

    def restore(self, snap: tuple) -> None:
        """Go back to a :meth:`snapshot`."""
        super().restore(snap[:3])
        self.free = dict(snap[3])

    def reset(self, state: State) -> None:
        """Start an episode in ``state``: one shield per initial group.

        Raises:
            ShieldError: the state is unsafe, or violates an obligation already.
        """
        state = self._check(state)
        self.shields = {}
        self.free = {}
        if not self.abstraction.is_safe(state):
            raise ShieldError(f"initial state {state} is not safe")
        self.watch.reset(state)
        bad = self.watch.violations()
        if bad:
            raise ShieldError(f"initial state {state} violates {bad[0].name} ({bad[0].where()})")
        self._reconstruct(state)

    def step(self, state: State, proposed: JointAction) -> tuple[JointAction, tuple[bool, ...]]:
        """The executed joint action and the per-agent "replaced" flags (Algorithm 1).

        Raises:
            ShieldError: malformed input, or a group has no safe joint action.
        """
        state = self._check(state)
        proposed = tuple(proposed)
        if len(proposed) != len(state):
            raise ShieldError(f"a joint action of {len(proposed)} actions for {len(state)} agents")
        self._reconstruct(state)
        out = list(proposed)
        for g, (gs, t) in self._current():
            prop = tuple(proposed[i] for i in g)
            mine = tuple(state[i] for i in g)
            try:
                chosen = gs.decide(t, mine, prop, self.watch.memory_of(gs))
            except NoSafeJointAction as e:
                if e.fallback is None:
                    raise
                chosen = e.fallback  # the terminal condition's plan (shields.local)
                self.fallbacks += 1
            for i, a in zip(g, chosen, strict=True):
                out[i] = a
        self.shields = {g: (gs, t + 1) for g, (gs, t) in self.shields.items()}
        self.free = {g: (fs, t + 1) for g, (fs, t) in self.free.items()}
        self.watch.pending = True
        flags = tuple(p != a for p, a in zip(proposed, out, strict=True))
        self.interventions += sum(flags)
        return tuple(out), flags

    def safe_actions(self, state: State) -> tuple[frozenset[int], ...]:
        """Per agent, the actions it has in some joint action :meth:`step` would execute
        unchanged in ``state`` now (see :class:`~mbds_formal.shields.interface.MaskingShielding`).

        Groups are shielded independently and a group's proposal passes iff it is one of
        its shield's safe joint actions, so agent ``i``'s set is the projection of its
        group's safe joint actions. Does not advance the clock; it reconstructs the
        shields as :meth:`step` would (idempotent: the next ``step`` keeps them).

        Raises:
            ShieldError: malformed input, or a group has no safe joint action.
        """
        state = self._check(state)
        self._reconstruct(state)
        out: list[frozenset[int]] = [frozenset()] * len(state)
        for g, (gs, t) in self._current():
            mine = tuple(state[i] for i in g)
            sets = gs.safe_actions(t, mine, self.watch.memory_of(gs))
            if not all(sets):
                raise ShieldError(f"no safe joint action for group {g} at step {t}")
            for i, a in zip(g, sets, strict=True):
                out[i] = a
        return tuple(out)


def cluster_agents(
    abstraction: LocalizableAbstraction, state: State | Sequence, radius: int
) -> list[Group]:
    """Algorithm 1, clustering phase, by the abstraction's distance (``abstraction.cluster``)."""
    return abstraction.cluster(tuple(state), radius)
