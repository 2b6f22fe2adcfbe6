"""Group shields: k-step shields synthesized on a group's local abstraction.

A :class:`GroupShield` is the k-step shield of one group of agents, synthesized
on the abstraction's :class:`~mbds_formal.envs.abstraction.LocalView` of the group
(what the group can reach within ``k`` steps, re-centred: the paper's locality)
and carrying the spec obligations whose agents all lie in the group, each
monitor obligation anchored at its current automaton state. It answers in
global terms: the group's global state goes in, the executed joint action comes
out. :class:`GroupShieldFactory` caches the synthesized k-step shields on what
the local game depends on: the view's key, the carried obligations and their
automaton states, and — only when an obligation is not translation invariant,
or mentions agents by number — the view's absolute position and the group.

Two optional, generic shortcuts, each taken only where the abstraction vouches that it
gives the same shield:

- *lone agents*: an abstraction with ``lone_agent_free = True`` declares that its
  built-in predicate constrains pairs of agents only and that a lone agent's local
  successors stay in its view, so the k-step game of a group of one agent carrying no
  obligation allows every action. :meth:`GroupShieldFactory.build_free` then returns a
  :class:`FreeGroupShield` instead of synthesizing that game.
- *explicit tables*: a local view may offer ``explicit_tables(terminal)``: the bounded
  game of its group solved by the abstraction itself, exactly (an
  :class:`ExplicitTables`), or ``None`` where it has no closed form. For a group that
  carries no obligation, :meth:`GroupShieldFactory.build_free` then returns an
  :class:`ExplicitGroupShield` on them instead of synthesizing the product game: the
  same safe joint actions, at a cost that does not grow with the game (the particle
  worlds solve groups pairwise, :class:`~mbds_formal.envs.particle_abstraction.PairwiseTables`;
  the gridworld's k-step game is its one-step game, since every agent can stay,
  :class:`~mbds_formal.envs.gridworld_local.GridTables`).

A group with no safe joint action. Tables may name a *fallback action* (``fallback``:
the particle worlds' brake, or coasting without it), the action of the terminal
condition's plan: every successor the shield allowed satisfies "every agent taking it
from now on stays safe", so when a group finds no safe joint action, every agent of the
group taking it is the plan that the last step certified (where it did: without the
brake, pairs the abstraction cannot certify yet play the plain game, and for them the
plan is only the best the shield has, ``docs/particles.md``). :meth:`ExplicitGroupShield.decide`
then raises :class:`NoSafeJointAction` carrying that joint action, and dynamic shielding
executes it (and counts it) instead of failing.

Nothing here names a concrete abstraction: the gridworld's local views live in
:mod:`mbds_formal.envs.gridworld_local`, the particle worlds' in
:mod:`mbds_formal.envs.particle_abstraction`.
"""

from __future__ import annotations

import itertools
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from mbds_formal.envs.abstraction import (
    Group,
    JointAction,
    LocalizableAbstraction,
    LocalView,
    State,
)
from mbds_formal.errors import ShieldError
from mbds_formal.shields.kstep import (
    KStepShield,
    ShieldGame,
    enumerate_actions,
    nearest,
    project_actions,
)
from mbds_formal.shields.obligations import CompiledSpec, Memory, Obligation
from mbds_formal.symbolic.backend import BackendName, BDDNode

__all__ = [
    "GroupShield",
    "FreeGroupShield",
    "ExplicitGroupShield",
    "ExplicitTables",
    "GroupShieldFactory",
    "ENUMERATE_UP_TO",
]

Query = tuple[tuple, Memory]
"""What a table lookup is keyed on: the query variables' values and the automaton states."""


class _Tables:
    """A group shield's tables with the history variables (those a global state does not fix)
    quantified out, queried by the query variables and the automaton states, memoised."""

    def __init__(self, sh: KStepShield, query_vars: Sequence[str]) -> None:
        game = sh.game
        ctx = game.ctx
        hidden = [n for n in game.state_vars if n not in set(query_vars)]
        self.query_vars = list(query_vars)
        self.monitor_vars = game.monitor_vars
        self.tables = [ctx.exist(hidden, u) if hidden else u for u in sh.tables]
        self.reach = [ctx.exist(hidden, u) if hidden else u for u in sh.reach[: sh.k]]
        self.bits = game._bits
        self.ctx = ctx
        self.allowed: dict[tuple[int, Query], frozenset[JointAction]] = {}
        self.covers: dict[tuple[int, Query], bool] = {}
        self.cofactors: dict[tuple[int, Query], BDDNode] = {}
        self.projections: dict[tuple[int, Query], tuple[frozenset[int], ...]] = {}
        self.memo: dict = {}
        self.decisions: dict[tuple, JointAction] = {}

    def assignment(self, q: Query) -> dict[str, bool]:
        a: dict[str, bool] = {}
        values, memory = q
        for n, v in zip(self.query_vars, values, strict=True):
            a.update(self.bits[n][v])
        for n, v in zip(self.monitor_vars, memory, strict=True):
            a.update(self.bits[n][v])
        return a

    def cofactor(self, t: int, q: Query) -> BDDNode:
        key = (t, q)
        hit = self.cofactors.get(key)
        if hit is None:
            hit = self.cofactors[key] = self.ctx.bdd.let(self.assignment(q), self.tables[t])
        return hit


_TABLES: weakref.WeakKeyDictionary[KStepShield, _Tables] = weakref.WeakKeyDictionary()


def _tables(sh: KStepShield, query_vars: Sequence[str]) -> _Tables:
    hit = _TABLES.get(sh)
    if hit is None:
        hit = _TABLES[sh] = _Tables(sh, query_vars)
    return hit


@dataclass(frozen=True)
class GroupShield:
    """A k-step shield for a group of agents, in global terms.

    Queries take the group's global state and ``memory``: the automaton states of the
    carried monitor obligations (:attr:`monitors`, in that order), as the scheme tracks
    them.

    Two group shields are equal when they are the same k-step shield anchored at the same
    group state (the closed-loop checker dedupes scheme states on that).

    Attributes:
        group: the agents (global ids, sorted).
        view: the local view the shield was synthesized on.
        shield: the k-step shield over ``view.abstraction``.
        anchor: the global group state the shield is anchored at.
        monitors: the indices of the carried obligations with memory.
    """

    group: Group
    view: LocalView = field(compare=False)
    shield: KStepShield
    anchor: State
    monitors: tuple[int, ...] = field(default=(), compare=False)
    _tables: _Tables | None = field(default=None, compare=False, repr=False)

    @property
    def obligations(self) -> list[Obligation]:
        """The obligations the shield carries."""
        return self.shield.game.obligations

    def _tab(self) -> _Tables:
        tab = self._tables
        if tab is None:  # kept on the object: the lookup is on the hot path
            tab = _tables(self.shield, self.view.query_vars)
            object.__setattr__(self, "_tables", tab)
        return tab

    def memo(self) -> dict:
        """A scratch memo that lives as long as the k-step shield (shared by every
        :class:`GroupShield` on it; keys must therefore include the view's position)."""
        return self._tab().memo

    def _query(self, t: int, state: State, memory: Memory) -> Query:
        self.shield._check_t(t)
        local = self.view.to_local(tuple(state))
        if local is None:
            raise ShieldError(f"group {self.group} left its shield's region")
        return (local, tuple(memory))

    def covers(self, t: int, state: State, memory: Memory = ()) -> bool:
        """Whether the group's state (and automaton states) is reachable at time ``t < k``."""
        if not 0 <= t < self.shield.k:
            return False
        local = self.view.to_local(tuple(state))
        if local is None:
            return False
        tab = self._tab()
        key = (t, (local, tuple(memory)))
        hit = tab.covers.get(key)
        if hit is None:
            bdd = tab.ctx.bdd
            hit = bdd.let(tab.assignment(key[1]), tab.reach[t]) == bdd.true
            tab.covers[key] = hit
        return hit

    def allowed(self, t: int, state: State, memory: Memory = ()) -> frozenset[JointAction]:
        """Every safe joint action of the group (enumerated: exponential in the group size)."""
        q = self._query(t, state, memory)
        tab = self._tab()
        hit = tab.allowed.get((t, q))
        if hit is None:
            u = tab.cofactor(t, q)
            hit = tab.allowed[(t, q)] = enumerate_actions(tab.ctx.bdd, u, self.shield.game)
        return hit

    def decide(
        self, t: int, state: State, proposal: JointAction, memory: Memory = ()
    ) -> JointAction:
        """``λ``: the proposal if safe, else the nearest safe joint action.

        :func:`~mbds_formal.shields.kstep.nearest` over :meth:`allowed` (candidates with
        fewest changes first). Groups of up to :data:`ENUMERATE_UP_TO` agents test the
        candidates against their enumerated safe joint actions (cached per state), larger
        groups against the shield's BDD. Decisions are memoised per (time, state, automaton
        states, proposal) on the k-step shield, so a repeated query is two dictionary lookups.

        Raises:
            ShieldError: the group left the shield's region, or no joint action is safe.
        """
        q = self._query(t, state, memory)
        tab = self._tab()
        enumerate_ = len(self.group) <= ENUMERATE_UP_TO
        key = (t, q, proposal, enumerate_)
        hit = tab.decisions.get(key)
        if hit is not None:
            return hit
        game = self.shield.game
        if enumerate_:
            ok = self.allowed(t, state, memory)
            if not ok:
                raise ShieldError(self._no_action(t, memory))
            out = nearest(proposal, ok, game.ranks)
        else:
            bdd = tab.ctx.bdd
            u = tab.cofactor(t, q)
            if u == bdd.false:
                raise ShieldError(self._no_action(t, memory))
            bits = game.action_bits

            def safe(b: JointAction) -> bool:
                a: dict[str, bool] = {}
                for table, act in zip(bits, b, strict=True):
                    a.update(table[act])
                return bdd.let(a, u) == bdd.true

            out = nearest(proposal, safe, game.ranks)
        if len(tab.decisions) >= _MAX_DECISIONS:
            tab.decisions.clear()
        tab.decisions[key] = out
        return out

    def _no_action(self, t: int, memory: Memory) -> str:
        mem = f" (automaton states {tuple(memory)} of {list(self.monitors)})" if memory else ""
        return f"no safe joint action for group {self.group} at step {t}{mem}"

    def safe_actions(self, t: int, state: State, memory: Memory = ()) -> tuple[frozenset[int], ...]:
        """Per agent of the group, the actions that occur in some safe joint action.

        Computed on the shield's BDD (one cofactor per agent and action), memoised.

        Raises:
            ShieldError: the group left the shield's region.
        """
        q = self._query(t, state, memory)
        tab = self._tab()
        hit = tab.projections.get((t, q))
        if hit is None:
            hit = project_actions(tab.ctx.bdd, tab.cofactor(t, q), self.shield.game)
            tab.projections[(t, q)] = hit
        return hit


@dataclass(frozen=True)
class FreeGroupShield:
    """The shield of a lone agent that carries no obligation, on an abstraction with
    ``lone_agent_free`` (module docstring): every action is safe at every state and time
    ``t < k``, so nothing is synthesized. Same queries as :class:`GroupShield`.

    Attributes:
        group: the agent (a group of one).
        anchor: the group state it was made at.
        k: the look-ahead (the shield answers for ``t < k``).
        actions: the agent's actions, in the abstraction's order.
    """

    group: Group
    anchor: State
    k: int
    actions: tuple[int, ...]
    monitors: tuple[int, ...] = ()

    @property
    def obligations(self) -> list[Obligation]:
        """None: a free shield carries no obligation."""
        return []

    def _check_t(self, t: int) -> None:
        if not 0 <= t < self.k:
            raise ShieldError(f"shield time {t} outside 0..{self.k - 1}: the shield has expired")

    def covers(self, t: int, state: State, memory: Memory = ()) -> bool:
        """Every state, at every time ``t < k``."""
        return 0 <= t < self.k

    def allowed(self, t: int, state: State, memory: Memory = ()) -> frozenset[JointAction]:
        """Every action."""
        self._check_t(t)
        return frozenset((a,) for a in self.actions)

    def decide(
        self, t: int, state: State, proposal: JointAction, memory: Memory = ()
    ) -> JointAction:
        """The proposal (an action outside the agent's actions: its first action)."""
        self._check_t(t)
        proposal = tuple(proposal)
        if len(proposal) == 1 and proposal[0] in self.actions:
            return proposal
        return (self.actions[0],)

    def safe_actions(self, t: int, state: State, memory: Memory = ()) -> tuple[frozenset[int], ...]:
        """Every action."""
        self._check_t(t)
        return (frozenset(self.actions),)


class NoSafeJointAction(ShieldError):
    """A group has no safe joint action; ``fallback`` is the joint action of its tables'
    fallback plan (module docstring), or ``None`` where they have none."""

    def __init__(self, message: str, fallback: JointAction | None = None) -> None:
        super().__init__(message)
        self.fallback = fallback


class ExplicitTables(Protocol):
    """A group's k-step tables solved by its abstraction (module docstring), at the local
    states of the view (:meth:`~mbds_formal.envs.abstraction.LocalView.to_local`) and
    times ``t < k``: exactly the safe joint actions of the synthesized shield."""

    k: int

    def safe(self, t: int, local: tuple, joint: JointAction) -> bool:
        """Whether ``joint`` is a safe joint action of the group at ``local``, time ``t``."""
        ...

    def options(self, t: int, local: tuple) -> tuple[frozenset[int], ...]:
        """Per agent, the actions it has in some safe joint action (all empty: none)."""
        ...

    def candidates(self, t: int, local: tuple) -> tuple[frozenset[int], ...]:
        """Per agent, a cheap superset of :meth:`options` (an empty one: no safe joint
        action); decisions search only these."""
        ...

    def nearest(
        self, t: int, local: tuple, proposal: JointAction, ranks: Sequence[dict[int, int]]
    ) -> JointAction | None:
        """The safe joint action :func:`~mbds_formal.shields.kstep.nearest` would pick
        (``None``: none is safe)."""
        ...


@dataclass(frozen=True)
class ExplicitGroupShield:
    """A group shield answered from :class:`ExplicitTables` (module docstring), with the
    queries of :class:`GroupShield`; valid at every state of the view's ranges, or, where
    the tables have ``covers(t, local)``, at the states they cover at time ``t``.

    Attributes:
        group, anchor: as :class:`GroupShield`.
        view: the local view (its ``to_local`` maps global group states).
        tables: the view's explicit tables.
        ranks: per agent, action -> its position in the agent's action list.
    """

    group: Group
    anchor: State
    view: LocalView = field(compare=False)
    tables: ExplicitTables = field(compare=False)
    ranks: tuple[dict[int, int], ...] = field(compare=False)
    monitors: tuple[int, ...] = ()

    @property
    def obligations(self) -> list[Obligation]:
        """None: explicit tables are for the built-in predicate only."""
        return []

    def _local(self, t: int, state: State) -> tuple:
        if not 0 <= t < self.tables.k:
            raise ShieldError(
                f"shield time {t} outside 0..{self.tables.k - 1}: the shield has expired"
            )
        local = self.view.to_local(tuple(state))
        if local is None:
            raise ShieldError(f"group {self.group} left its shield's region")
        return local

    def covers(self, t: int, state: State, memory: Memory = ()) -> bool:
        """Whether ``t < k`` and the state lies in the view's ranges (and, where the
        tables say which states are reachable at time ``t``, their ``covers``)."""
        if not 0 <= t < self.tables.k:
            return False
        local = self.view.to_local(tuple(state))
        if local is None:
            return False
        hook = getattr(self.tables, "covers", None)
        return True if hook is None else bool(hook(t, local))

    def allowed(self, t: int, state: State, memory: Memory = ()) -> frozenset[JointAction]:
        """Every safe joint action (enumerated over the agents' options)."""
        local = self._local(t, state)
        opts = self.tables.options(t, local)
        return frozenset(
            j
            for j in itertools.product(*(sorted(o) for o in opts))
            if self.tables.safe(t, local, j)
        )

    def decide(
        self, t: int, state: State, proposal: JointAction, memory: Memory = ()
    ) -> JointAction:
        """The proposal if safe, else the nearest safe joint action (the tables' own
        search for :func:`nearest`'s answer).

        Raises:
            ShieldError: the group left the view's ranges.
            NoSafeJointAction: no joint action is safe (with the tables' fallback plan).
        """
        local = self._local(t, state)
        out = self.tables.nearest(t, local, tuple(proposal), self.ranks)
        if out is None:
            fb = getattr(self.tables, "fallback", None)
            raise NoSafeJointAction(
                f"no safe joint action for group {self.group} at step {t}",
                None if fb is None else tuple(fb for _ in self.group),
            )
        return out

    def safe_actions(self, t: int, state: State, memory: Memory = ()) -> tuple[frozenset[int], ...]:
        """Per agent, the actions that occur in some safe joint action."""
        return self.tables.options(t, self._local(t, state))


LightShield = FreeGroupShield | ExplicitGroupShield
"""A group shield that needs no synthesis (module docstring)."""

AnyGroupShield = GroupShield | FreeGroupShield | ExplicitGroupShield
"""What a group-shielding scheme holds per group."""

ENUMERATE_UP_TO = 2
"""Groups up to this size decide from the enumerated safe joint actions (cached per state);
larger groups test candidates against the BDD (a fresh state's 3^4 .. 5^4 safe joint actions
cost more to enumerate than the few candidates a decision tests)."""

_MAX_DECISIONS = 1 << 12
"""Memoised decisions kept per k-step shield (the memo is cleared when it is full)."""


class GroupShieldFactory:
    """Builds :class:`GroupShield` objects, caching them by what their game depends on.

    Args:
        abstraction: a :class:`~mbds_formal.envs.abstraction.LocalizableAbstraction`.
        k: the look-ahead.
        terminal: the shields' terminal condition.
        cache: reuse shields whose key (module docstring) matches.
        backend: BDD backend.
        max_cache: shields kept (least recently used evicted first). Each holds its own
            BDD manager (a :func:`~mbds_formal.shields.kstep.small_manager`, sized by the
            view: well under 1 MB for the groups of one or two agents that make up most
            of the cache), so the cache bounds the memory.
        spec: the compiled spec whose obligations the group shields carry (``None``: the
            abstraction's built-in predicate only).

    Attributes:
        synthesized: shields actually synthesized; ``cache_hits``: shields served from cache;
        ``explicit``: shields that needed no synthesis (:meth:`build_free`).
    """

    def __init__(
        self,
        abstraction: LocalizableAbstraction,
        k: int,
        *,
        terminal: bool = False,
        cache: bool = True,
        backend: BackendName | None = None,
        max_cache: int = 512,
        spec: CompiledSpec | None = None,
    ) -> None:
        if not callable(getattr(abstraction, "local_view", None)):
            raise ShieldError(
                f"{type(abstraction).__name__} has no local_view(group, state, k): group "
                "shields need a LocalizableAbstraction (see mbds_formal.envs.abstraction)"
            )
        self.abstraction, self.k, self.terminal, self.cache = abstraction, k, terminal, cache
        self.backend = backend
        self.max_cache = max_cache
        self.spec = spec
        self._store: dict[tuple, KStepShield] = {}
        self._carried: dict[Group, list[Obligation]] = {}
        self.synthesized = 0
        self.cache_hits = 0
        self.explicit = 0

    def carried(self, group: Group) -> list[Obligation]:
        """The obligations a shield of ``group`` carries (memoised per group)."""
        hit = self._carried.get(group)
        if hit is None:
            hit = self._carried[group] = [] if self.spec is None else self.spec.carried(group)
        return hit

    def build_free(self, group: Group, state: State) -> LightShield | None:
        """A shield of ``group`` that needs no synthesis (module docstring), if the group
        carries no obligation: a :class:`FreeGroupShield` for a lone agent on an
        abstraction with ``lone_agent_free``, an :class:`ExplicitGroupShield` where the
        view offers explicit tables; else ``None``. Counted in :attr:`explicit` (neither
        in :attr:`synthesized` nor in :attr:`cache_hits`)."""
        group, state = tuple(group), tuple(state)
        if self.carried(group):
            return None
        if len(group) == 1 and getattr(self.abstraction, "lone_agent_free", False):
            self.explicit += 1
            return FreeGroupShield(group, state, self.k, tuple(self.abstraction.actions(group[0])))
        view = self.abstraction.local_view(group, state, self.k)
        hook = getattr(view, "explicit_tables", None)
        tables = hook(self.terminal) if callable(hook) else None
        if tables is None or tables.k != self.k:
            return None
        self.explicit += 1
        ranks = tuple({a: r for r, a in enumerate(self.abstraction.actions(i))} for i in group)
        return ExplicitGroupShield(group, state, view, tables, ranks)

    def build(
        self, group: Group, state: State, memory: Mapping[int, int] | None = None
    ) -> GroupShield:
        """The k-step shield of ``group`` anchored at its global ``state``; ``memory`` maps
        each monitor obligation's index to its automaton state now."""
        group = tuple(group)
        state = tuple(state)
        view = self.abstraction.local_view(group, state, self.k)
        carried = self.carried(group)
        monitors = tuple(o.index for o in carried if o.kind == "monitor")
        mem = tuple((memory or {})[i] for i in monitors)
        key: tuple = (view.key,)
        if carried:
            key += (tuple(o.index for o in carried), mem, group)
            if not all(o.relative for o in carried):
                key += (view.position,)
        sh = self._store.pop(key, None) if self.cache else None
        if sh is None:
            game = ShieldGame(
                view.abstraction,
                builtin=True,
                obligations=carried,
                backend=self.backend,
                memory_estimate=view.memory_estimate,
            )
            sh = game.kstep(view.anchor, self.k, terminal=self.terminal, memory=mem)
            self.synthesized += 1
            if self.cache:
                if len(self._store) >= self.max_cache:  # evict the least recently used
                    self._store.pop(next(iter(self._store)))
                self._store[key] = sh
        else:
            self._store[key] = sh  # re-inserted: most recently used
            self.cache_hits += 1
        return GroupShield(group, view, sh, state, monitors)
