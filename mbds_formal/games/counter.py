"""Why a game is unrealizable: an environment counter-strategy for the safety part, as a trace.

For an initial input that the system cannot answer, every initial output is
either outside the safety winning region — then the environment forces, by its
attractor layers (Bloem et al., JCSS 2012, Sect. 6), a state where the system
has no legal move, and :func:`counter_trace` prints that play — or inside it
but outside the GR(1) winning region, where the environment wins on liveness
(it meets its own goals and keeps the system from one of its goals).
"""

from __future__ import annotations

from mbds_formal.games.arena import GR1Game
from mbds_formal.games.gr1 import GR1Result
from mbds_formal.games.safety import safety_winning
from mbds_formal.symbolic.context import StateBDD, Valuation

__all__ = ["env_attractor_layers", "counter_trace"]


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


def _fmt(val: Valuation) -> str:
    return ", ".join(f"{k}={int(v) if isinstance(v, bool) else v}" for k, v in val.items()) or "-"


def counter_trace(result: GR1Result, *, max_steps: int = 20) -> str:
    """A short human-readable account of how the environment wins (empty if realizable)."""
    if result.realizable:
        return ""
    g, ctx, bdd = result.game, result.game.ctx, result.game.bdd
    lines: list[str] = ["counter-strategy (environment wins):"]
    bad = g.failing_inputs(result.winning)
    if g.init == "exists":
        lines.append("  no initial state satisfying env_init & sys_init is winning")
        return "\n".join(lines) + "\n"
    x0 = next(iter(ctx.valuations(bad, g.env_vars)), None)
    if x0 is None:
        return "\n".join(lines) + "\n"
    lines.append(f"  initial inputs: {_fmt(x0)} (no winning initial outputs)")
    answers = g.sys_init & g.state_invariant & ctx.cube(x0)
    y0 = next(iter(ctx.valuations(answers, g.sys_vars)), None)
    if y0 is None:
        lines.append("  sys_init allows no initial outputs for these inputs")
        return "\n".join(lines) + "\n"
    state = {**x0, **y0}
    safe = safety_winning(g)
    if g.holds(safe, state):
        lines.append(
            f"  from {_fmt(state)} the system can stay safe, but the environment can meet "
            "its liveness assumptions while keeping a system goal from ever holding"
        )
        return "\n".join(lines) + "\n"
    layers = env_attractor_layers(g)
    lines.append(f"  system picks {_fmt(y0)}; the environment forces a dead end:")
    for step in range(max_steps):
        n = next(k for k, u in enumerate(layers) if g.holds(u, state))
        s_cube = ctx.cube(state)
        if n == 0:
            # an input after which the system has no legal output
            stuck = g.env_rel.monolithic & s_cube & ~g.sys_rel.and_exists(bdd.true)
            xs = next(iter(ctx.valuations(stuck, g.env_vars, primed=True)))
            lines.append(f"  {step}: {_fmt(state)}  --env {_fmt(xs)}-->  system has no legal move")
            break
        target = ctx.prime(layers[n - 1])
        # inputs after which every legal output lands in a lower layer
        good_y = g.sys_rel.and_exists(~target)
        forcing = g.env_rel.monolithic & s_cube & ~good_y
        xs = next(iter(ctx.valuations(forcing, g.env_vars, primed=True)))
        outs = g.sys_rel.monolithic & s_cube & ctx.cube(xs, primed=True)
        ys = next(iter(ctx.valuations(outs, g.sys_vars, primed=True)))
        lines.append(f"  {step}: {_fmt(state)}  --env {_fmt(xs)}, sys {_fmt(ys)}-->")
        state = {**xs, **ys}
    return "\n".join(lines) + "\n"
