"""The game arena: one type for GR(1), safety and bounded-safety games.

A play alternates: in state ``s = (x, y)`` the environment picks next inputs
``x'`` with ``env_trans(s, x')``, then the system picks next outputs ``y'`` with
``sys_trans(s, x', y')`` (Mealy: the system sees ``x'``; Moore: it picks ``y'``
first). A player who cannot move loses. The system wins a play that either
respects ``env_trans`` forever and satisfies ``GF env_justice_i for all i ->
GF sys_justice_j for all j``, or on which the environment violates its
transition relation first. Justice goals and assumptions may mention primed
variables, next inputs and next outputs alike (slugs semantics); they are then
evaluated on the transition taken, ``(s, s')``.

Initial-state quantification (``init``):

- ``"forall_exists"`` (slugs' default, omega's ``\\A \\E``): for every input
  valuation allowed by ``env_init`` some output valuation allowed by
  ``sys_init`` is winning;
- ``"forall"`` (``\\A \\A``): every state of ``env_init & sys_init`` is winning;
- ``"exists"`` (``\\E \\E``): some such state is winning.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, TypeAlias

from mbds_formal.errors import GameError
from mbds_formal.ltl.ast import Const, Domain, Formula
from mbds_formal.symbolic.backend import BackendName, BDDNode
from mbds_formal.symbolic.context import StateBDD, SymbolicContext, VarOwner
from mbds_formal.symbolic.relation import PartitionedRelation

__all__ = ["GR1Game", "GameSpec", "InitMode", "build_game"]

InitMode: TypeAlias = Literal["forall_exists", "forall", "exists"]


@dataclass
class GR1Game:
    """A symbolic GR(1) arena over a :class:`SymbolicContext`.

    ``env_trans`` and ``sys_trans`` are conjunctive partitions (lists of BDDs).
    The domain invariants of the next-state copies are added by the arena
    itself, so a relation never lets a player pick a bit pattern outside the
    domain. ``goal_names`` optionally says, per ``sys_justice`` entry, where it
    was written (``file:line: text``); counter-strategy traces quote it.
    """

    ctx: SymbolicContext
    env_vars: list[str]
    sys_vars: list[str]
    env_init: BDDNode
    sys_init: BDDNode
    env_trans: list[BDDNode]
    sys_trans: list[BDDNode]
    env_justice: list[BDDNode] = field(default_factory=list)
    sys_justice: list[BDDNode] = field(default_factory=list)
    moore: bool = False
    init: InitMode = "forall_exists"
    cluster_nodes: int = 2000
    goal_names: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.validate()

    # -------------------------------------------------------------- checks
    def validate(self) -> None:
        """Raise GameError if a constraint mentions bits it may not."""
        ctx = self.ctx
        known = set(ctx.vars)
        for n in self.env_vars + self.sys_vars:
            if n not in known:
                raise GameError(f"unknown variable {n}")
        if set(self.env_vars) & set(self.sys_vars):
            raise GameError("a variable cannot belong to both players")
        if self.goal_names and len(self.goal_names) != len(self.sys_justice):
            raise GameError(
                f"{len(self.goal_names)} goal names for {len(self.sys_justice)} system goals"
            )
        x, y = set(ctx.bits(self.env_vars)), set(ctx.bits(self.sys_vars))
        xp, yp = (
            set(ctx.bits(self.env_vars, primed=True)),
            set(ctx.bits(self.sys_vars, primed=True)),
        )
        allbits = x | y | xp | yp
        checks: list[tuple[str, BDDNode, set[str]]] = [
            ("env_init", self.env_init, x | y),
            ("sys_init", self.sys_init, x | y),
        ]
        checks += [("env_trans", u, x | y | xp) for u in self.env_trans]
        checks += [("sys_trans", u, allbits) for u in self.sys_trans]
        checks += [("env_justice", u, allbits) for u in self.env_justice]
        checks += [("sys_justice", u, allbits) for u in self.sys_justice]
        for what, u, allowed in checks:
            extra = set(ctx.bdd.support(u)) - allowed
            if extra:
                raise GameError(f"{what} mentions bits it may not: {', '.join(sorted(extra))}")

    # ------------------------------------------------------------ derived
    @property
    def bdd(self):  # noqa: ANN201 - the manager of the context
        return self.ctx.bdd

    @cached_property
    def state_invariant(self) -> StateBDD:
        """Valid states: every variable inside its domain."""
        return self.ctx.invariant(self.env_vars + self.sys_vars)

    @cached_property
    def goals(self) -> list[BDDNode]:
        """System justice goals (``[true]`` when there are none, as slugs does)."""
        return list(self.sys_justice) or [self.bdd.true]

    @cached_property
    def assumptions(self) -> list[BDDNode]:
        """Environment justice assumptions (``[true]`` when there are none)."""
        return list(self.env_justice) or [self.bdd.true]

    @cached_property
    def env_rel(self) -> PartitionedRelation:
        """``env_trans`` with the next-input invariant, quantifying the next inputs."""
        ctx = self.ctx
        parts = [*self.env_trans, ctx.invariant(self.env_vars, primed=True)]
        return PartitionedRelation(
            self.bdd, parts, ctx.bits(self.env_vars, primed=True), max_nodes=self.cluster_nodes
        )

    @cached_property
    def sys_rel(self) -> PartitionedRelation:
        """``sys_trans`` with the next-output invariant, quantifying the next outputs."""
        ctx = self.ctx
        parts = [*self.sys_trans, ctx.invariant(self.sys_vars, primed=True)]
        return PartitionedRelation(
            self.bdd, parts, ctx.bits(self.sys_vars, primed=True), max_nodes=self.cluster_nodes
        )

    # ------------------------------------------------------------ operators
    def cpre(self, target: BDDNode) -> StateBDD:
        """Controllable predecessor of a transition set ``target`` (over current and next bits).

        Mealy: ``\\A x'. env_trans -> \\E y'. sys_trans & target``;
        Moore: ``\\E y'. \\A x'. env_trans -> sys_trans & target``. Result within valid states.
        """
        if not self.moore:
            e = self.sys_rel.and_exists(target)
            return self.state_invariant & ~self.env_rel.and_exists(~e)
        bdd = self.bdd
        inner = self.sys_rel.monolithic & target
        u = bdd.forall(self.env_rel.qvars, ~self.env_rel.monolithic | inner)
        return self.state_invariant & bdd.exist(self.sys_rel.qvars, u)

    def cpre_states(self, states: StateBDD) -> StateBDD:
        """Controllable predecessor of a set of states."""
        return self.cpre(self.ctx.prime(states))

    def upre(self, target: BDDNode) -> StateBDD:
        """Environment-forcing predecessor (dual of :meth:`cpre`): env can force ``target``."""
        return self.state_invariant & ~self.cpre(~target)

    def initial_ok(self, winning: StateBDD) -> bool:
        """Whether ``winning`` satisfies the arena's initial-state quantification."""
        bdd, ctx = self.bdd, self.ctx
        inv = self.state_invariant
        theta = self.env_init & self.sys_init & inv
        if self.init == "forall":
            return (theta & ~winning) == bdd.false
        if self.init == "exists":
            return (theta & winning) != bdd.false
        ok_y = ctx.exist(self.sys_vars, self.sys_init & winning & inv)
        env = self.env_init & ctx.invariant(self.env_vars)
        bad = env & ~ok_y
        return bad == bdd.false

    def failing_inputs(self, winning: StateBDD) -> BDDNode:
        """Initial states (env part) for which the system has no winning initial answer."""
        ctx = self.ctx
        inv = self.state_invariant
        if self.init == "forall":
            return self.env_init & self.sys_init & inv & ~winning
        ok_y = ctx.exist(self.sys_vars, self.sys_init & winning & inv)
        return self.env_init & ctx.invariant(self.env_vars) & ~ok_y

    def holds(self, u: BDDNode, cur: dict, nxt: dict | None = None) -> bool:
        """Evaluate ``u`` at a concrete state (and next state)."""
        ctx = self.ctx
        a: dict[str, bool] = {}
        for vals, primed in ((cur, False), (nxt or {}, True)):
            for n, val in vals.items():
                v = ctx.vars[n]
                code = v.encode(val)
                for k, b in enumerate(v.pbits if primed else v.bits):
                    a[b] = bool((code >> k) & 1)
        supp = self.bdd.support(u)
        missing = [b for b in supp if b not in a]
        if missing:
            raise GameError(f"evaluation needs values for {', '.join(sorted(missing))}")
        r = self.bdd.let({b: a[b] for b in supp}, u) if supp else u
        return bool(r == self.bdd.true)


# ---------------------------------------------------------------- AST-level specs


@dataclass
class GameSpec:
    """A game written with AST formulas (the input of both the symbolic and explicit solvers).

    ``variables`` lists ``(name, domain, owner)`` in the order they are declared
    (current and next bits interleaved). Transition formulas refer to next
    values with ``X`` or with names ending in ``'``.
    """

    variables: Sequence[tuple[str, Domain, VarOwner]]
    env_init: Formula = Const(True)
    sys_init: Formula = Const(True)
    env_trans: Sequence[Formula] = ()
    sys_trans: Sequence[Formula] = ()
    env_justice: Sequence[Formula] = ()
    sys_justice: Sequence[Formula] = ()
    moore: bool = False
    init: InitMode = "forall_exists"


def build_game(
    spec: GameSpec, backend: BackendName | None = None, *, ctx: SymbolicContext | None = None
) -> GR1Game:
    """Compile a :class:`GameSpec` to a :class:`GR1Game` (a fresh context unless ``ctx``)."""
    ctx = ctx if ctx is not None else SymbolicContext(backend)
    for name, dom, owner in spec.variables:
        if owner not in ("env", "sys"):
            raise GameError(f"owner of {name} must be env or sys, not {owner!r}")
        ctx.declare(name, dom, owner)
    env = [n for n, _, o in spec.variables if o == "env"]
    sys_ = [n for n, _, o in spec.variables if o == "sys"]
    c = ctx.compile
    return GR1Game(
        ctx,
        env,
        sys_,
        env_init=c(spec.env_init),
        sys_init=c(spec.sys_init),
        env_trans=[c(f) for f in spec.env_trans],
        sys_trans=[c(f) for f in spec.sys_trans],
        env_justice=[c(f) for f in spec.env_justice],
        sys_justice=[c(f) for f in spec.sys_justice],
        moore=spec.moore,
        init=spec.init,
    )
