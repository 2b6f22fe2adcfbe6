"""Why a game is unrealizable: the environment's counter-strategy, and a trace of it.

The environment wins exactly outside the system's GR(1) winning region. Negating
the solver's fixpoint (:mod:`mbds_formal.games.gr1`), with the
environment-forcing predecessor ``upre(T) = !cpre(!T)`` (the environment picks
the next inputs so that every legal answer of the system lands in ``T``; where
the system has no legal answer ``T`` holds vacuously), gives its winning region

    W = mu W. \\/_j nu V. /\\_i mu U. upre((!J^s_j | W') & V' & (J^e_i | U'))

(Könighofer, Hofferek & Bloem, "Debugging formal specifications using simple
counterstrategies", FMCAD 2009; Maoz & Sa'ar, "Counter play-out", 2013), over
transitions so that goals and assumptions may mention primed variables.
:func:`env_winning_layers` keeps its iterates: the ``W`` layers ``W_0 = false
⊆ W_1 ⊆ ...``, and in layer ``k`` for each system goal ``j`` the greatest
fixpoint ``V_{k,j}`` and for each environment assumption ``i`` the ``U``
iterates ``U^1 ⊆ U^2 ⊆ ...``.

The :class:`CounterStrategy` has memory ``(j, i)``: the system goal it blocks
and the assumption it heads for. In ``V_{k,j} \\ W_k`` at ``U``-rank ``r`` it
picks next inputs such that every legal answer either drops into ``W_k``, or
falsifies goal ``j``, stays in ``V_{k,j}`` and satisfies assumption ``i`` (then
``i`` moves on) or reaches ``U^r``. The ``W`` rank never grows and drops only
finitely often, so a play eventually stays in one layer, where goal ``j``
never holds and every assumption holds infinitely often, unless the system is
left without a legal move first. In Moore games the system commits to its
outputs first and the environment answers them.

:func:`counter_trace` plays the counter-strategy against the system's first
legal move and prints the play, up to a dead end of the system or a repeated
(state, memory), a loop on which the blocked goal never holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TypeAlias

from mbds_formal.errors import GameError
from mbds_formal.games.arena import GR1Game
from mbds_formal.games.gr1 import GR1Result
from mbds_formal.symbolic.backend import BDDNode
from mbds_formal.symbolic.context import StateBDD, Valuation

__all__ = [
    "EnvLayer",
    "CounterStrategy",
    "Memory",
    "env_winning_layers",
    "env_winning_region",
    "extract_counter_strategy",
    "env_attractor_layers",
    "counter_trace",
]

Memory: TypeAlias = tuple[int, int]
"""The counter-strategy's memory ``(j, i)``: blocked system goal, pursued environment assumption."""


@dataclass
class EnvLayer:
    """Layer ``k`` of the environment's least fixpoint ``W``.

    Attributes:
        below: ``W_k``, the states won by the lower layers.
        region: ``W_{k+1}``, the union of ``vs`` (it contains ``below``).
        vs: per system goal ``j`` the greatest fixpoint ``V_{k,j}``: states from
            which the environment can keep goal ``j`` from holding, unless the
            play drops into ``below``, while meeting all its assumptions.
        us: ``us[j][i]`` the iterates ``U^1 ⊆ U^2 ⊆ ... ⊆ U^R`` (``U^0 = false``
            is not stored) of the least fixpoint of assumption ``i`` computed
            with ``V = vs[j]``; the last one contains ``vs[j]``.
    """

    below: StateBDD
    region: StateBDD
    vs: list[StateBDD]
    us: list[list[list[StateBDD]]]


def _target(
    game: GR1Game, keep: BDDNode, vnext: BDDNode, assum: BDDNode, prev: StateBDD | None
) -> BDDNode:
    """``(!J^s_j | W_k') & V' & (J^e_i | U')`` with ``keep = !J^s_j | W_k'``, ``vnext = V'``."""
    reach = assum if prev is None else assum | game.ctx.prime(prev)
    return keep & vnext & reach


def _u_iterates(game: GR1Game, keep: BDDNode, vnext: BDDNode, assum: BDDNode) -> list[StateBDD]:
    """``U^1, U^2, ...`` of ``mu U. upre(keep & vnext & (assum | U'))`` up to the fixpoint."""
    out: list[StateBDD] = []
    u: StateBDD | None = None
    while True:
        un = game.upre(_target(game, keep, vnext, assum, u))
        if u is not None and un == u:
            return out
        if u is None and un == game.bdd.false:
            return out
        out.append(un)
        u = un


def env_winning_layers(game: GR1Game, *, region: StateBDD | None = None) -> list[EnvLayer]:
    """The layers of ``W = mu W. \\/_j nu V. /\\_i mu U. upre((!J^s_j | W') & V' & (J^e_i | U'))``.

    The environment's winning region is the ``region`` of the last layer
    (``false`` when there are no layers); it is the complement, within the
    state invariant, of the system's GR(1) winning region.

    Args:
        game: the arena (Mealy or Moore).
        region: the environment's winning region when it is already known (the
            complement of a *complete* GR(1) winning region): the ``V`` fixpoints
            then start from it and the ``W`` iteration stops when it is reached.
            The layers are the same; a wrong ``region`` gives wrong layers.
    """
    bdd, ctx = game.bdd, game.ctx
    inv = game.state_invariant
    top = inv if region is None else region & inv
    layers: list[EnvLayer] = []
    below = bdd.false
    while not (region is not None and below == top):
        below_next = ctx.prime(below)
        vs: list[StateBDD] = []
        us: list[list[list[StateBDD]]] = []
        for goal in game.goals:
            keep = ~goal | below_next
            v = top
            while True:
                vnext = ctx.prime(v)
                its = [_u_iterates(game, keep, vnext, a) for a in game.assumptions]
                vn = top
                for it in its:
                    vn &= it[-1] if it else bdd.false
                if vn == v:
                    break
                v = vn
            vs.append(v)
            us.append(its)
        reg = bdd.false
        for v in vs:
            reg |= v
        if reg == below:
            break
        layers.append(EnvLayer(below, reg, vs, us))
        below = reg
    return layers


def env_winning_region(game: GR1Game) -> StateBDD:
    """The states from which the environment wins (by :func:`env_winning_layers`)."""
    layers = env_winning_layers(game)
    return layers[-1].region if layers else game.bdd.false


@dataclass
class CounterStrategy:
    """The environment's winning strategy, with memory ``(j, i)`` (see the module docstring).

    The ``W`` rank (the layer) is a function of the state. ``relations[j][i]``
    are the moves allowed with memory ``(j, i)``: over ``(x, y, x')`` in Mealy
    games, over ``(x, y, y', x')`` in Moore games (the environment sees the
    outputs the system committed to); empty at states where the memory does
    not apply (outside ``V_{k,j}`` of the state's layer ``k``).
    """

    game: GR1Game
    winning: StateBDD
    layers: list[EnvLayer]

    # ------------------------------------------------------------ memory
    def rank(self, state: Valuation) -> int:
        """The ``W`` layer of ``state``.

        Raises:
            GameError: ``state`` is not in the environment's winning region.
        """
        for k, lay in enumerate(self.layers):
            if self.game.holds(lay.region, state):
                return k
        raise GameError(f"{_fmt(state)} is not in the environment's winning region")

    def initial_memory(self, state: Valuation) -> Memory:
        """The memory to start with in ``state``: the first goal its layer blocks."""
        lay = self.layers[self.rank(state)]
        j = next(j for j, v in enumerate(lay.vs) if self.game.holds(v, state))
        return (j, 0)

    def next_memory(self, memory: Memory, state: Valuation, nxt: Valuation) -> Memory:
        """The memory after the transition ``state -> nxt``.

        A drop to a lower ``W`` layer starts over there; otherwise the pursued
        assumption moves on when the transition satisfies it.
        """
        if self.rank(nxt) < self.rank(state):
            return self.initial_memory(nxt)
        j, i = memory
        assums = self.game.assumptions
        if self.game.holds(assums[i], state, nxt):
            i = (i + 1) % len(assums)
        return (j, i)

    # ------------------------------------------------------------ moves
    def _moves(self, target: BDDNode, where: BDDNode) -> BDDNode:
        """Moves at ``where`` that force ``target``: Mealy over ``x'``, Moore over ``y', x'``."""
        g = self.game
        env = g.env_rel.monolithic & where
        if not g.moore:
            return env & ~g.sys_rel.and_exists(~target & where)
        return env & (~g.sys_rel.monolithic | target)

    def target(self, memory: Memory, state: Valuation) -> BDDNode:
        """The transitions the environment forces from ``state`` with ``memory``.

        Raises:
            GameError: the memory does not apply at ``state``.
        """
        g = self.game
        j, i = memory
        lay = self.layers[self.rank(state)]
        if not g.holds(lay.vs[j], state):
            raise GameError(f"memory {memory} does not apply at {_fmt(state)}")
        us = lay.us[j][i]
        r = next(r for r, u in enumerate(us) if g.holds(u, state))
        keep = ~g.goals[j] | g.ctx.prime(lay.below)
        return _target(g, keep, g.ctx.prime(lay.vs[j]), g.assumptions[i], us[r - 1] if r else None)

    def input_set(
        self, memory: Memory, state: Valuation, outputs: Valuation | None = None
    ) -> BDDNode:
        """The next inputs the strategy allows, as a BDD over ``x'`` (Moore: after ``outputs``)."""
        g, ctx = self.game, self.game.ctx
        where = ctx.cube(state)
        if g.moore:
            if outputs is None:
                raise GameError("in a Moore game the environment answers the system's outputs")
            where &= ctx.cube(outputs, primed=True)
        return ctx.exist(g.sys_vars, self._moves(self.target(memory, state), where), primed=True)

    def inputs(
        self, memory: Memory, state: Valuation, outputs: Valuation | None = None
    ) -> list[Valuation]:
        """Every next input valuation the strategy allows (Moore: answering ``outputs``)."""
        g = self.game
        u = self.input_set(memory, state, outputs)
        return list(g.ctx.valuations(u, g.env_vars, primed=True))

    def sys_moves(self, state: Valuation, inputs: Valuation) -> list[Valuation]:
        """The system's legal next outputs after ``inputs`` (empty: a dead end)."""
        g, ctx = self.game, self.game.ctx
        u = g.sys_rel.monolithic & ctx.cube(state) & ctx.cube(inputs, primed=True)
        return list(ctx.valuations(u, g.sys_vars, primed=True))

    @cached_property
    def relations(self) -> list[list[BDDNode]]:
        """``relations[j][i]``: the moves with memory ``(j, i)`` at every state where it applies."""
        g, ctx, bdd = self.game, self.game.ctx, self.game.bdd
        rels = [[bdd.false for _ in g.assumptions] for _ in g.goals]
        for lay in self.layers:
            keep_base = ctx.prime(lay.below)
            for j, v in enumerate(lay.vs):
                base = v & ~lay.below
                if base == bdd.false:
                    continue
                keep, vnext = ~g.goals[j] | keep_base, ctx.prime(v)
                for i, us in enumerate(lay.us[j]):
                    prev: StateBDD | None = None
                    for u in us:
                        here = base & u if prev is None else base & u & ~prev
                        if here != bdd.false:
                            t = _target(g, keep, vnext, g.assumptions[i], prev)
                            rels[j][i] |= self._moves(t, here)
                        prev = u
        return rels


def extract_counter_strategy(result: GR1Result) -> CounterStrategy:
    """The environment's counter-strategy of a solved game (from every state it wins).

    A complete result bounds the fixpoints by the complement of its winning
    region; an incomplete one (early unrealizability detection) is recomputed.
    """
    g = result.game
    inv = g.state_invariant
    region = inv & ~result.winning if result.complete else None
    layers = env_winning_layers(g, region=region)
    winning = layers[-1].region if layers else g.bdd.false
    return CounterStrategy(g, winning, layers)


def env_attractor_layers(game: GR1Game) -> list[StateBDD]:
    """``B_0``: states where some legal input leaves the system without a legal move;
    ``B_{n+1} = B_n | upre(B_n)``. Their union is the complement of the safety region."""
    inv = game.state_invariant
    b = inv & ~game.cpre(game.bdd.true)
    layers = [b]
    while True:
        nb = b | game.upre(game.ctx.prime(b))
        if nb == b:
            return layers
        layers.append(nb)
        b = nb


# ---------------------------------------------------------------- the trace


def _fmt(val: Valuation) -> str:
    return ", ".join(f"{k}={int(v) if isinstance(v, bool) else v}" for k, v in val.items()) or "-"


def _first(cs: CounterStrategy, u: BDDNode, names: list[str], *, primed: bool) -> Valuation | None:
    return next(iter(cs.game.ctx.valuations(u, names, primed=primed)), None)


def _initial_state(result: GR1Result, cs: CounterStrategy, lines: list[str]) -> Valuation | None:
    """Pick a losing initial state and describe it; ``None`` when there is none to play from."""
    g, ctx = result.game, result.game.ctx
    inv = g.state_invariant
    sys_win = inv & ~cs.winning
    theta = g.env_init & g.sys_init & inv
    if g.init == "exists":
        lines.append("  no initial state satisfying env_init & sys_init is winning")
        s0 = _first(cs, theta, g.env_vars + g.sys_vars, primed=False)
        if s0 is None:
            lines.append("  (env_init & sys_init is empty)")
        else:
            lines.append(f"  e.g. the initial state {_fmt(s0)}:")
        return s0
    if g.init == "forall":
        s0 = _first(cs, theta & ~sys_win, g.env_vars + g.sys_vars, primed=False)
        if s0 is not None:
            lines.append(f"  initial state: {_fmt(s0)} (not winning for the system)")
        return s0
    bad = g.failing_inputs(sys_win)
    x0 = _first(cs, bad, g.env_vars, primed=False)
    if x0 is None:
        return None
    lines.append(f"  initial inputs: {_fmt(x0)} (no winning initial outputs)")
    y0 = _first(cs, g.sys_init & inv & ctx.cube(x0), g.sys_vars, primed=False)
    if y0 is None:
        lines.append("  sys_init allows no initial outputs for these inputs")
        return None
    lines.append(f"  system picks {_fmt(y0)}")
    return {**x0, **y0}


def _moore_outputs(cs: CounterStrategy, state: Valuation) -> Valuation:
    """The system's first output that every legal input allows (else the first allowed by some)."""
    g, ctx, bdd = cs.game, cs.game.ctx, cs.game.bdd
    here = ctx.cube(state)
    env, sys_ = g.env_rel.monolithic & here, g.sys_rel.monolithic & here
    for u in (bdd.forall(g.env_rel.qvars, ~env | sys_), bdd.exist(g.env_rel.qvars, env & sys_)):
        y = _first(cs, u & here, g.sys_vars, primed=True)
        if y is not None:
            return y
    y = _first(cs, bdd.true, g.sys_vars, primed=True)
    assert y is not None  # every domain has a value
    return y


def counter_trace(result: GR1Result, *, max_steps: int = 20, wide: int = 6) -> str:
    """A short human-readable account of how the environment wins (empty if realizable).

    From a losing initial state, the environment plays its
    :class:`CounterStrategy` (preferring moves that leave the system without a
    legal answer) and the system its first legal move. The play is printed
    step by step until the system has no legal move, or until a (state,
    memory) pair repeats: a loop on which the blocked system goal never holds
    and every environment assumption holds, which the environment can repeat
    forever. After ``max_steps`` steps the trace is cut. Games with more than
    ``wide`` variables are printed compactly: the first state in full, then
    each move with only the variables that change.
    """
    if result.realizable:
        return ""
    g, ctx = result.game, result.game.ctx
    cs = extract_counter_strategy(result)
    lines: list[str] = ["counter-strategy (environment wins):"]
    state = _initial_state(result, cs, lines)
    if state is None:
        return "\n".join(lines) + "\n"
    names = g.env_vars + g.sys_vars
    compact = len(names) > wide
    has_goals, has_assums = bool(g.sys_justice), bool(g.env_justice)
    mem = cs.initial_memory(state)
    how = "the system answers with its first legal move"
    if compact:
        how += " (moves list only the variables that change)"
    lines.append(
        f"  the environment blocks {_goal_label(g, mem[0])}; {how}:"
        if has_goals
        else f"  the environment forces a dead end; {how}:"
    )

    def at(step: int, state: Valuation) -> str:
        return f"  {step}: " if compact and step else f"  {step}: {_fmt(state)}  "

    def show(state: Valuation, part: Valuation) -> str:
        if compact:
            part = {k: v for k, v in part.items() if state[k] != v}
            return _fmt(part) if part else "(no change)"
        return _fmt(part)

    seen: dict[tuple, int] = {}
    trans: list[tuple[Valuation, Valuation, Memory]] = []
    for step in range(max_steps + 1):
        key = (tuple(state[n] for n in names), mem)
        if key in seen:
            lines.append(at(step, state) + _loop_text(cs, step, seen[key], trans))
            break
        if step == max_steps:
            lines.append(at(step, state) + f"... (cut after {max_steps} steps)")
            break
        seen[key] = step
        here = ctx.cube(state)
        if not g.moore:
            allowed = cs.input_set(mem, state)
            stuck = allowed & ~g.sys_rel.and_exists(here)
            xs = _first(cs, stuck, g.env_vars, primed=True)
            if xs is not None:
                lines.append(
                    at(step, state) + f"--env {show(state, xs)}-->  system has no legal move"
                )
                break
            xs = _first(cs, allowed, g.env_vars, primed=True)
            if xs is None:
                raise GameError(f"counter-strategy has no move at {_fmt(state)}")
            ys = cs.sys_moves(state, xs)[0]
            move = f"--env {show(state, xs)}, sys {show(state, ys)}-->"
        else:
            ys = _moore_outputs(cs, state)
            allowed = cs.input_set(mem, state, ys)
            illegal = allowed & ~ctx.exist(
                g.sys_vars, g.sys_rel.monolithic & ctx.cube(ys, primed=True) & here, primed=True
            )
            xs = _first(cs, illegal, g.env_vars, primed=True)
            if xs is not None:
                lines.append(
                    at(step, state) + f"--sys {show(state, ys)}, env {show(state, xs)}-->  "
                    "system has no legal move (these outputs are not allowed after these inputs)"
                )
                break
            xs = _first(cs, allowed, g.env_vars, primed=True)
            if xs is None:
                raise GameError(f"counter-strategy has no move at {_fmt(state)}")
            move = f"--sys {show(state, ys)}, env {show(state, xs)}-->"
        nxt = {**xs, **ys}
        new = cs.next_memory(mem, state, nxt)
        note = ""
        if cs.rank(nxt) < cs.rank(state):
            if has_goals:
                note = f"  (a lower layer: now blocking {_goal_label(g, new[0])})"
        elif has_assums and new[1] != mem[1]:
            note = f"  (environment assumption {mem[1]} met)"
        lines.append(at(step, state) + move + note)
        trans.append((state, nxt, mem))
        state, mem = nxt, new
    return "\n".join(lines) + "\n"


def _goal_label(g: GR1Game, j: int) -> str:
    """``system goal j``, with where it was written when the reader recorded it."""
    return f"system goal {j} ({g.goal_names[j]})" if j < len(g.goal_names) else f"system goal {j}"


def _loop_text(
    cs: CounterStrategy, step: int, start: int, trans: list[tuple[Valuation, Valuation, Memory]]
) -> str:
    """Describe the loop ``trans[start:]`` that closes at ``step`` (and check what it claims)."""
    g = cs.game
    loop = trans[start:]
    j = loop[0][2][0]
    if any(g.holds(g.goals[j], s, t) for s, t, _ in loop):
        raise GameError(f"counter-strategy loop satisfies system goal {j}")
    missed = [
        i for i, a in enumerate(g.assumptions) if not any(g.holds(a, s, t) for s, t, _ in loop)
    ]
    if missed:
        raise GameError(f"counter-strategy loop misses environment assumption {missed[0]}")
    span = f"step {start} repeats" if start == step - 1 else f"steps {start}..{step - 1} repeat"
    assums = (
        "every environment assumption holds on it"
        if g.env_justice
        else "the environment has no liveness assumptions"
    )
    return (
        f"back at step {start}: {span} forever; system goal {j} never holds on the loop, {assums}"
    )
