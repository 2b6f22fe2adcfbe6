"""Closed-loop runs on the particle worlds: scripted proposals, a scheme (or none), and
collisions counted by the environment's own physics.

This is what ``mbds simulate --env spread|adversary`` runs and what the particle
tests and ``mbds bench mpe`` measure. Each step the proposer gives a joint action,
the scheme (a shield over the env's :class:`~mbds_formal.envs.particle_abstraction.
ParticleAbstraction`, the CBF filter, or none) turns it into the executed one, the
env steps mpe2's world, and the env counts the pairs of agents nearer than the sum
of their radii (``env.collisions()``): the physics, not the shield, says whether the
run was safe.

Proposals (:data:`PARTICLE_PROPOSALS`):

- ``random``: every agent draws an action uniformly (the brake included);
- ``adversarial``: every agent accelerates at full power toward the nearest other
  agent (the action whose direction is closest to the bearing), never braking:
  the agents are driven at each other at full speed.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mbds_formal.envs.abstraction import JointAction
from mbds_formal.errors import ShieldError
from mbds_formal.shields.interface import Shielding, supports

__all__ = [
    "PARTICLE_PROPOSALS",
    "ParticleProposer",
    "make_particle_proposer",
    "ParticleRun",
    "particle_loop",
    "runs",
]

PARTICLE_PROPOSALS = ("random", "adversarial")

#: mpe2's action directions (stay, left, right, down, up); the brake (5) has none.
_DIRECTIONS = np.array([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)], dtype=float)

ParticleProposer = Callable[[Any, np.random.Generator], JointAction]
"""``proposer(env, rng) -> joint action`` (reads ``env.concrete_state()``)."""


def _random(env: Any, rng: np.random.Generator) -> JointAction:
    n_act = int(env.action_space(env.possible_agents[0]).n)
    return tuple(int(a) for a in rng.integers(0, n_act, size=len(env.possible_agents)))


def _adversarial(env: Any, rng: np.random.Generator) -> JointAction:
    pos, _vel = env.concrete_state()
    out = []
    for i in range(len(pos)):
        d = np.linalg.norm(pos - pos[i], axis=1)
        d[i] = np.inf
        j = int(np.argmin(d))
        bearing = pos[j] - pos[i]
        score = _DIRECTIONS[1:] @ bearing
        out.append(1 + int(np.argmax(score)))
    return tuple(out)


def make_particle_proposer(kind: str) -> ParticleProposer:
    """The proposer called ``kind`` (:data:`PARTICLE_PROPOSALS`).

    Raises:
        ShieldError: an unknown kind.
    """
    if kind == "random":
        return _random
    if kind == "adversarial":
        return _adversarial
    raise ShieldError(
        f"unknown proposals {kind!r} on the particle worlds: expected one of "
        f"{', '.join(PARTICLE_PROPOSALS)}"
    )


@dataclass
class ParticleRun:
    """What a closed-loop run on a particle world did."""

    steps: int = 0
    agent_steps: int = 0
    collisions: int = 0
    """Pairs nearer than the sum of the radii after a step, summed over steps."""
    first_collision: tuple[int, tuple[int, int]] | None = None
    """``(t, (i, j))`` of the first collision."""
    interventions: int = 0
    shield_seconds: float = 0.0
    """Time spent in the scheme's ``step`` and in abstracting the world for it (wall
    clock; :func:`particle_loop`): the per-step overhead."""
    reset_seconds: float = 0.0
    """Time spent in the scheme's ``reset`` (and abstracting the start state for it)."""
    error: str | None = None
    """Why the run stopped early (a scheme with no safe action), or ``None``."""
    counters: dict[str, int] = field(default_factory=dict)


def _state_record(env: Any) -> dict[str, float]:
    pos, vel = env.concrete_state()
    out: dict[str, float] = {}
    for i, (p, v) in enumerate(zip(pos, vel, strict=True)):
        out[f"x{i}"], out[f"y{i}"] = float(p[0]), float(p[1])
        out[f"vx{i}"], out[f"vy{i}"] = float(v[0]), float(v[1])
    return out


def particle_loop(
    env: Any,
    shielding: Shielding | None,
    proposer: ParticleProposer,
    *,
    steps: int,
    seed: int,
    trace: Callable[[dict[str, Any]], None] | None = None,
    run: ParticleRun | None = None,
) -> ParticleRun:
    """Run ``steps`` steps (or until the env truncates) from ``env.reset(seed=seed)``.

    Args:
        env: a particle env (:class:`~mbds_formal.envs.particles.ParticleEnv`).
        shielding: the scheme, or ``None`` (the proposals are executed).
        proposer: the proposals (:func:`make_particle_proposer`).
        steps: at most this many steps (the env's ``max_cycles`` also ends a run).
        seed: the env's reset seed; the proposals draw from ``default_rng(seed)``.
        trace: called with one JSON-able record per step (and one for the start):
            ``t``, ``state`` (``x0, y0, vx0, vy0, x1, ...`` in world units after the
            step), ``proposed``, ``executed``, ``replaced``, ``collisions`` (pairs),
            and ``groups`` when the scheme reports its shield groups.
        run: a record to add to (runs over several episodes); a new one by default.

    A scheme that finds no safe action (a :class:`~mbds_formal.errors.ShieldError` from
    ``step``) ends the run: the proposal is executed in that step (as the gridworld's
    ``mbds simulate`` does), the record carries ``"error"``, and ``run.error`` says
    ``t=T: why``; never hidden. An error in ``reset`` (the start) ends the run before
    any step, with no record.

    ``run.shield_seconds`` counts what the scheme costs per step: abstracting the world
    (for a scheme that consumes the abstract state) and its ``step``;
    ``run.reset_seconds`` its ``reset``.
    """
    rng = np.random.default_rng(seed)
    out = run if run is not None else ParticleRun()
    env.reset(seed=seed)
    ab = env.abstraction
    # a scheme that reads the concrete state itself (the CBF filter) gets no abstract
    # state: abstracting would cost time and fail once an agent leaves the frame
    concrete_only = bool(getattr(shielding, "concrete_only", False))

    def observed() -> Any:
        return None if concrete_only else ab.abstract(env.concrete_state())

    if shielding is not None:
        t0 = time.perf_counter()
        try:
            shielding.reset(observed())
        except ShieldError as e:
            out.error = f"t=0: {e}"
            return out
        finally:
            out.reset_seconds += time.perf_counter() - t0
    if trace is not None:
        trace(
            {
                "t": 0,
                "state": _state_record(env),
                "proposed": [],
                "executed": [],
                "replaced": [],
                "collisions": [],
            }
        )
    for t in range(1, steps + 1):
        if not env.agents:
            break
        proposed = proposer(env, rng)
        executed, replaced = proposed, tuple(False for _ in proposed)
        error = None
        if shielding is not None:
            t0 = time.perf_counter()
            try:
                executed, replaced = shielding.step(observed(), proposed)
            except ShieldError as e:
                error = str(e)
            out.shield_seconds += time.perf_counter() - t0
        env.step({a: int(x) for a, x in zip(env.possible_agents, executed, strict=True)})
        pairs = env.collisions()
        out.steps += 1
        out.agent_steps += len(executed)
        out.collisions += len(pairs)
        out.interventions += sum(replaced)
        if pairs and out.first_collision is None:
            out.first_collision = (t, pairs[0])
        if trace is not None:
            rec: dict[str, Any] = {
                "t": t,
                "state": _state_record(env),
                "proposed": [int(a) for a in proposed],
                "executed": [int(a) for a in executed],
                "replaced": [bool(r) for r in replaced],
                "collisions": [list(p) for p in pairs],
            }
            groups = getattr(shielding, "shield_set", None)
            if callable(groups) and error is None:
                rec["groups"] = [list(g) for g, _left in groups()]
            if error is not None:
                rec["error"] = error
            trace(rec)
        if error is not None:
            out.error = f"t={t}: {error}"
            break
    if shielding is not None and supports(shielding, "counters"):
        out.counters = dict(shielding.counters())
    return out


def runs(
    make_env: Callable[[], Any],
    make_scheme: Callable[[Any], Shielding | None],
    proposer: ParticleProposer,
    *,
    episodes: int,
    steps: int,
    seed: int,
) -> Iterator[ParticleRun]:
    """One :class:`ParticleRun` per episode, seeds ``seed, seed + 1, ...``; a fresh env
    and scheme per episode."""
    for e in range(episodes):
        env = make_env()
        yield particle_loop(env, make_scheme(env), proposer, steps=steps, seed=seed + e)
