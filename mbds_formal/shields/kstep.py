"""The k-step look-ahead shield (paper, Section 5): the product game ``G^k`` of ``A^S x A^e``.

:class:`ShieldGame` is the product of a spec's safety automata ``A^S`` with a
finite abstraction ``A^e``, for one group of agents, as a Mealy game: in every
step the environment supplies the agents' state (the label ``l`` of the paper's
``Σ_I = L × A``) and the proposed joint action, the system — the shield —
answers with the executed joint action (``Σ_O = A``). The spec arrives as
obligations (:mod:`mbds_formal.shields.obligations`), one per guarantee
instance whose agents all lie in the group. Variables:

- environment: the group's state variables (``pos{i}``), the automaton state
  ``_q{i}`` of every obligation ``i`` with memory (stepped on the labelling of
  the next state: ``q' = δ(q, f(s'))``), the proposals (``act{i}_in``) and flags
  ``_bad0, _bad1 ..``, set when the last transition broke part ``m`` of the
  transition invariant (e.g. agents 0 and 1 swapped cells);
- system: the executed actions (``act{i}``).

Safe product states: the abstraction's own predicate (``builtin``), every
invariant obligation, no flag set, and no automaton in its rejecting sink.
Memoryless obligations need no automaton variable: an invariant is a state
predicate, a one-step formula a transition flag, so invariant-only specs give
the same game as before automata joined it.

A game state ``(s, proposal, a, bad flags)`` is "the agents are in ``s`` and are
about to execute ``a``"; the environment then picks ``s' ∈ T(s, a)`` (so
nondeterministic abstractions are handled: every successor must stay safe).

:meth:`ShieldGame.kstep` builds the shield anchored at a state ``s_0``: the
forward images ``R_0 = {s_0}, R_{t+1} = post(R_t)`` restrict the game to
what is reachable within ``k`` steps, the bounded game ``G^k`` is solved there, every
layer ``W_0 .. W_k`` kept, and the shield answers at time ``t = 0 .. k-1`` (``t`` steps after
its construction) from the layer ``W_{k-t}``: ``λ(s, a) = a`` if ``(s, a)`` is
in the layer, else the safe joint action nearest to ``a`` (:func:`nearest`).
At ``t = k`` the shield has expired.

Layer ``W_j`` is only ever consulted at the states reachable at time ``k - j``
(the table of time ``t`` is ``W_{k-t}`` on ``R_t``, and a move from ``R_t`` lands
in ``R_{t+1}``), so layer ``W_j`` is computed on ``R_{k-j}`` only: the same
recursion as :func:`mbds_formal.games.safety.bounded_safety`
(``W_0 = safe & terminal``, ``W_{j+1} = safe & cpre(W_j)``) with every step's
game restricted to the states of its time instead of the whole k-step region.
The tables are the same; the early layers are tiny (``R_0`` is one state), which
is what makes groups of four or more agents affordable.

Terminal condition (beyond the paper, ``terminal=True``): ``W_0`` is
intersected with the controlled invariant of the unbounded product game (over the
abstraction's and the automata's states, not the abstraction's alone), so the
play ends the horizon in a state from which safety can be kept forever; every
later recomputation is then feasible. Without it a shield can lead the agents
into a state whose next shield has no safe action (shown in the tests).

Hot path: a query maps the state to a cofactor of a precomputed BDD (no
string is ever parsed) the first time, and is a dictionary lookup afterwards;
:meth:`KStepShield.precompute` fills the tables eagerly. Replacing an unsafe
proposal searches the joint actions with 1, 2, .. changed agents
(:func:`nearest`) instead of scanning every safe joint action.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable, Sequence
from collections.abc import Set as AbstractSet
from functools import cached_property

from mbds_formal.envs.abstraction import (
    FiniteAbstraction,
    Group,
    JointAction,
    State,
    all_agents,
)
from mbds_formal.errors import GameError, ShieldError
from mbds_formal.games.arena import GR1Game
from mbds_formal.games.from_spec import monitor_relation
from mbds_formal.games.safety import safety_winning
from mbds_formal.ltl.ast import (
    BoolDomain,
    Formula,
    IntRange,
)
from mbds_formal.ltl.spec import Spec
from mbds_formal.shields.obligations import CompiledSpec, Memory, Obligation, compile_spec
from mbds_formal.symbolic.backend import (
    BackendName,
    BDDManager,
    BDDNode,
    new_manager,
)
from mbds_formal.symbolic.context import StateBDD, SymbolicContext
from mbds_formal.symbolic.relation import PartitionedRelation

__all__ = [
    "ShieldGame",
    "KStepShield",
    "nearest",
    "enumerate_actions",
    "project_actions",
    "small_manager",
    "check_duration",
    "compile_formula",
    "atom_compiler",
    "BAD",
    "MONITOR",
]

BAD = "_bad"
"""Prefix of the environment flags "the last transition violated part m of the spec"."""
MONITOR = "_q"
"""Prefix of the monitor variables: ``_q{i}`` is the automaton state of obligation ``i``."""
PROPOSAL_SUFFIX = "_in"


def nearest(
    proposal: JointAction,
    allowed: Callable[[JointAction], bool] | AbstractSet[JointAction],
    ranks: Sequence[dict[int, int]],
) -> JointAction:
    """The allowed joint action that changes the fewest agents' actions.

    Tie-break, in this order: fewest agents changed; then fewest changed agents
    given an action other than their first action (``stay`` in the gridworld);
    then the lexicographically smallest joint action, actions compared by their
    position in the agent's action list (``ranks[i][a]``). Deterministic.

    ``allowed`` is a set of joint actions or a membership test (a BDD test, say). The
    candidates with ``d`` changes are tried for ``d = 1, 2, ..`` in the order above
    (each such level sorted once per proposal and ranks, and kept: proposals repeat),
    so the first allowed candidate is the answer and a membership test is asked only of
    candidates that would win. When ``allowed`` is a set smaller than the next level,
    scanning the set is cheaper and gives the same answer (every allowed joint action
    needs at least ``d`` changes by then).

    Raises:
        ShieldError: no joint action is allowed.
    """
    proposal = tuple(proposal)
    pool: AbstractSet[JointAction] | None = None
    if callable(allowed):
        contains = allowed
    else:
        pool = allowed
        if not pool:
            raise ShieldError("no safe joint action")
        contains = pool.__contains__
    if contains(proposal):
        return proposal
    key = tuple(tuple(r.items()) for r in ranks)
    for d in range(1, len(proposal) + 1):
        if pool is not None and _level_size(proposal, ranks, d) > len(pool):
            return min(pool, key=lambda c: _nearness(proposal, c, ranks))
        for cand in _level(proposal, key, d):
            if contains(cand):
                return cand
    raise ShieldError("no safe joint action")


def _nearness(proposal: JointAction, cand: JointAction, ranks: Sequence[dict[int, int]]) -> tuple:
    """The sort key of :func:`nearest`: (changed, changed to a non-first action, ranks)."""
    changed = non_stay = 0
    for i, (p, a) in enumerate(zip(proposal, cand, strict=True)):
        if p != a:
            changed += 1
            if ranks[i][a] != 0:
                non_stay += 1
    return (changed, non_stay, tuple(ranks[i][a] for i, a in enumerate(cand)))


def _level_size(proposal: JointAction, ranks: Sequence[dict[int, int]], d: int) -> int:
    """How many joint actions change exactly ``d`` agents of ``proposal`` (the elementary
    symmetric polynomial of the agents' numbers of alternatives)."""
    e = [1] + [0] * d
    for i, p in enumerate(proposal):
        n = len(ranks[i]) - (p in ranks[i])
        for j in range(d, 0, -1):
            e[j] += e[j - 1] * n
    return e[d]


_LEVELS: dict[tuple, tuple[JointAction, ...]] = {}
_MAX_LEVELS = 1 << 14
"""Sorted levels kept (the memo is cleared when full); a level above :data:`_MAX_LEVEL`
candidates is not kept."""
_MAX_LEVEL = 1 << 12


def _level(
    proposal: JointAction, rank_items: tuple[tuple[tuple[int, int], ...], ...], d: int
) -> tuple[JointAction, ...]:
    """The joint actions that change exactly ``d`` agents of ``proposal``, best first."""
    memo_key = (proposal, rank_items, d)
    hit = _LEVELS.get(memo_key)
    if hit is not None:
        return hit
    ranks = [dict(r) for r in rank_items]
    scored = []
    for who in itertools.combinations(range(len(proposal)), d):
        alts = [[a for a in ranks[i] if a != proposal[i]] for i in who]
        for pick in itertools.product(*alts):
            cand = list(proposal)
            for i, a in zip(who, pick, strict=True):
                cand[i] = a
            c = tuple(cand)
            scored.append((_nearness(proposal, c, ranks), c))
    scored.sort()
    level = tuple(c for _key, c in scored)
    if len(level) <= _MAX_LEVEL:
        if len(_LEVELS) >= _MAX_LEVELS:
            _LEVELS.clear()
        _LEVELS[memo_key] = level
    return level


def check_duration(k: int, duration: int | None) -> int:
    """How many steps a k-step shield is used before it is recomputed (default ``k``).

    A shield anchored ``t`` steps ago looks ``k - t`` steps ahead, so with the paper's
    duration ``k`` the look-ahead falls to 1 on a shield's last step. ``duration = 1``
    recomputes every step (a receding horizon: look-ahead ``k`` at every step; shields
    are cached by product state, so revisits cost a lookup). In general every step
    looks at least ``k - duration + 1`` steps ahead.

    Raises:
        ShieldError: ``duration`` outside ``1..k``.
    """
    if duration is None:
        return k
    if not 1 <= duration <= k:
        raise ShieldError(f"the shield duration must be in 1..k = 1..{k}, not {duration}")
    return duration


def small_manager(
    backend: BackendName | None = None, memory_estimate: int = 32 << 20
) -> BDDManager:
    """A BDD manager sized for a small game (the many group shields of dynamic and
    factored shielding own one manager each): :func:`new_manager` with
    ``memory_estimate`` bytes (cudd; other backends: their default)."""
    return new_manager(backend, memory_estimate=memory_estimate)


# ---------------------------------------------------------------- compiling atoms


def compile_formula(
    ctx: SymbolicContext,
    f: Formula,
    atom: Callable[[Formula, bool], BDDNode],
    *,
    primed: bool = False,
) -> BDDNode:
    """A state or one-step formula as a BDD, its atoms compiled by ``atom(a, primed)``
    (:meth:`SymbolicContext.compile` with an atom hook).

    The abstraction decides what an atom means (:func:`atom_compiler`): a local group
    abstraction maps the spec's global variables onto its own.

    Raises:
        ShieldError: a temporal operator other than one ``X``.
    """
    try:
        return ctx.compile(f, primed=primed, atom=atom)
    except GameError as e:
        raise ShieldError(f"not a state or one-step formula: {e.message}") from None


def atom_compiler(
    abstraction: FiniteAbstraction, ctx: SymbolicContext, group: Group
) -> Callable[[Formula, bool], BDDNode]:
    """How the game compiles a spec atom: the abstraction's ``compile_atom(ctx, atom,
    group, primed)`` if it has one (local abstractions), else the context's compiler
    (the spec's variables are the abstraction's)."""
    hook = getattr(abstraction, "compile_atom", None)
    if hook is not None:
        return lambda a, primed: hook(ctx, a, group, primed=primed)
    return lambda a, primed: ctx.compile(a, primed=primed)


def _resolve_spec(
    spec: Spec | CompiledSpec | None,
    obligations: Sequence[Obligation] | None,
    abstraction: FiniteAbstraction,
    group: Group,
    builtin: bool,
) -> list[Obligation]:
    if obligations is not None:
        return list(obligations)
    if spec is None:
        return []
    compiled = spec if isinstance(spec, CompiledSpec) else compile_spec(spec, abstraction)
    return compiled.carried(group, builtin=builtin)


# ---------------------------------------------------------------- the game


class ShieldGame:
    """The product game of spec automata and an abstraction for one group (built once).

    Args:
        abstraction: the finite abstraction.
        group: the agents the shield watches (default: all).
        spec: a spec file (parsed, or compiled by
            :func:`~mbds_formal.shields.obligations.compile_spec`); the game carries
            the obligations whose agents all lie in the group.
        builtin: include the abstraction's own safety predicate (default: only when
            no spec and no obligations are given).
        obligations: the obligations to carry, instead of taking them from ``spec``.
        backend: the BDD backend (``None``: cudd when available).
        memory_estimate: if given, the game gets a :func:`small_manager` of that many
            bytes instead of the backend's default manager (for small games).

    Attributes:
        obligations: the carried obligations; ``monitors`` those with memory, whose
            automaton states are the game variables ``monitor_vars`` (``_q{index}``).

    Raises:
        ShieldError: the spec does not fit the abstraction (positioned, see
            :func:`~mbds_formal.shields.obligations.compile_spec`).
    """

    def __init__(
        self,
        abstraction: FiniteAbstraction,
        group: Group | None = None,
        *,
        spec: Spec | CompiledSpec | None = None,
        builtin: bool | None = None,
        obligations: Sequence[Obligation] | None = None,
        backend: BackendName | None = None,
        memory_estimate: int | None = None,
    ) -> None:
        g = all_agents(abstraction) if group is None else tuple(group)
        if sorted(set(g)) != list(g) or not g or not all(0 <= i < abstraction.n_agents for i in g):
            raise ShieldError(f"a group is a sorted tuple of distinct agents, not {g}")
        if builtin is None:
            builtin = spec is None and obligations is None
        self.abstraction = abstraction
        self.group = g
        self.spec = spec
        self.builtin = builtin
        self.obligations = _resolve_spec(spec, obligations, abstraction, g, builtin)
        self.monitors = [o for o in self.obligations if o.kind == "monitor"]
        manager = None if memory_estimate is None else small_manager(backend, memory_estimate)
        ctx = self.ctx = SymbolicContext(backend, bdd=manager)
        abstraction.declare(ctx, g)
        self.state_vars = [n for i in g for n, _ in abstraction.state_variables(i)]
        self.local_vars = [[n for n, _ in abstraction.state_variables(i)] for i in g]
        self.action_vars = [abstraction.action_variable(i)[0] for i in g]
        self.proposal_vars = []
        for i in g:
            name, dom = abstraction.action_variable(i)
            ctx.declare(name + PROPOSAL_SUFFIX, dom, "env")
            self.proposal_vars.append(name + PROPOSAL_SUFFIX)
        bdd = ctx.bdd
        trans = abstraction.transition_relation(ctx, g)
        atom = atom_compiler(abstraction, ctx, g)
        if builtin:
            safe = abstraction.safe_states(ctx, g)
            safe_trans = list(abstraction.safe_transitions(ctx, g))
        else:
            safe, safe_trans = bdd.true, []
        for o in self.obligations:
            if o.kind == "invariant":
                safe &= compile_formula(ctx, o.body, atom)
            elif o.kind == "step":
                safe_trans.append(compile_formula(ctx, o.body, atom))
        # the automata of the obligations with memory: q' = delta(q, f(s'))
        self.monitor_vars = [f"{MONITOR}{o.index}" for o in self.monitors]
        monitor_parts = []
        for o, name in zip(self.monitors, self.monitor_vars, strict=True):
            aut = o.automaton
            ctx.declare(name, IntRange(0, aut.num_states - 1), "env")
            letters = {aut.var_of[a]: atom(a, True) for a in aut.atoms}
            monitor_parts.append(monitor_relation(ctx, name, aut, letters))
            if aut.sink is not None:
                safe &= ~ctx.eq(name, aut.sink)
        # one flag per transition part: bad_m' <-> the transition breaks part m
        self.bad_vars = [f"{BAD}{m}" for m in range(len(safe_trans))]
        flags = []
        for name, part in zip(self.bad_vars, safe_trans, strict=True):
            ctx.declare(name, BoolDomain(), "env")
            flags.append(bdd.apply("<->", ctx.eq(name, True, primed=True), ~part))
        self.game = GR1Game(
            ctx,
            env_vars=[*self.state_vars, *self.monitor_vars, *self.proposal_vars, *self.bad_vars],
            sys_vars=list(self.action_vars),
            env_init=bdd.true,
            sys_init=bdd.true,
            env_trans=[*trans, *monitor_parts, *flags],
            sys_trans=[],
        )
        self.no_bad: StateBDD = bdd.true
        for name in self.bad_vars:
            self.no_bad &= ~ctx.eq(name, True)
        self.product_vars = [*self.state_vars, *self.monitor_vars]
        self.safe: StateBDD = safe & self.no_bad & ctx.invariant(self.product_vars)
        # post image over all actions: \E s, q, a. R(s, q) & T(s, a, s') & q' = delta(q, s')
        qvars = ctx.bits(self.product_vars) + ctx.bits(self.action_vars)
        self._post = PartitionedRelation(
            bdd,
            [*trans, *monitor_parts, ctx.invariant(self.product_vars, primed=True)],
            qvars,
        )
        # bit assignments per (variable, value) for cofactoring without strings
        self._bits: dict[str, dict[object, dict[str, bool]]] = {}
        for n in self.product_vars:
            v = ctx.vars[n]
            self._bits[n] = {
                val: {b: bool((code >> k) & 1) for k, b in enumerate(v.bits)}
                for code, val in enumerate(v.values())
            }
        self.ranks = [{a: r for r, a in enumerate(abstraction.actions(i))} for i in g]
        # per executed-action variable: value -> its bit assignment (for cofactoring)
        self.action_bits: list[dict[int, dict[str, bool]]] = []
        for n in self.action_vars:
            v = ctx.vars[n]
            self.action_bits.append(
                {
                    int(val): {b: bool((code >> k) & 1) for k, b in enumerate(v.bits)}
                    for code, val in enumerate(v.values())
                }
            )

    @cached_property
    def controlled_invariant(self) -> StateBDD:
        """Product states (abstraction and automaton states) from which the spec can be
        kept forever.

        With the built-in predicate alone and an abstraction that offers
        ``controlled_invariant(ctx, group)`` (the gridworld: every safe state,
        since all agents can stay), that set; otherwise the safety winning region
        of the unbounded product game, projected on the product variables (computed once).
        """
        hook = getattr(self.abstraction, "controlled_invariant", None)
        if self.builtin and not self.obligations and hook is not None:
            return hook(self.ctx, self.group) & self.safe
        w = safety_winning(self.game, self.safe)
        hidden = [*self.action_vars, *self.proposal_vars, *self.bad_vars]
        return self.ctx.exist(hidden, w & self.no_bad)

    def post(self, states: StateBDD) -> StateBDD:
        """Product states reachable in one step from ``states`` under any joint action."""
        return self.ctx.unprime(self._post.and_exists(states))

    def state_cube(self, state: State, memory: Memory = ()) -> StateBDD:
        """The BDD of one product state: a group state and its monitors' automaton states."""
        u = self.ctx.bdd.true
        for names, local in zip(self.local_vars, state, strict=True):
            for n, val in zip(names, local, strict=True):
                u &= self.ctx.eq(n, val)
        for n, q in zip(self.monitor_vars, self._memory(memory), strict=True):
            u &= self.ctx.eq(n, q)
        return u

    def _memory(self, memory: Memory) -> Memory:
        if len(memory) != len(self.monitor_vars):
            raise ShieldError(
                f"{len(memory)} automaton states for the {len(self.monitor_vars)} monitors "
                f"of group {self.group}"
            )
        return memory

    def assignment(self, state: State, memory: Memory = ()) -> dict[str, bool]:
        """The bit assignment of a product state (for cofactoring)."""
        a: dict[str, bool] = {}
        try:
            for names, local in zip(self.local_vars, state, strict=True):
                for n, val in zip(names, local, strict=True):
                    a.update(self._bits[n][val])
            for n, q in zip(self.monitor_vars, self._memory(memory), strict=True):
                a.update(self._bits[n][q])
        except (KeyError, ValueError) as e:
            raise ShieldError(f"state {state!r} is not a state of group {self.group}") from e
        return a

    def kstep(
        self, state: State, k: int, *, terminal: bool = False, memory: Memory = ()
    ) -> KStepShield:
        """Synthesize the k-step shield anchored at ``state`` (and the monitors' automaton
        states ``memory``, one per :attr:`monitors`), ``k >= 1``.

        Raises:
            ShieldError: ``k < 1`` or a malformed state.
        """
        if k < 1:
            raise ShieldError(f"the look-ahead k must be >= 1, not {k}")
        return KStepShield(self, state, k, terminal=terminal, memory=memory)


# ---------------------------------------------------------------- the shield


class KStepShield:
    """A k-step look-ahead shield anchored at a product state (the paper's Mealy machine ``S``).

    Built by :meth:`ShieldGame.kstep`. Its time ``t`` (steps since the anchor)
    is kept by the caller: the shield answers for ``t = 0 .. k-1``. Queries take the
    group state and, when the game has monitors, their automaton states ``memory``.

    Attributes:
        reach: ``R_0 .. R_k``, the product states reachable in exactly ``t`` steps.
        layers: ``W_0 .. W_k`` of the bounded game, ``W_j`` on the states ``R_{k-j}``
            where it is used (module docstring).
        tables: ``tables[t]``, the safe (product state, joint action) pairs at time ``t``.
    """

    def __init__(
        self, game: ShieldGame, origin: State, k: int, *, terminal: bool, memory: Memory = ()
    ) -> None:
        self.game = game
        self.origin = tuple(origin)
        self.memory = tuple(memory)
        self.k = k
        self.terminal = terminal
        ctx = game.ctx
        r = game.state_cube(self.origin, self.memory)
        reach = [r]
        region = r
        for _ in range(k):
            r = game.post(r)
            reach.append(r)
            region |= r
        self.reach = reach
        self._region = region
        term = game.controlled_invariant if terminal else None
        # bounded_safety(W_0 = safe & term, W_{j+1} = safe & cpre(W_j)), layer W_j on
        # R_{k-j} only. The states of the time also go into every part of env_trans:
        # outside them the environment has no move, so no preimage leaves them (those
        # states are then cut by `safe`). Conjoined into each part, not added as one:
        # clustering would bury a single part.
        inv = game.game.state_invariant
        w = game.safe & inv & reach[k]
        if term is not None:
            w &= term
        layers = [w]
        for j in range(1, k + 1):
            at = reach[k - j]
            step = dataclasses.replace(game.game, env_trans=[p & at for p in game.game.env_trans])
            w = game.safe & inv & at & step.cpre_states(w)
            layers.append(w)
        self.layers = layers
        hidden = set(ctx.bits([*game.proposal_vars, *game.bad_vars]))
        self.tables = []
        for t in range(k):
            # the layers lie in R_t already; the proposals and flags are mostly not in their
            # support (nothing constrains them), then there is nothing to quantify
            u = self.layers[k - t] & game.no_bad
            q = hidden & set(ctx.bdd.support(u))
            self.tables.append(ctx.bdd.exist(q, u) if q else u)
        Key = tuple[int, State, Memory]
        self._covers: dict[Key, bool] = {}
        self._allowed: dict[Key, frozenset[JointAction]] = {}
        self._projections: dict[Key, tuple[frozenset[int], ...]] = {}

    @property
    def group(self) -> Group:
        return self.game.group

    def _check_t(self, t: int) -> None:
        if not 0 <= t < self.k:
            raise ShieldError(f"shield time {t} outside 0..{self.k - 1}: the shield has expired")

    def covers(self, t: int, state: State, memory: Memory = ()) -> bool:
        """Whether the product state is reachable at time ``t`` (inside the shield's region)."""
        if not 0 <= t < self.k:
            return False
        key = (t, state, memory)
        hit = self._covers.get(key)
        if hit is None:
            bdd = self.game.ctx.bdd
            hit = bdd.let(self.game.assignment(state, memory), self.reach[t]) == bdd.true
            self._covers[key] = hit
        return hit

    def allowed(self, t: int, state: State, memory: Memory = ()) -> frozenset[JointAction]:
        """The joint actions that keep the play winning from the product state at time ``t``."""
        key = (t, state, memory)
        hit = self._allowed.get(key)
        if hit is not None:
            return hit
        self._check_t(t)
        bdd = self.game.ctx.bdd
        u = bdd.let(self.game.assignment(state, memory), self.tables[t])
        hit = self._allowed[key] = enumerate_actions(bdd, u, self.game)
        return hit

    def decide(
        self, t: int, state: State, proposal: JointAction, memory: Memory = ()
    ) -> tuple[JointAction, tuple[bool, ...]]:
        """``λ``: the executed joint action and per-agent "replaced" flags.

        Raises:
            ShieldError: ``t`` outside ``0..k-1``, the state outside the shield's
                region at ``t``, or no safe joint action there.
        """
        self._check_t(t)
        proposal = tuple(proposal)
        ok = self.allowed(t, state, memory)
        if proposal in ok:
            return proposal, (False,) * len(proposal)
        if not ok:
            where = "outside the shield's region" if not self.covers(t, state, memory) else "losing"
            mem = f", automaton states {memory}" if memory else ""
            raise ShieldError(
                f"no safe joint action for group {self.group} at state {state}{mem} "
                f"(step {t} of a {self.k}-step shield; the state is {where})"
            )
        out = nearest(proposal, ok, self.game.ranks)
        return out, tuple(p != a for p, a in zip(proposal, out, strict=True))

    def safe_actions(self, t: int, state: State, memory: Memory = ()) -> tuple[frozenset[int], ...]:
        """Per agent of the group, the actions it has in some safe joint action at the
        product state (the projections of :meth:`allowed`, computed on the BDD without
        enumerating it).

        Raises:
            ShieldError: ``t`` outside ``0..k-1`` or a malformed state.
        """
        self._check_t(t)
        key = (t, state, memory)
        hit = self._projections.get(key)
        if hit is None:
            ctx = self.game.ctx
            u = ctx.bdd.let(self.game.assignment(state, memory), self.tables[t])
            hit = self._projections[key] = project_actions(ctx.bdd, u, self.game)
        return hit

    def precompute(self) -> int:
        """Enumerate every reachable product state's safe actions into the lookup tables.

        Returns:
            The number of (time, state) entries.
        """
        ctx = self.game.ctx
        game = self.game
        n = 0
        for t in range(self.k):
            for val in ctx.valuations(self.reach[t], game.product_vars):
                s = tuple(tuple(val[v] for v in names) for names in game.local_vars)
                mem = tuple(int(val[v]) for v in game.monitor_vars)
                self._covers[(t, s, mem)] = True
                self.allowed(t, s, mem)
                n += 1
        return n

    def region_size(self) -> int:
        """How many product states the shield's reachable region has (all times)."""
        return self.game.ctx.count(self._region, self.game.product_vars)


def enumerate_actions(bdd: BDDManager, u: BDDNode, game: ShieldGame) -> frozenset[JointAction]:
    """The joint actions (over ``game``'s action variables) in ``u``, a table cofactored at
    a state: one cofactor per live prefix and action, no decoding of minterms."""
    # An explicit stack, not a recursive closure: a closure that refers to itself is a
    # reference cycle, and a cycle holding BDD nodes lets the garbage collector free the
    # manager before its nodes (dd.cudd then complains at shutdown).
    out: list[JointAction] = []
    bits = game.action_bits
    m = len(bits)
    false = bdd.false
    stack: list[tuple[BDDNode, JointAction]] = [] if u == false else [(u, ())]
    while stack:
        v, prefix = stack.pop()
        i = len(prefix)
        if i == m:
            out.append(prefix)
            continue
        for a, asg in bits[i].items():
            w = bdd.let(asg, v)
            if w != false:
                stack.append((w, (*prefix, a)))
    return frozenset(out)


def project_actions(bdd: BDDManager, u: BDDNode, game: ShieldGame) -> tuple[frozenset[int], ...]:
    """Per agent of ``game``, the values of its action variable in some valuation of ``u``.

    ``u`` is a set of joint actions over the game's action variables (a table
    cofactored at a state); one cofactor per (agent, action), no enumeration.
    """
    out = []
    for bits in game.action_bits:
        out.append(frozenset(a for a, asg in bits.items() if bdd.let(asg, u) != bdd.false))
    return tuple(out)
