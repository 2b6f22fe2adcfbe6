"""Finite abstractions of multi-agent environments: the interface shields are built on.

An abstraction is a finite transition system over the agents' actions (the
paper's environment DFA ``A^e``) together with the labelling ``f: S -> L`` of
spec atoms. It is available twice, and both views must agree:

- **explicitly** — :meth:`FiniteAbstraction.successors`, the safety predicate
  and the labelling on Python tuples; the closed-loop checker
  (:func:`mbds_formal.shields.check.check_shielding`) and the explicit test
  oracles use only this view;
- **symbolically** — variables and BDD relations declared into a
  :class:`~mbds_formal.symbolic.context.SymbolicContext` for a chosen *group*
  of agents; the shield synthesis uses only this view.

States. Agents are ``0 .. n_agents-1``. The state of one agent (a
:data:`LocalState`) is the tuple of the values of its state variables, in the
order of :meth:`FiniteAbstraction.state_variables`. The state of a group of
agents (:data:`State`) is the tuple of their local states, in group order; the
state of the whole system is the state of the group ``(0, .., n-1)``. A joint
action is likewise the tuple of the group's actions.

Groups. A group's dynamics must not depend on agents outside it: an agent's
successors depend on its own local state and action only (agents interact
through the safety predicate, not through the dynamics). This is what lets a
shield watch a group in isolation (factored and dynamic shielding).

Optional: an abstraction may also offer ``controlled_invariant(ctx, group)``,
a set of states (over the state variables) from which its built-in safety
predicate can be kept forever; the shields' terminal condition then uses it
instead of solving the unbounded safety game.

Symbolic encoding contract (for :meth:`transition_relation`): state variables
in the current and in the next (primed) copy, the action variable in the
*current* copy — ``T(s, a, s')`` holds when ``s'`` is a possible successor of
``s`` under the joint action ``a``. Variable names are global (``pos3`` is
agent 3's position in every group), so spec atoms mean the same in every
group.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from typing import Protocol, TypeAlias, runtime_checkable

from mbds_formal.errors import ShieldError
from mbds_formal.ltl.ast import Domain
from mbds_formal.symbolic.backend import BDDNode
from mbds_formal.symbolic.context import StateBDD, SymbolicContext, Valuation, Value

__all__ = [
    "AgentId",
    "Action",
    "JointAction",
    "LocalState",
    "State",
    "Group",
    "Proposition",
    "VariableDecl",
    "FiniteAbstraction",
    "LocalView",
    "LocalizableAbstraction",
    "all_agents",
    "project",
    "joint_actions",
    "declare_group",
    "check_step",
    "check_proposition",
]

AgentId: TypeAlias = int
"""An agent's index, ``0 .. n_agents-1``."""
Action: TypeAlias = int
"""One agent's action, a value of its action variable."""
JointAction: TypeAlias = tuple[Action, ...]
"""The actions of a group of agents, in group order."""
LocalState: TypeAlias = tuple[Value, ...]
"""One agent's state: the values of its state variables, in declaration order."""
State: TypeAlias = tuple[LocalState, ...]
"""The state of a group of agents: their local states, in group order."""
Group: TypeAlias = tuple[AgentId, ...]
"""A group of agents (sorted, distinct)."""
Proposition: TypeAlias = str
"""A named atomic proposition of the labelling ``f: S -> L`` (``collision``, ``obstacle2``)."""
VariableDecl: TypeAlias = tuple[str, Domain]
"""A variable's global name and domain."""


@runtime_checkable
class FiniteAbstraction(Protocol):
    """A finite multi-agent transition system with a labelling of spec atoms.

    ``group`` arguments default to all agents; ``state`` and ``joint_action``
    are then over that group (see the module docstring).
    """

    @property
    def n_agents(self) -> int:
        """Number of agents."""
        ...

    # ------------------------------------------------------------ variables
    def state_variables(self, agent: AgentId) -> Sequence[VariableDecl]:
        """The agent's state variables (global names, e.g. ``pos2``) and domains."""
        ...

    def action_variable(self, agent: AgentId) -> VariableDecl:
        """The agent's action variable (global name, e.g. ``act2``) and its domain."""
        ...

    def actions(self, agent: AgentId) -> Sequence[Action]:
        """The agent's actions, in the order the shield's tie-break uses (``0`` = stay first)."""
        ...

    # ------------------------------------------------------------ explicit view
    def successors(
        self, state: State, joint_action: JointAction, group: Group | None = None
    ) -> set[State]:
        """Every state the group can be in after ``joint_action`` (non-empty; several if
        the abstraction is nondeterministic)."""
        ...

    def is_safe(self, state: State, group: Group | None = None) -> bool:
        """The built-in safety predicate on states (e.g. no collision, no obstacle)."""
        ...

    def is_safe_transition(
        self,
        state: State,
        joint_action: JointAction,
        next_state: State,
        group: Group | None = None,
    ) -> bool:
        """The built-in safety predicate on transitions (e.g. no two agents swap cells)."""
        ...

    def propositions(self, group: Group | None = None) -> Sequence[Proposition]:
        """The names of the labelling's atomic propositions for a group."""
        ...

    def label(self, state: State, group: Group | None = None) -> frozenset[Proposition]:
        """``f(s)``: the propositions that hold in ``state``."""
        ...

    def valuation(self, state: State, group: Group | None = None) -> Valuation:
        """The values of the group's state variables (what finite-domain atoms are evaluated on)."""
        ...

    def abstract(self, concrete: object) -> State:
        """The abstract state (of all agents) of a concrete environment state."""
        ...

    # ------------------------------------------------------------ symbolic view
    def declare(self, ctx: SymbolicContext, group: Group | None = None) -> None:
        """Declare the group's state and action variables in ``ctx`` (idempotent)."""
        ...

    def transition_relation(
        self, ctx: SymbolicContext, group: Group | None = None
    ) -> list[BDDNode]:
        """``T(s, a, s')`` as conjunctive parts (see the encoding contract above)."""
        ...

    def safe_states(self, ctx: SymbolicContext, group: Group | None = None) -> StateBDD:
        """:meth:`is_safe` as a BDD over the group's current state variables."""
        ...

    def safe_transitions(self, ctx: SymbolicContext, group: Group | None = None) -> list[BDDNode]:
        """:meth:`is_safe_transition` as conjunctive parts over ``s``, ``a`` (current) and
        ``s'`` (next); an empty list when every transition is safe. Small parts keep the
        shield game small: it gets one "violated" flag per part."""
        ...

    def proposition(
        self, ctx: SymbolicContext, name: Proposition, group: Group | None = None
    ) -> StateBDD:
        """One proposition of the labelling as a BDD over the group's state variables."""
        ...


class LocalView(Protocol):
    """A group's local abstraction, restricted to what the group can reach within ``k``
    steps (the paper's locality), as dynamic and factored shielding use it.

    Attributes:
        abstraction: a :class:`FiniteAbstraction` over agents ``0..m-1`` (the group, in
            order) that also compiles spec atoms over the *global* variables
            (``compile_atom(ctx, atom, group, primed=...)``).
        key: hashable; two views with equal keys have the same local game (shields may
            be cached on it).
        position: hashable; together with ``key`` it fixes the meaning of atoms that are
            not translation invariant (absolute cells).
        anchor: the local state of the group's state the view was made at.
        query_vars: the local state variables a global state fixes; the others (history
            such as a last move) are quantified out of a shield's tables.
        memory_estimate: bytes for the BDD manager of the group's game.
    """

    abstraction: FiniteAbstraction
    key: Hashable
    position: Hashable
    anchor: State
    query_vars: tuple[str, ...]
    memory_estimate: int

    def to_local(self, state: State) -> tuple | None:
        """The values of :attr:`query_vars` at a global group state, ``None`` if outside."""
        ...


@runtime_checkable
class LocalizableAbstraction(FiniteAbstraction, Protocol):
    """What dynamic shielding needs beyond :class:`FiniteAbstraction` (the gridworld
    implements it; so must the particle worlds and learned models).

    ``cluster(state, radius)``: the groups of agents within ``radius`` of each other
    under the abstraction's distance (connected components, sorted); ``radius = 2k``
    means "their k-step reachable sets can touch". ``min_cluster_radius``: the smallest
    radius at which agents of different groups cannot violate the built-in predicate
    in one step. ``local_view(group, state, k)``: the group's :class:`LocalView`.

    Optional (read by :mod:`mbds_formal.shields.local`, absent means "no"):
    ``lone_agent_free = True`` declares that a group of one agent carrying no obligation
    can take every action (the built-in predicate is pairwise: the particle worlds);
    a view's ``explicit_tables(terminal)`` may return the bounded game in closed form
    (``shields.local.ExplicitTables``) or ``None``, so that no game is synthesized (the
    particle worlds at ``k <= 2``). The gridworld offers neither.
    """

    min_cluster_radius: int

    def cluster(self, state: State, radius: int) -> list[Group]: ...

    def local_view(self, group: Group, state: State, k: int) -> LocalView: ...


# ---------------------------------------------------------------- helpers


def declare_group(
    abstraction: FiniteAbstraction, ctx: SymbolicContext, group: Group | None = None
) -> None:
    """Declare the state and action variables of ``group`` (all agents) not yet in ``ctx``."""
    agents = all_agents(abstraction) if group is None else tuple(group)
    for i in agents:
        for name, dom in [*abstraction.state_variables(i), abstraction.action_variable(i)]:
            if name not in ctx.vars:
                ctx.declare(name, dom)


def all_agents(abstraction: FiniteAbstraction) -> Group:
    """The group of every agent."""
    return tuple(range(abstraction.n_agents))


def project(state: Sequence[Hashable], group: Group, of: Group | None = None) -> tuple:
    """The entries of ``state`` (a tuple over group ``of``, default all agents) for ``group``.

    Works for states and joint actions alike.
    """
    if of is None:
        return tuple(state[i] for i in group)
    where = {a: k for k, a in enumerate(of)}
    return tuple(state[where[i]] for i in group)


def joint_actions(abstraction: FiniteAbstraction, group: Group | None = None) -> list[JointAction]:
    """Every joint action of a group, in lexicographic order of :meth:`actions`."""
    import itertools

    g = all_agents(abstraction) if group is None else group
    return [tuple(a) for a in itertools.product(*(abstraction.actions(i) for i in g))]


def check_step(state: State, joint_action: JointAction, group: Group) -> None:
    """Refuse a state or joint action whose length is not the group's.

    Raises:
        ShieldError: the lengths differ.
    """
    if len(state) != len(group) or len(joint_action) != len(group):
        raise ShieldError(
            f"state/joint action of length {len(state)}/{len(joint_action)} "
            f"for a group of {len(group)} agents"
        )


def check_proposition(name: Proposition, known: Sequence[Proposition], group: Group) -> None:
    """Refuse a proposition the abstraction does not label ``group``'s states with.

    Raises:
        ShieldError: ``name`` is not in ``known`` (the message lists them).
    """
    if name not in known:
        raise ShieldError(
            f"unknown proposition {name!r} for group {group}: expected one of {', '.join(known)}"
        )
