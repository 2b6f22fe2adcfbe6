"""GR(1) games by the three nested fixpoints.

The winning region of ``/\\_i GF J^e_i -> /\\_j GF J^s_j`` is

    nu Z. /\\_j mu Y. \\/_i nu X. cpre((J^s_j & Z') | Y' | (!J^e_i & X'))

(Piterman, Pnueli & Sa'ar 2006; Bloem et al., "Synthesis of Reactive(1)
Designs", JCSS 2012, Sect. 4), written over transitions as slugs does so that
goals may mention primed variables. Heuristics (Firman, Maoz & Ringert 2020):

- *sequential Z update and early fixpoint detection*: ``Z`` is replaced by each
  ``Y_j`` as soon as it is computed, and the outer loop stops as soon as ``m``
  consecutive goals leave ``Z`` unchanged (no full confirming round);
- *fixpoint recycling*: every inner ``X`` greatest fixpoint starts from its
  value in the previous outer iteration (memoised per goal, ``Y`` index and
  assumption) instead of from ``Z``, which is sound because ``Z`` and the ``Y``
  iterates only shrink from one outer iteration to the next;
- *early unrealizability detection* (optional): the outer loop stops as soon
  as ``Z`` violates the initial condition;
- *simultaneous conjunction and abstraction* with partitioned relations, and
  the per-``Y``-iteration term ``\\E y'. sys_trans & (goal | Y')`` computed once
  and shared by all ``X`` iterations;
- *memoised cpre* (JTLV form): within one goal pass the controllable
  predecessor of a state set is computed once per distinct set.

The ``Y``/``X`` layers of the final iteration are kept: they are what
:mod:`mbds_formal.games.strategy` builds the strategy from.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from mbds_formal.games.arena import GR1Game
from mbds_formal.symbolic.backend import BDDNode, backend_name, peak_nodes
from mbds_formal.symbolic.context import StateBDD

__all__ = ["GR1Result", "solve_gr1", "Layer"]


@dataclass
class Layer:
    """One ``Y`` iterate of goal ``j``: the ``Y`` it started from and the ``X`` per assumption."""

    y: StateBDD
    xs: list[StateBDD]


@dataclass
class GR1Result:
    """The outcome of :func:`solve_gr1`.

    Attributes:
        game: the game solved.
        winning: the winning region (exact when ``complete``).
        realizable: the verdict under the game's initial-state quantification.
        complete: ``False`` when early unrealizability detection stopped the
            outer fixpoint before convergence (``winning`` is then a superset).
        layers: per goal ``j`` the ``Y`` layers of the final iteration.
        stats: iteration counts, seconds, peak BDD nodes.
    """

    game: GR1Game
    winning: StateBDD
    realizable: bool
    complete: bool
    layers: list[list[Layer]] = field(default_factory=list)
    stats: dict[str, float | int | None] = field(default_factory=dict)


def solve_gr1(
    game: GR1Game,
    *,
    recycle: bool = True,
    early_unrealizable: bool = False,
    reorder: str = "auto",
) -> GR1Result:
    """Solve a GR(1) game: winning region, verdict, and the layers a strategy needs.

    Args:
        game: the arena.
        recycle: start inner fixpoints from their memoised previous values.
        early_unrealizable: stop as soon as the initial condition fails (the
            winning region is then not exact; ``complete`` is ``False``).
        reorder: ``"never"``, ``"first"`` (dynamic reordering during the first
            outer iteration only), ``"always"``, or ``"auto"``: ``"first"`` on
            dd.cudd, ``"never"`` on dd.autoref (which cannot reorder dynamically).
    """
    t0 = time.perf_counter()
    bdd, ctx = game.bdd, game.ctx
    if reorder == "auto":
        reorder = "first" if backend_name(bdd) == "cudd" else "never"
    if reorder in ("first", "always") and not bdd.configure()["reordering"]:
        # left as it is where it is already on (and so its method, which
        # mbds_formal.bench.cudd_ctl may have chosen for a measurement)
        bdd.configure(reordering=True)
    # The relations are clustered here, while sifting is on, so that the
    # first orders are chosen around them and not around the first iterates.
    game.env_rel, game.sys_rel  # noqa: B018 - cached properties, built for their effect
    inv = game.state_invariant
    goals, assums = game.goals, game.assumptions
    not_assums = [~a for a in assums]
    m = len(goals)
    # With goals and assumptions over current states only, cpre distributes into
    # X = nu X. (goal & cpre(Z)) | cpre(Y) | (!J & cpre(X)) (the JTLV / omega form):
    # smaller operands per step, same winning region and usable layers.
    nxt = set(ctx.bits(game.env_vars + game.sys_vars, primed=True))
    state_goals = not game.moore and not any(set(bdd.support(u)) & nxt for u in [*goals, *assums])
    # cpre of a state set, memoised by its node within one goal pass: the same
    # sets recur (cpre(z) for live_s and the first X iterate, X iterates that
    # several assumptions or Y iterations share; 40% of the calls on
    # synt15_20 and jcss12_4 repeat one); canonicity makes the node a sound
    # key. The memo is cleared per pass: keeping the sets alive longer makes
    # dynamic reordering slower than the hits save.
    cpre_memo: dict[BDDNode, StateBDD] = {}

    def cpre_of(states: StateBDD) -> StateBDD:
        r = cpre_memo.get(states)
        if r is None:
            r = cpre_memo[states] = game.cpre(ctx.prime(states))
        return r

    z = inv
    memo: dict[tuple[int, int, int], StateBDD] = {}
    last_r: dict[int, int] = {}
    layers: list[list[Layer]] = [[] for _ in range(m)]
    unchanged = 0
    j = 0
    n_goal_passes = 0
    n_x_iters = 0
    complete = True
    while unchanged < m:
        cpre_memo.clear()
        zp = ctx.prime(z)
        live = goals[j] & zp
        if state_goals:
            live_s = goals[j] & cpre_of(z)
        y = bdd.false
        r = 0
        lay: list[Layer] = []
        while True:
            start = live | ctx.prime(y) if y != bdd.false else live
            if state_goals:
                # cpre(false) is not empty where the environment has no legal move,
                # so it is computed even while y is still false
                start_s = live_s | cpre_of(y)
                a = None
            else:
                a = game.sys_rel.and_exists(start) if not game.moore else None
            ynew = y
            xs: list[StateBDD] = []
            for i, nj in enumerate(not_assums):
                if recycle and j in last_r:
                    x = z & memo[(j, min(r, last_r[j]), i)]
                else:
                    x = z
                while True:
                    n_x_iters += 1
                    if state_goals:
                        x_next = (start_s | (nj & cpre_of(x))) & z
                    else:
                        x_next = _x_step(game, a, start, nj, x) & z
                    if x_next == x:
                        break
                    x = x_next
                xs.append(x)
                ynew = ynew | x
            lay.append(Layer(y, xs))
            if ynew == y:
                break
            y = ynew
            r += 1
        layers[j] = lay
        for rr, layer in enumerate(lay):
            for i, x in enumerate(layer.xs):
                memo[(j, rr, i)] = x
        last_r[j] = len(lay) - 1
        n_goal_passes += 1
        if y == z:
            unchanged += 1
        else:
            unchanged = 0
            z = y
            if early_unrealizable and not game.initial_ok(z):
                complete = False
                break
        if reorder == "first" and n_goal_passes == m:
            bdd.configure(reordering=False)
        j = (j + 1) % m
    if reorder != "never":
        bdd.configure(reordering=False)
    realizable = game.initial_ok(z) if complete else False
    stats: dict[str, float | int | None] = {
        "seconds": time.perf_counter() - t0,
        "goal_passes": n_goal_passes,
        "x_iterations": n_x_iters,
        "peak_nodes": peak_nodes(bdd),
    }
    return GR1Result(game, z, realizable, complete, layers, stats)


def _x_step(
    game: GR1Game, a: BDDNode | None, start: BDDNode, not_j: BDDNode, x: StateBDD
) -> StateBDD:
    """One application of the X-operator: ``cpre(start | (!J^e_i & X'))``."""
    ctx = game.ctx
    if a is None:  # Moore: no sharing of the start term
        return game.cpre(start | (not_j & ctx.prime(x)))
    b = game.sys_rel.and_exists(not_j & ctx.prime(x))
    return game.state_invariant & ~game.env_rel.and_exists(~(a | b))
