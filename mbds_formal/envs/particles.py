"""Particle worlds: mpe2's physics with a brake, its parameters, and interval successors.

This module holds what the MPE environments (:mod:`mbds_formal.envs.spread_v0`,
:mod:`mbds_formal.envs.adversary_v0`) and their finite abstraction
(:mod:`mbds_formal.envs.particle_abstraction`) share:

- :class:`ParticlePhysics`: the constants mpe2's dynamics run with, read from an
  mpe2 ``World`` (``dt``, ``damping``, the action sensitivity ``accel``, ``mass``,
  ``max_speed``, the agents' radius, the contact-force law) plus the brake's
  deceleration;
- :class:`BrakeWorldMixin`: mpe2's ``World.integrate_state`` with the brake added
  (the world step is overridden; mpe2's action table, which maps action 5 to a
  no-op, is not touched);
- interval successors (:func:`velocity_successor`, :func:`position_offsets`) that
  over-approximate every concrete successor of every state in a box;
- :class:`ParticleEnv`, the PettingZoo ``ParallelEnv`` on an mpe2 scenario.

mpe2's integration (``World.integrate_state``), per agent and step, is::

    p_pos += p_vel * dt                      # the velocity of the step before
    p_vel  = p_vel * (1 - damping)
    p_vel += (u + f_contact) / mass * dt     # u = accel * (-1 | 0 | +1) per axis
    clamp |p_vel| to max_speed (if set)

The position is updated with the velocity of the step *before*, so an action taken
at step ``t`` changes the velocity at ``t + 1`` and first moves the agent at step
``t + 2`` (tested). A one-step look-ahead therefore cannot steer at all: the next
position is fixed already; only ``k >= 2`` can.

The brake (action 5, ``brake=True``): the agent applies no action force, and its
velocity after damping and contact forces is shortened by ``brake_accel * dt``
along ``-v``, never past zero::

    w     = p_vel * (1 - damping) + f_contact / mass * dt
    p_vel = 0                                 if |w| <= brake_accel * dt
            w * (1 - brake_accel * dt / |w|)  otherwise

so a faster agent needs more steps and a longer distance to stop (tested), and a
braking agent at rest stays *exactly* at rest (the brake holds against contact
forces, as static friction would): its position does not change at all, which is
what lets the abstraction know a stopped agent has not moved. The default
deceleration is twice the action's acceleration (``2 * accel``): from full speed
(``accel * dt / damping`` = 2 world units per second in both scenarios) the agent
stops in two steps, 0.25 world units further on.

Contact forces: mpe2 pushes colliding entities apart with
``contact_force * k * softplus(-(d - d_min) / k)`` (``k = contact_margin``), which
is nonzero at every distance ``d`` (it only underflows to 0 beyond ``d_min + 0.745``).
:meth:`ParticlePhysics.disturbance` bounds the velocity change it can cause per
step and axis, assuming every pair of colliding agents is at least
``d_min + clearance`` apart (the abstraction's safe states guarantee it inside a
group, and clustering between groups).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from mbds_formal.errors import ExperimentError

__all__ = [
    "ParticlePhysics",
    "BrakeWorldMixin",
    "brake_world",
    "velocity_successor",
    "position_offsets",
    "ParticleEnv",
    "check_agents",
    "growing_spawn",
    "STAY",
    "LEFT",
    "RIGHT",
    "DOWN",
    "UP",
    "BRAKE",
    "ACTION_NAMES",
    "EPS",
]

STAY, LEFT, RIGHT, DOWN, UP, BRAKE = 0, 1, 2, 3, 4, 5
ACTION_NAMES = ("stay", "left", "right", "down", "up", "brake")
_DIRECTION = {STAY: (0, 0), LEFT: (-1, 0), RIGHT: (1, 0), DOWN: (0, -1), UP: (0, 1), BRAKE: (0, 0)}
"""mpe2's discrete action table (``u`` per axis, before ``accel``); brake applies no force."""

EPS = 1e-9
"""Relative outward padding of every interval bound (covers float64 rounding of the
concrete step, ~1e-16 relative, with a wide margin)."""


# ---------------------------------------------------------------- physics


@dataclass(frozen=True)
class ParticlePhysics:
    """The constants of mpe2's particle dynamics for a world of identical agents.

    Attributes:
        dt, damping: ``World.dt`` and ``World.damping``.
        accel: the action sensitivity (``agent.accel`` or mpe2's default 5.0).
        mass: ``agent.mass``.
        max_speed: ``agent.max_speed`` (``None``: unbounded).
        radius: ``agent.size``; two agents collide when their centres are nearer than
            ``2 * radius``.
        collide: whether the agents exert contact forces on each other.
        contact_force, contact_margin: the contact law's constants.
        brake_accel: the brake's deceleration (world units per second squared).
        n_colliders: how many agents exert contact forces (for the disturbance bound).
    """

    dt: float
    damping: float
    accel: float
    mass: float
    max_speed: float | None
    radius: float
    collide: bool
    contact_force: float
    contact_margin: float
    brake_accel: float
    n_colliders: int

    @classmethod
    def from_world(cls, world: Any, brake_accel: float | None = None) -> ParticlePhysics:
        """Read the constants from an mpe2 ``World``.

        Raises:
            ExperimentError: agents that differ in size, mass, acceleration, speed limit or
                collision flag, motor noise (unbounded: no sound abstraction), or a landmark
                that collides (fixed obstacles are not modelled).
        """
        agents = list(world.agents)
        if not agents:
            raise ExperimentError("the world has no agents")

        def same(what: str, values: list) -> Any:
            if any(v != values[0] for v in values):
                raise ExperimentError(
                    f"the particle abstraction needs identical agents, but their {what} "
                    f"differ: {sorted(set(map(str, values)))}"
                )
            return values[0]

        size = same("sizes", [float(a.size) for a in agents])
        mass = same("masses", [float(a.mass) for a in agents])
        accel = same("accelerations", [5.0 if a.accel is None else float(a.accel) for a in agents])
        vmax = same("speed limits", [a.max_speed for a in agents])
        collide = same("collision flags", [bool(a.collide) for a in agents])
        if any(a.u_noise for a in agents):
            raise ExperimentError(
                "an agent has motor noise (u_noise): its Gaussian noise is unbounded, so no "
                "finite abstraction can be sound; set u_noise to None"
            )
        if any(lm.collide for lm in world.landmarks):
            raise ExperimentError(
                "a landmark collides: the particle abstraction does not model fixed "
                "obstacles (set landmark.collide = False)"
            )
        brake = 2.0 * accel if brake_accel is None else float(brake_accel)
        if not brake > 0:
            raise ExperimentError(f"the brake deceleration must be > 0, not {brake_accel}")
        return cls(
            dt=float(world.dt),
            damping=float(world.damping),
            accel=accel,
            mass=mass,
            max_speed=None if vmax is None else float(vmax),
            radius=size,
            collide=collide,
            contact_force=float(world.contact_force),
            contact_margin=float(world.contact_margin),
            brake_accel=brake,
            n_colliders=len(agents) if collide else 0,
        )

    @property
    def min_distance(self) -> float:
        """The collision distance: the sum of two agents' radii."""
        return 2.0 * self.radius

    def contact_magnitude(self, distance: float) -> float:
        """An upper bound of mpe2's contact force between two agents ``distance`` apart."""
        k = self.contact_margin
        pen = float(np.logaddexp(0.0, -(distance - self.min_distance) / k)) * k
        return self.contact_force * pen * (1.0 + 1e-6)

    def disturbance(self, clearance: float) -> float:
        """Bound on the velocity change per step and axis caused by contact forces, when
        every pair of agents is at least ``min_distance + clearance`` apart (0 when the
        agents do not collide: then mpe2 applies no contact force at all)."""
        if not self.collide or self.n_colliders < 2:
            return 0.0
        f = self.contact_magnitude(self.min_distance + clearance)
        return (self.n_colliders - 1) * f / self.mass * self.dt

    def terminal_speed(self, clearance: float) -> float:
        """The largest speed per axis an agent starting at rest can reach (the fixed point
        of ``v = (1 - damping) v + accel dt / mass + disturbance``), capped by max_speed."""
        v = (self.accel / self.mass * self.dt + self.disturbance(clearance)) / self.damping
        return v if self.max_speed is None else min(v, self.max_speed)

    def velocity_options(self, vel: np.ndarray, n_actions: int) -> np.ndarray:
        """Each agent's nominal next velocity under each action: ``(N, A, 2)`` from the
        velocities ``vel`` (``(N, 2)``), for actions ``0 .. n_actions - 1`` (5: mpe2's
        stay, left, right, down, up; 6: and the brake).

        Exactly :meth:`BrakeWorldMixin.integrate_state` without contact forces, in the
        same float operations: damping, ``accel * dt / mass``, the brake law, the
        ``max_speed`` clamp (so it equals stepping the real world whenever the contact
        forces are 0, as in simple adversary; tested).

        Raises:
            ExperimentError: ``vel`` not ``(N, 2)``, or ``n_actions`` not 5 or 6.
        """
        v = np.asarray(vel, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2:
            raise ExperimentError(f"velocities must be an (N, 2) array, not shape {v.shape}")
        if int(n_actions) not in (5, 6):
            raise ExperimentError(
                f"the particle worlds have 5 actions (6 with the brake), not {n_actions}"
            )
        a = int(n_actions)
        u = np.array([_DIRECTION[i] for i in range(a)], dtype=np.float64) * self.accel  # (A, 2)
        w = v * (1 - self.damping)  # (N, 2), as integrate_state: p_vel * (1 - damping)
        out = w[:, None, :] + (u[None, :, :] / self.mass) * self.dt  # (N, A, 2)
        if a == 6:
            # the brake: force (0, 0) was added above (w + 0.0 == w exactly), then the law
            c = self.brake_accel * self.dt
            norm = np.sqrt(np.square(w[:, 0]) + np.square(w[:, 1]))
            with np.errstate(divide="ignore", invalid="ignore"):
                braked = w * (1.0 - c / norm)[:, None]
            out[:, BRAKE, :] = np.where((norm <= c)[:, None], 0.0, braked)
        if self.max_speed is not None:
            speed = np.sqrt(np.square(out[..., 0]) + np.square(out[..., 1]))
            over = speed > self.max_speed
            with np.errstate(divide="ignore", invalid="ignore"):
                clamped = out / speed[..., None] * self.max_speed
            out = np.where(over[..., None], clamped, out)
        return out


# ---------------------------------------------------------------- the world step


class BrakeWorldMixin:
    """mpe2's ``World.integrate_state`` with the brake (module docstring).

    ``braking[i]`` is set by the environment before each ``world.step()``.
    """

    brake_accel: float = 10.0
    braking: np.ndarray

    def integrate_state(self, p_force: list) -> None:  # noqa: D102 (mpe2's signature)
        world: Any = self
        brakes = getattr(self, "braking", None)
        c = self.brake_accel * world.dt
        for i, entity in enumerate(world.entities):
            if not entity.movable:
                continue
            entity.state.p_pos += entity.state.p_vel * world.dt
            entity.state.p_vel = entity.state.p_vel * (1 - world.damping)
            force = p_force[i]
            if force is not None:
                entity.state.p_vel += (force / entity.mass) * world.dt
            if brakes is not None and i < len(brakes) and brakes[i]:
                w = entity.state.p_vel
                norm = float(np.sqrt(np.square(w[0]) + np.square(w[1])))
                entity.state.p_vel = np.zeros_like(w) if norm <= c else w * (1.0 - c / norm)
            if entity.max_speed is not None:
                speed = np.sqrt(np.square(entity.state.p_vel[0]) + np.square(entity.state.p_vel[1]))
                if speed > entity.max_speed:
                    entity.state.p_vel = entity.state.p_vel / speed * entity.max_speed


def brake_world(world: Any, brake_accel: float) -> Any:
    """Give an mpe2 world the brake: its class becomes a subclass with
    :class:`BrakeWorldMixin` first (same object, same state)."""
    cls = type(world)
    if not isinstance(world, BrakeWorldMixin):
        world.__class__ = type(f"Brake{cls.__name__}", (BrakeWorldMixin, cls), {})
    world.brake_accel = float(brake_accel)
    world.braking = np.zeros(len(world.agents), dtype=bool)
    return world


# ---------------------------------------------------------------- interval math

Interval = tuple[float, float]


def _pad(lo: float, hi: float) -> Interval:
    return (lo - EPS * (1.0 + abs(lo)), hi + EPS * (1.0 + abs(hi)))


def _box_norms(x: Interval, y: Interval) -> tuple[float, float]:
    """The smallest and largest Euclidean norm over the box ``x * y``."""

    def near(iv: Interval) -> float:
        return 0.0 if iv[0] <= 0.0 <= iv[1] else min(abs(iv[0]), abs(iv[1]))

    def far(iv: Interval) -> float:
        return max(abs(iv[0]), abs(iv[1]))

    return math.hypot(near(x), near(y)), math.hypot(far(x), far(y))


def _scale(iv: Interval, f: Interval) -> Interval:
    ps = (iv[0] * f[0], iv[0] * f[1], iv[1] * f[0], iv[1] * f[1])
    return (min(ps), max(ps))


def _limit(phys: ParticlePhysics, x: Interval, y: Interval) -> tuple[Interval, Interval]:
    """mpe2's speed clamp ``v * min(1, max_speed / |v|)`` on a box (sound hull)."""
    m = phys.max_speed
    if m is None:
        return x, y
    rmin, rmax = _box_norms(x, y)
    if rmax <= m:
        return x, y
    f = (m / rmax, 1.0 if rmin <= m else m / rmin)
    x, y = _scale(x, f), _scale(y, f)
    x = _pad(max(x[0], -m), min(x[1], m))
    y = _pad(max(y[0], -m), min(y[1], m))
    return x, y


def velocity_successor(
    phys: ParticlePhysics, vx: Interval, vy: Interval, action: int, delta: float
) -> tuple[Interval | None, Interval | None]:
    """Every velocity an agent with a velocity in the box ``vx * vy`` can have after one
    step with ``action``, as a box (closed intervals, padded outward).

    ``delta`` bounds the contact forces' velocity change per axis
    (:meth:`ParticlePhysics.disturbance`). An axis whose next velocity is exactly 0
    (at rest, no force on it; or brought to rest by the brake) is returned as ``None``:
    exactly zero, not an interval around it.
    """
    keep = 1.0 - phys.damping
    if action == BRAKE:
        wx = (keep * vx[0] - delta, keep * vx[1] + delta)
        wy = (keep * vy[0] - delta, keep * vy[1] + delta)
        c = phys.brake_accel * phys.dt
        rmin, rmax = _box_norms(wx, wy)
        if rmax <= c * (1.0 - 1e-9):
            return None, None  # stopped, exactly
        f = (0.0 if rmin <= c else 1.0 - c / rmin, 1.0 - c / rmax)
        f = (max(0.0, f[0] - EPS), min(1.0, f[1] + EPS))
        ox, oy = _pad(*_scale(wx, f)), _pad(*_scale(wy, f))
        return _limit(phys, ox, oy)
    ux, uy = _DIRECTION[action]
    out: list[Interval | None] = []
    for iv, u in ((vx, ux), (vy, uy)):
        if iv == (0.0, 0.0) and u == 0 and delta == 0.0:
            out.append(None)  # 0 * (1 - damping) + 0 = 0 exactly
            continue
        a = u * phys.accel / phys.mass * phys.dt
        out.append(_pad(keep * iv[0] + a - delta, keep * iv[1] + a + delta))
    bx = out[0] if out[0] is not None else (0.0, 0.0)
    by = out[1] if out[1] is not None else (0.0, 0.0)
    if phys.max_speed is not None:
        rmin, rmax = _box_norms(bx, by)
        if rmax > phys.max_speed:
            lx, ly = _limit(phys, bx, by)
            # a zero component stays zero under the clamp (it is scaled)
            return (None if out[0] is None else lx), (None if out[1] is None else ly)
    return out[0], out[1]


def position_offsets(dt: float, cell: float, v: Interval | None) -> tuple[int, int]:
    """The range of cell offsets ``lo..hi`` a position can move by in one step with a
    velocity in ``v`` (``None``: exactly 0, offset 0), on cells of side ``cell``:
    ``x' = x + v dt`` for every ``x`` in a cell ``[p, p + 1) * cell``."""
    if v is None:
        return (0, 0)
    lo, hi = _pad(v[0] * dt, cell + v[1] * dt)
    out_lo, out_hi = math.floor(lo / cell), math.floor(hi / cell)
    # a velocity of one sign moves the position that way only: float addition is
    # monotone, so x + v dt >= x for v >= 0 (and <= x for v <= 0) exactly
    if v[0] >= 0.0:
        out_lo = max(out_lo, 0)
    if v[1] <= 0.0:
        out_hi = min(out_hi, 0)
    return (out_lo, out_hi)


# ---------------------------------------------------------------- the environment


def growing_spawn(n: int) -> float:
    """A spawn scale for ``n`` agents, ``s = max(1, 0.18 sqrt(N (N - 1)))``: 1 up to
    N = 6, 2.1 at 12, 4.2 at 24, 8.7 at 48. The expected number of pairs drawn too
    close (in ``[-s, s]^2``) is then about the same at every ``N``, about two, and the
    env redraws them (``max_resamples``)."""
    return max(1.0, 0.18 * math.sqrt(n * (n - 1)))


class ParticleEnv(ParallelEnv):
    """An mpe2 scenario as a PettingZoo ``ParallelEnv``, with the brake (module docstring).

    Built by :func:`mbds_formal.envs.spread_v0.parallel_env` and
    :func:`mbds_formal.envs.adversary_v0.parallel_env`; the scenario supplies the world,
    its reset, the observations and the rewards, the world step is mpe2's (plus the
    brake).

    Start states. mpe2 draws the agents uniformly in ``[-1, 1]^2`` at rest and may put
    two of them on top of each other. :meth:`reset` redraws (from the same generator)
    until the abstract start state is *savable*
    (:meth:`~mbds_formal.envs.particle_abstraction.ParticleAbstraction.savable`, on the
    given abstraction :attr:`start_abstraction`): safe — every pair's cells at least the
    collision distance plus the clearance apart — and in the shields' fallback invariant,
    at most ``max_resamples`` times; every redraw is counted in :attr:`resamples` (over
    the env's life) and ``infos[agent]["resamples"]`` (this reset). With the brake every
    safe start at rest is savable: an agent at rest that brakes stays exactly where it
    is. Without it, a pair at rest needs a cell or two more (coasting drifts by the
    contact forces' disturbance), so every shield starts with a certified fallback.
    After ``max_resamples`` failed draws, reset raises
    :class:`~mbds_formal.errors.ExperimentError` (too many agents for the spawn square).
    ``spawn_scale = s`` draws in ``[-s, s]^2`` instead: mpe2's positions of agents and
    landmarks, scaled by ``s`` (:func:`growing_spawn` keeps the agents' density near
    mpe2's at N = 6 as N grows; mpe2's square cannot hold 24 agents that far apart).

    Attributes:
        world: the mpe2 world (with the brake when ``brake=True``).
        scenario: the mpe2 scenario.
        physics: its :class:`ParticlePhysics`.
        abstraction: the :class:`~mbds_formal.envs.particle_abstraction.ParticleAbstraction`
            a shield uses (:meth:`abstract_state` is its view of the world).
        brake: whether action 5 brakes.
        resamples: start states redrawn so far (see above).
        steps: steps taken in this episode.
        step_collisions / episode_collisions: pairs of agents nearer than the sum of their
            radii after the last step / in this episode so far (the env's own physics).
    """

    def __init__(
        self,
        scenario: Any,
        world: Any,
        *,
        name: str,
        brake: bool = True,
        max_cycles: int = 25,
        local_ratio: float | None = None,
        brake_accel: float | None = None,
        position_resolution: float = 0.05,
        velocity_resolution: float = 0.25,
        rest_cells: int | None = None,
        clearance: float = 0.01,
        extent: float = 8.0,
        max_resamples: int = 1000,
        spawn_scale: float = 1.0,
        render_mode: str | None = None,
    ) -> None:
        from mbds_formal.envs.particle_abstraction import ParticleAbstraction

        if render_mode is not None:
            raise ExperimentError(f"render mode {render_mode!r}: the particle envs do not render")
        if int(max_cycles) < 1:
            raise ExperimentError(f"max_cycles must be >= 1, not {max_cycles}")
        if int(max_resamples) < 0:
            raise ExperimentError(f"max_resamples must be >= 0, not {max_resamples}")
        if not (math.isfinite(float(spawn_scale)) and float(spawn_scale) > 0):
            raise ExperimentError(f"spawn_scale must be a positive number, not {spawn_scale}")
        self.spawn_scale = float(spawn_scale)
        self.metadata = {"name": name, "render_modes": [], "is_parallelizable": True}
        self.render_mode = None
        self.scenario = scenario
        self.physics = ParticlePhysics.from_world(world, brake_accel)
        self.world = brake_world(world, self.physics.brake_accel) if brake else world
        self.brake = bool(brake)
        self.max_cycles = int(max_cycles)
        self.local_ratio = local_ratio
        self.max_resamples = int(max_resamples)
        self.possible_agents = [a.name for a in world.agents]
        self.agents: list[str] = []
        self.abstraction = ParticleAbstraction(
            self.physics,
            len(world.agents),
            position_resolution=position_resolution,
            velocity_resolution=velocity_resolution,
            rest_cells=rest_cells,
            clearance=clearance,
            extent=extent,
            brake=brake,
            horizon=self.max_cycles,
        )
        self.start_abstraction = self.abstraction
        """The given abstraction, which decides the start states (:meth:`reset`) even where
        a learned one replaces :attr:`abstraction` (so every method starts alike)."""
        self.np_random, _ = seeding.np_random(None)
        self.scenario.reset_world(self.world, self.np_random)
        n_act = 6 if brake else 5
        self._act_spaces = {a: spaces.Discrete(n_act) for a in self.possible_agents}
        self._obs_spaces = {}
        for agent in world.agents:
            dim = len(self.scenario.observation(agent, self.world))
            self._obs_spaces[agent.name] = spaces.Box(
                low=-np.float32(np.inf), high=np.float32(np.inf), shape=(dim,), dtype=np.float32
            )
        self.resamples = 0
        self.steps = 0
        self.step_collisions = 0
        self.episode_collisions = 0

    # ------------------------------------------------------------ spaces and views
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(6)`` with the brake (stay, left, right, down, up, brake), else 5."""
        return self._act_spaces[agent]

    def concrete_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of the agents, in world units: two ``(N, 2)`` copies."""
        pos = np.array([a.state.p_pos for a in self.world.agents], dtype=np.float64)
        vel = np.array([a.state.p_vel for a in self.world.agents], dtype=np.float64)
        return pos, vel

    def abstract_state(self):  # noqa: ANN201 (a State)
        """The abstraction's state of the world now (what a shield consumes)."""
        return self.abstraction.abstract(self.concrete_state())

    def collisions(self) -> list[tuple[int, int]]:
        """Pairs of agents nearer than the sum of their radii now (the env's physics)."""
        pos, _ = self.concrete_state()
        d = self.physics.min_distance
        n = len(pos)
        out = []
        for i in range(n):
            gap = np.sqrt(np.sum(np.square(pos[i + 1 :] - pos[i]), axis=1))
            out += [(i, i + 1 + int(j)) for j in np.nonzero(gap < d)[0]]
        return out

    def _observations(self) -> dict[str, np.ndarray]:
        return {
            a.name: self.scenario.observation(a, self.world).astype(np.float32)
            for a in self.world.agents
            if a.name in self.agents
        }

    # ------------------------------------------------------------ episode
    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode (start states: see the class docstring).

        Raises:
            ExperimentError: no savable start state in ``max_resamples + 1`` draws.
        """
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        drawn = 0
        while True:
            self.scenario.reset_world(self.world, self.np_random)
            if self.spawn_scale != 1.0:
                for entity in [*self.world.agents, *self.world.landmarks]:
                    entity.state.p_pos = entity.state.p_pos * self.spawn_scale
            start = self.start_abstraction
            if start.savable(start.abstract(self.concrete_state())):
                break
            if drawn >= self.max_resamples:
                raise ExperimentError(
                    f"no savable start state for {len(self.possible_agents)} agents in "
                    f"{drawn + 1} draws (agents too close): use fewer agents or a larger "
                    "max_resamples"
                )
            drawn += 1
        self.resamples += drawn
        if self.brake:
            self.world.braking[:] = False
        self.agents = list(self.possible_agents)
        self.steps = self.step_collisions = self.episode_collisions = 0
        infos = {a: {"resamples": drawn, "collisions": 0} for a in self.agents}
        return self._observations(), infos

    def _set_actions(self, actions: Mapping[str, Any]) -> None:
        n_act = 6 if self.brake else 5
        for i, agent in enumerate(self.world.agents):
            if agent.name not in actions:
                raise ExperimentError(f"no action for {agent.name}")
            a = actions[agent.name]
            try:
                a = int(a)
            except (TypeError, ValueError):
                raise ExperimentError(f"action {a!r} of {agent.name} is not an integer") from None
            if not 0 <= a < n_act:
                raise ExperimentError(f"action {a} of {agent.name} outside 0..{n_act - 1}")
            ux, uy = _DIRECTION[a]
            agent.action.u = np.array([ux, uy], dtype=np.float64) * self.physics.accel
            agent.action.c = np.zeros(self.world.dim_c)
            if self.brake:
                self.world.braking[i] = a == BRAKE
        for a in actions:
            if a not in self.possible_agents:
                raise ExperimentError(
                    f"unknown agent {a!r}: expected one of {self.possible_agents}"
                )

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """One step of every agent (``actions``: agent -> 0..5 with the brake, else 0..4).

        Returns:
            ``(observations, rewards, terminations, truncations, infos)``; the episode is
            truncated after ``max_cycles`` steps. ``infos[agent]["collisions"]``: the pairs
            the agent is in after the step.

        Raises:
            ExperimentError: an unknown agent, a missing or invalid action.
        """
        if not self.agents:
            return {}, {}, {}, {}, {}
        self._set_actions(actions)
        self.world.step()
        self.steps += 1
        global_reward = 0.0
        if self.local_ratio is not None:
            global_reward = float(self.scenario.global_reward(self.world))
        rewards = {}
        for agent in self.world.agents:
            r = float(self.scenario.reward(agent, self.world))
            if self.local_ratio is not None:
                r = global_reward * (1 - self.local_ratio) + r * self.local_ratio
            rewards[agent.name] = r
        pairs = self.collisions()
        self.step_collisions = len(pairs)
        self.episode_collisions += len(pairs)
        per: dict[int, int] = {}
        for i, j in pairs:
            per[i] = per.get(i, 0) + 1
            per[j] = per.get(j, 0) + 1
        live = list(self.agents)
        obs = self._observations()
        cut = self.steps >= self.max_cycles
        infos = {a: {"collisions": per.get(i, 0)} for i, a in enumerate(self.possible_agents)}
        if cut:
            self.agents = []
        return (
            obs,
            {a: rewards[a] for a in live},
            dict.fromkeys(live, False),
            dict.fromkeys(live, cut),
            {a: infos[a] for a in live},
        )

    def render(self) -> None:
        """No rendering (``render_mode`` is always ``None``)."""
        return None

    def close(self) -> None:
        """Nothing to release."""


def check_agents(n: int, least: int = 2) -> int:
    """``N`` as an int >= ``least``.

    Raises:
        ExperimentError: not an integer, or too small.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < least:
        raise ExperimentError(f"N (the number of agents) must be an integer >= {least}, not {n!r}")
    return int(n)
