"""A sound finite abstraction of mpe2's particle dynamics, and its local views.

States. Agent ``i`` has four state variables: its position cell ``x{i}``, ``y{i}``
(``floor(x / h_p)``, cells of side ``h_p`` = ``position_resolution`` world units)
and its velocity cell ``vx{i}``, ``vy{i}`` per axis: cell ``0`` is *exactly* zero,
cell ``j > 0`` is ``(e(j-1), e(j)]``, cell ``-j`` its mirror, with edges ``e(j) =
(j - m + 1) h_v`` above ``h_v`` (``h_v`` = ``velocity_resolution``) and ``m`` cells
halving toward rest in ``(0, h_v]``, ``e(j) = h_v 2^(j - m)`` (``m`` =
``rest_cells``: 1, i.e. uniform cells, with the brake; 6 without it, where the
coasting fallback has to see a speed decay near rest). Actions ``act{i}``: mpe2's 0 stay, 1 left,
2 right, 3 down, 4 up, and 5 brake (with ``brake=True``).

Successors (:func:`~mbds_formal.envs.particles.velocity_successor`,
:func:`~mbds_formal.envs.particles.position_offsets`): interval arithmetic on the
cells as closed intervals, padded outward by ``1e-9`` relative, of mpe2's
integration as it really runs (:mod:`mbds_formal.envs.particles`):

- ``x' = x + v dt`` with the *old* velocity: the offset ``x' - x`` in cells depends
  on the velocity cell only (exactly 0 for the zero cell), one part per axis;
- ``v' = (1 - damping) v + (u + f) dt / mass``, the speed clamp if ``max_speed``
  is set, and the brake law — the brake and the clamp couple the two axes, so the
  velocity is one part over ``vx, vy, act``. Successor sets are boxes.

So the BDD relation of an agent is three small parts (``x``, ``y``, velocity),
none of them depending on another agent.

Contact forces. mpe2's soft contact force is nonzero at every distance, so it is a
*disturbance*: every velocity interval is widened by ``δ`` =
:meth:`~mbds_formal.envs.particles.ParticlePhysics.disturbance` ``(clearance)``, the
largest velocity change that the contact forces of all other agents can cause when
every pair of agents is at least ``2 r + clearance`` apart (about ``4.5e-7`` per
other agent at the default clearance 0.01; exactly 0 in simple adversary, whose
agents do not collide). This keeps a group's dynamics independent of the agents
outside it. The bound holds in every state the shields rely on: the safe states
require ``2 r + clearance`` between the cells of the agents of a group, and two
groups are clustered apart by more than that; from an unsafe state the play is lost
anyway. Hence: for every concrete state satisfying that separation, the abstract
state of its concrete successor is among the abstract successors (the soundness
test steps the real mpe2 world).

Safety. Two agents collide (``collide{i}_{j}``, ``collision``) when their cells'
closest points are nearer than ``2 r + clearance``: with ``m = max(|Δcell| - 1, 0)``
per axis, ``m_x^2 + m_y^2 < Q2`` where ``Q2`` is the least integer above
``((2 r + clearance) / h_p)^2`` (over-approximated by ``1e-9`` relative). That is
conservative: a concrete collision is always an abstract one. ``specs/mpe/collision.ltl``
writes the same predicate over ``x``/``y`` (parameters :meth:`ParticleAbstraction.spec_params`).

The plane is unbounded; the global abstraction's variables live in a window of
``±extent`` world units (the frame spec atoms are written in; :meth:`abstract`
raises outside it), while the shields use :meth:`ParticleAbstraction.local_view`:
a group's own game over the cells its agents can reach within ``k`` steps, in
coordinates relative to its first agent's cell (translation invariant, so shields
are cached on the relative configuration and the velocity cells).
"""

from __future__ import annotations

import itertools
import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mbds_formal.envs.abstraction import (
    AgentId,
    Group,
    JointAction,
    Proposition,
    State,
    VariableDecl,
    check_proposition,
    check_step,
    declare_group,
)
from mbds_formal.envs.pairwise import Constraints, PairConstraintTables
from mbds_formal.envs.particles import (
    BRAKE,
    EPS,
    ParticlePhysics,
    position_offsets,
    velocity_successor,
)
from mbds_formal.errors import ShieldError
from mbds_formal.games.explicit import eval_formula
from mbds_formal.ltl.ast import Formula, IntRange, variables_of
from mbds_formal.symbolic.backend import BDDNode
from mbds_formal.symbolic.context import StateBDD, SymbolicContext, Valuation, Value

__all__ = [
    "ParticleAbstraction",
    "LocalParticleAbstraction",
    "ParticleLocalView",
    "PairwiseTables",
    "GroupTables",
    "CellModel",
    "rest_cells_for",
    "REST_CELLS_WITHOUT_BRAKE",
]

Range = tuple[int, int]
Domains = tuple[Range, Range, Range, Range]
"""Per agent: the value ranges of ``x``, ``y``, ``vx``, ``vy``."""

_MAX_CELLS = 1 << 14
_BRAKE_STEPS = 256
"""A brake tail that has not come to rest after this many steps counts as unsafe."""
_COAST_STEPS = 64
"""A coast tail is followed step by step for at most this many steps, then bounded by
its settle box (:meth:`CellModel.coast_tail`)."""
DEFAULT_HORIZON = 1000
"""Steps a coast tail covers unless told (the envs pass their episode length)."""
REST_CELLS_WITHOUT_BRAKE = 6
"""Velocity cells per sign in ``(0, h_v]`` without the brake (cells halving toward rest:
the smallest is ``(0, h_v / 32]``); see :func:`rest_cells_for`."""
_MAX_REST_CELLS = 30


def rest_cells_for(brake: bool, rest_cells: int | None = None) -> int:
    """How many velocity cells per sign cover ``(0, h_v]``: ``rest_cells`` if given, else 1
    with the brake (uniform cells) and :data:`REST_CELLS_WITHOUT_BRAKE` without it.

    Why the default differs: the brake stops an agent exactly, so its fallback never
    needs to see a speed decay inside the first cell; coasting only decays, and with one
    cell ``(0, h_v]`` an agent that is all but at rest (its speed the contact forces'
    1e-6) looks as fast as ``h_v`` for ever, a drift of ``h_v dt / damping`` (two
    position cells at the defaults). Cells halving toward rest let the coasting fallback
    see the decay.

    Raises:
        ShieldError: ``rest_cells`` not an integer in ``1..30``.
    """
    if rest_cells is None:
        return 1 if brake else REST_CELLS_WITHOUT_BRAKE
    if (
        isinstance(rest_cells, bool)
        or not isinstance(rest_cells, int)
        or not 1 <= rest_cells <= _MAX_REST_CELLS
    ):
        raise ShieldError(
            f"rest_cells must be an integer in 1..{_MAX_REST_CELLS}, not {rest_cells!r}"
        )
    return rest_cells


_MEMORY_BY_SIZE = (8 << 20, 32 << 20, 64 << 20, 128 << 20, 256 << 20)


def _pad_interval(lo: float, hi: float) -> tuple[float, float]:
    """``[lo, hi]`` widened outward by :data:`EPS` relative (against float rounding)."""
    return (lo - EPS * abs(lo), hi + EPS * abs(hi))


def touching(boxes: np.ndarray, q2: int) -> np.ndarray:
    """Per pair of agents, whether their cell boxes (rows ``xlo, xhi, ylo, yhi``) may
    collide: the relative box's point nearest ``(0, 0)`` does
    (:meth:`CellModel.collide`); ``(n, n)``, symmetric."""
    b = boxes
    gx = np.maximum(0, np.maximum(b[None, :, 0] - b[:, None, 1], b[:, None, 0] - b[None, :, 1]))
    gy = np.maximum(0, np.maximum(b[None, :, 2] - b[:, None, 3], b[:, None, 2] - b[None, :, 3]))
    mx, my = np.maximum(gx - 1, 0), np.maximum(gy - 1, 0)
    return mx * mx + my * my < q2


class CellModel:
    """The cell tables of a particle world at one resolution (shared by the global
    abstraction and every local view): velocity successors per (cell, cell, action),
    position offsets per velocity cell, the collision staircase.

    Raises:
        ShieldError: a resolution or clearance that is not a positive finite number, or
            one that needs more than 16384 cells per axis.
    """

    offsets: dict[int, Range]
    """Per velocity cell: the position offsets (cells) one step moves by."""
    vsucc: dict[tuple[int, int, int], tuple[Range, Range]]
    """Per ``(vx, vy, action)`` cell: the next velocity cells, per axis."""

    def __init__(
        self,
        physics: ParticlePhysics,
        *,
        position_resolution: float,
        velocity_resolution: float,
        clearance: float,
        brake: bool,
        rest_cells: int | None = None,
    ) -> None:
        self._geometry(
            physics,
            position_resolution=position_resolution,
            velocity_resolution=velocity_resolution,
            clearance=clearance,
            brake=brake,
            rest_cells=rest_cells,
        )
        self.delta = physics.disturbance(self.clearance)
        vcap = physics.terminal_speed(self.clearance)
        self.nv = max(self.rest_cells, self.velocity_cell(vcap + 1e-6))
        if self.nv > _MAX_CELLS:
            raise ShieldError(
                f"velocity_resolution {self.hv} needs {self.nv} cells per sign for speeds up "
                f"to {vcap:.3g}: use a coarser resolution (at most {_MAX_CELLS} cells)"
            )
        n = self.nv
        self.offsets = {
            j: position_offsets(physics.dt, self.hp, self.velocity_interval(j))
            for j in range(-n, n + 1)
        }
        for jx in range(-n, n + 1):
            for jy in range(-n, n + 1):
                ix, iy = self.velocity_interval(jx), self.velocity_interval(jy)
                for a in self.actions:
                    ox, oy = velocity_successor(
                        physics, ix or (0.0, 0.0), iy or (0.0, 0.0), a, self.delta
                    )
                    self.vsucc[(jx, jy, a)] = (self.velocity_cells(ox), self.velocity_cells(oy))

    def _geometry(
        self,
        physics: ParticlePhysics,
        *,
        position_resolution: float,
        velocity_resolution: float,
        clearance: float,
        brake: bool,
        rest_cells: int | None = None,
    ) -> None:
        """What does not depend on the dynamics: the cells, the collision staircase, the
        actions, the caches (a subclass with other dynamics, such as the learned cell model
        of :mod:`mbds_formal.models.abstraction`, calls this and fills ``nv``, ``offsets``
        and ``vsucc`` itself). ``rest_cells``: :func:`rest_cells_for` (``None``: its
        default for ``brake``)."""
        self.rest_cells = rest_cells_for(brake, rest_cells)
        for name, v in (
            ("position_resolution", position_resolution),
            ("velocity_resolution", velocity_resolution),
        ):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ShieldError(f"{name} must be a positive number of world units, not {v!r}")
        if not (
            isinstance(clearance, (int, float)) and math.isfinite(clearance) and clearance >= 0
        ):
            raise ShieldError(f"clearance must be a number >= 0, not {clearance!r}")
        self.physics = physics
        self.hp = float(position_resolution)
        self.hv = float(velocity_resolution)
        self.clearance = float(clearance)
        self.brake = brake
        reach = 2.0 * physics.radius + self.clearance
        self.q2 = math.floor((reach / self.hp) ** 2 * (1.0 + 1e-9)) + 1
        self.c = math.isqrt(self.q2 - 1) + 1
        """Largest per-axis cell difference at which two agents may collide."""
        if self.c > _MAX_CELLS:
            raise ShieldError(
                f"position_resolution {self.hp} is too fine for agents of radius "
                f"{physics.radius} ({self.c} cells across a collision)"
            )
        self.stair = [math.isqrt(self.q2 - 1 - (a - 1) ** 2) + 1 for a in range(1, self.c + 1)]
        """``stair[a-1]``: largest ``|Δy|`` that may collide at ``|Δx| <= a``."""
        self.actions: tuple[int, ...] = tuple(range(6 if brake else 5))
        self.nv = 0
        self.offsets = {}
        self.vsucc = {}
        self._reach: dict[tuple[int, int, int], Domains] = {}
        self._layers: dict[tuple[int, int], list[Domains]] = {}
        self._tails: dict[tuple[Range, Range], list[tuple[Range, Range]] | None] = {}
        self._stops: dict[tuple[int, int, int], Domains | None] = {}
        self._coasts: dict[tuple[Range, Range, int], list[tuple[Range, Range]] | None] = {}

    # ------------------------------------------------------------ cells
    def velocity_edge(self, j: int) -> float:
        """The upper end of velocity cell ``j >= 0`` (0 for the zero cell): with
        ``m`` = :attr:`rest_cells`, ``h_v 2^(j - m)`` for ``j <= m`` (halving toward
        rest, exact in floating point), ``(j - m + 1) h_v`` above."""
        m, j = self.rest_cells, int(j)
        if j <= 0:
            return 0.0
        if j <= m:
            return math.ldexp(self.hv, j - m)
        return (j - m + 1) * self.hv

    def velocity_interval(self, j: int) -> tuple[float, float] | None:
        """The closed hull of velocity cell ``j`` (``None``: exactly 0)."""
        if j == 0:
            return None
        if j > 0:
            return (self.velocity_edge(j - 1), self.velocity_edge(j))
        return (-self.velocity_edge(-j), -self.velocity_edge(-j - 1))

    def velocity_cell(self, v: float) -> int:
        """The velocity cell of ``v`` (unclipped): the ``j`` with ``|v|`` in
        ``(edge(j - 1), edge(j)]``, signed like ``v``."""
        if v == 0:
            return 0
        a, m = abs(v), self.rest_cells
        if a > self.hv:
            j = m - 1 + math.ceil(a / self.hv)
        else:
            j = 1
            while j < m and a > math.ldexp(self.hv, j - m):
                j += 1
        return j if v > 0 else -j

    def velocity_edges(self, j: np.ndarray) -> np.ndarray:
        """:meth:`velocity_edge` of every entry of ``j`` (integers >= 0), as floats."""
        j = np.asarray(j, dtype=np.int64)
        m = self.rest_cells
        fine = np.ldexp(self.hv, np.minimum(j, m) - m)
        return np.where(j <= 0, 0.0, np.where(j <= m, fine, (j - m + 1) * self.hv))

    def velocity_cells_of(self, v: np.ndarray) -> np.ndarray:
        """:meth:`velocity_cell` of every entry of ``v`` (unclipped), as integers."""
        v = np.asarray(v, dtype=np.float64)
        a, m = np.abs(v), self.rest_cells
        coarse = m - 1 + np.ceil(a / self.hv)
        fine = np.ones_like(a)
        for i in range(1, m):
            fine += a > math.ldexp(self.hv, i - m)
        j = np.where(a > self.hv, coarse, fine).astype(np.int64)
        return np.where(v > 0, j, np.where(v < 0, -j, 0))

    def velocity_top(self) -> float:
        """The largest speed per axis the velocity cells hold (the upper end of cell ``nv``)."""
        return self.velocity_edge(self.nv)

    def velocity_cells(self, iv: tuple[float, float] | None) -> Range:
        """The cells meeting the closed interval ``iv`` (``None``: exactly 0), clipped to
        the domain (no concrete velocity leaves it: see :meth:`ParticlePhysics.terminal_speed`)."""
        if iv is None:
            return (0, 0)
        n = self.nv
        lo, hi = self.velocity_cell(iv[0]), self.velocity_cell(iv[1])
        return (max(-n, min(n, lo)), max(-n, min(n, hi)))

    def position_cell(self, x: float) -> int:
        return math.floor(x / self.hp)

    def collide(self, dx: int, dy: int) -> bool:
        """Whether two agents whose cells differ by ``(dx, dy)`` may collide."""
        mx, my = max(abs(dx) - 1, 0), max(abs(dy) - 1, 0)
        return mx * mx + my * my < self.q2

    # ------------------------------------------------------------ reachability
    def reach(self, vx: int, vy: int, t: int) -> Domains:
        """Hulls of what an agent in velocity cells ``(vx, vy)`` reaches within ``t``
        steps: position offsets (cells, from its own cell) and velocity cells, per axis.

        Layer by layer (:meth:`layers`), then the hull over times ``0..t``; the layers
        over-approximate the relation's images, so the hull contains every abstract state
        reachable within ``t`` steps."""
        key = (vx, vy, t)
        hit = self._reach.get(key)
        if hit is None:
            ls = self.layers(vx, vy, t)[: t + 1]
            hit = tuple(
                (min(layer[a][0] for layer in ls), max(layer[a][1] for layer in ls))
                for a in range(4)
            )  # type: ignore[assignment]
            self._reach[key] = hit  # type: ignore[assignment]
        return hit  # type: ignore[return-value]

    def layers(self, vx: int, vy: int, t: int) -> list[Domains]:
        """Per time ``0..t``: boxes of the position offsets and velocity cells reachable
        in exactly that many steps (a box's velocity cells all move the box's positions)."""
        ls = self._layers.setdefault((vx, vy), [((0, 0), (0, 0), (vx, vx), (vy, vy))])
        while len(ls) <= t:
            px, py, bx, by = ls[-1]
            oxs = [self.offsets[j] for j in range(bx[0], bx[1] + 1)]
            oys = [self.offsets[j] for j in range(by[0], by[1] + 1)]
            npx = (px[0] + min(o[0] for o in oxs), px[1] + max(o[1] for o in oxs))
            npy = (py[0] + min(o[0] for o in oys), py[1] + max(o[1] for o in oys))
            xl, xh, yl, yh = self.nv, -self.nv, self.nv, -self.nv
            for jx in range(bx[0], bx[1] + 1):
                for jy in range(by[0], by[1] + 1):
                    for a in self.actions:
                        (sxl, sxh), (syl, syh) = self.vsucc[(jx, jy, a)]
                        xl, xh = min(xl, sxl), max(xh, sxh)
                        yl, yh = min(yl, syl), max(yh, syh)
            ls.append((npx, npy, (xl, xh), (yl, yh)))
        return ls

    def brake_tail(self, rx: Range, ry: Range) -> list[tuple[Range, Range]] | None:
        """Per time ``n = 0, 1, ...``: the position offsets (cells, per axis) an agent whose
        velocity cells lie in the box ``rx * ry`` can have after braking ``n`` steps in a
        row, until every velocity of the box is exactly zero (the last entry then holds
        forever: an agent at rest that brakes stays exactly where it is). ``None`` if the
        box does not come to rest within :data:`_BRAKE_STEPS` steps, or without the brake.

        Layer by layer, as :meth:`layers` with the brake only: each layer over-approximates
        the images, so every concrete brake trajectory of every state of the box stays in
        the layers (memoised per box)."""
        key = (rx, ry)
        if key in self._tails:
            return self._tails[key]
        out: list[tuple[Range, Range]] | None = None
        if self.brake:
            px, py, bx, by = (0, 0), (0, 0), rx, ry
            out = [(px, py)]
            while (bx, by) != ((0, 0), (0, 0)):
                if len(out) > _BRAKE_STEPS:
                    out = None
                    break
                oxs = [self.offsets[j] for j in range(bx[0], bx[1] + 1)]
                oys = [self.offsets[j] for j in range(by[0], by[1] + 1)]
                px = (px[0] + min(o[0] for o in oxs), px[1] + max(o[1] for o in oxs))
                py = (py[0] + min(o[0] for o in oys), py[1] + max(o[1] for o in oys))
                out.append((px, py))
                nx, ny = [self.nv, -self.nv], [self.nv, -self.nv]
                for jx in range(bx[0], bx[1] + 1):
                    for jy in range(by[0], by[1] + 1):
                        (sxl, sxh), (syl, syh) = self.vsucc[(jx, jy, BRAKE)]
                        nx = [min(nx[0], sxl), max(nx[1], sxh)]
                        ny = [min(ny[0], syl), max(ny[1], syh)]
                bx, by = (nx[0], nx[1]), (ny[0], ny[1])
        self._tails[key] = out
        return out

    def velocity_hull(self, r: Range) -> tuple[float, float]:
        """The closed hull of the velocities of cells ``r[0]..r[1]`` (one axis)."""
        lo = self.velocity_interval(r[0]) or (0.0, 0.0)
        hi = self.velocity_interval(r[1]) or (0.0, 0.0)
        return (lo[0], hi[1])

    def coast_tail(self, rx: Range, ry: Range, horizon: int) -> list[tuple[Range, Range]] | None:
        """Per time ``n = 0, 1, ...``: the position offsets (cells, per axis) an agent whose
        velocity cells lie in ``rx * ry`` can have after coasting (action 0, no force)
        ``n`` steps in a row, for every ``n <= horizon``; the last entry holds every
        later one (its *settle box*). ``None`` without damping (coasting never slows).

        Not layer by layer over the cells: near rest a velocity cell holds speeds up to
        ``h_v`` that decay but never leave the cell, so cells would drift without bound.
        The velocity is followed as an interval instead, ``v' = (1 - damping) v ± δ``
        (``δ`` the contact disturbance, padded outward; a speed clamp only scales a
        velocity toward 0, so where it may act the interval takes in 0), and the
        displacement ``Σ v dt`` with it. Once ``|v| dt / damping`` is under a quarter
        cell (or after :data:`_COAST_STEPS` steps) the rest is bounded at once: with
        ``|v_m| <= (1 - damping)^(m-n) |v_n| + δ / damping``, the displacement from step
        ``n`` on stays within ``dt (|v_n| + (horizon - n) δ) / damping``. The horizon
        matters only through ``δ`` (at most a few 1e-6 per step here); the memo key
        includes it."""
        key = (rx, ry, horizon)
        if key in self._coasts:
            return self._coasts[key]
        phys = self.physics
        damping = float(phys.damping)
        out: list[tuple[Range, Range]] | None = None
        if damping > 0.0:
            keep, dt, delta = 1.0 - damping, float(phys.dt), float(self.delta)
            vel = [self.velocity_hull(rx), self.velocity_hull(ry)]
            disp = [(0.0, 0.0), (0.0, 0.0)]
            out = [((0, 0), (0, 0))]
            for n in range(_COAST_STEPS + 1):
                vmax = max(abs(v) for iv in vel for v in iv)
                if vmax * dt / damping <= self.hp / 4 or n == _COAST_STEPS:
                    rest = dt * (vmax + max(horizon - n, 0) * delta) / damping
                    if rest > 0.0:  # exactly 0 at rest with no disturbance: it stays put
                        rest = rest * (1.0 + EPS) + EPS * self.hp
                    out.append(
                        (
                            position_offsets(1.0, self.hp, (disp[0][0] - rest, disp[0][1] + rest)),
                            position_offsets(1.0, self.hp, (disp[1][0] - rest, disp[1][1] + rest)),
                        )
                    )
                    break
                disp = [
                    _pad_interval(d[0] + v[0] * dt, d[1] + v[1] * dt)
                    for d, v in zip(disp, vel, strict=True)
                ]
                out.append(
                    (
                        position_offsets(1.0, self.hp, disp[0]),
                        position_offsets(1.0, self.hp, disp[1]),
                    )
                )
                nxt = [_pad_interval(keep * v[0] - delta, keep * v[1] + delta) for v in vel]
                if phys.max_speed is not None:
                    top = math.hypot(
                        max(abs(nxt[0][0]), abs(nxt[0][1])), max(abs(nxt[1][0]), abs(nxt[1][1]))
                    )
                    if top > phys.max_speed:
                        nxt = [(min(v[0], 0.0), max(v[1], 0.0)) for v in nxt]
                vel = nxt
        self._coasts[key] = out
        return out

    def fallback_tail(
        self, rx: Range, ry: Range, horizon: int = DEFAULT_HORIZON
    ) -> list[tuple[Range, Range]] | None:
        """The fallback's tail from velocity cells ``rx * ry``: braking to rest
        (:meth:`brake_tail`) with the brake, coasting (:meth:`coast_tail`) without it."""
        if self.brake:
            return self.brake_tail(rx, ry)
        return self.coast_tail(rx, ry, horizon)

    def stop_box(self, vx: int, vy: int, horizon: int = DEFAULT_HORIZON) -> Domains | None:
        """Hull of the position offsets of an agent in velocity cells ``(vx, vy)``, now,
        after one step with any action, and on every fallback trajectory after it
        (:meth:`fallback_tail`): where the fallback of :class:`PairwiseTables`
        (``terminal=True``) can take it; ``None`` where a tail does not end (memoised)."""
        key = (vx, vy, horizon)
        if key in self._stops:
            return self._stops[key]
        ox, oy = self.offsets[vx], self.offsets[vy]
        xl, xh, yl, yh = min(0, ox[0]), max(0, ox[1]), min(0, oy[0]), max(0, oy[1])
        box: Domains | None = None
        for a in self.actions:
            tail = self.fallback_tail(*self.vsucc[(vx, vy, a)], horizon)
            if tail is None:
                break
            for (txl, txh), (tyl, tyh) in tail:
                xl, xh = min(xl, ox[0] + txl), max(xh, ox[1] + txh)
                yl, yh = min(yl, oy[0] + tyl), max(yh, oy[1] + tyh)
        else:
            box = ((xl, xh), (yl, yh), (vx, vx), (vy, vy))
        self._stops[key] = box
        return box

    # ------------------------------------------------------------ BDD parts
    def agent_parts(
        self, ctx: SymbolicContext, names: Sequence[str], dom: Domains
    ) -> list[BDDNode]:
        """``T`` of one agent as three parts (``x``, ``y``, velocity) over the variables
        ``names = (x, y, vx, vy, act)`` with value ranges ``dom``; a successor outside
        the ranges is clamped to the nearest value (only states outside the k-step
        region, whose successors no shield reads, have such successors)."""
        x, y, vx, vy, act = names
        parts = []
        for p, v, (plo, phi), (vlo, vhi) in ((x, vx, dom[0], dom[2]), (y, vy, dom[1], dom[3])):
            by_offset: dict[Range, list[int]] = {}
            for j in range(vlo, vhi + 1):
                by_offset.setdefault(self.offsets[j], []).append(j)
            sources = {o: value_range_set(ctx, v, js) for o, js in by_offset.items()}
            parts.append(self._moves(ctx, p, (plo, phi), sources))
        parts.append(self.velocity_part(ctx, (vx, vy, act), (dom[2], dom[3])))
        return parts

    @staticmethod
    def _moves(
        ctx: SymbolicContext, p: str, prange: Range, sources: dict[Range, BDDNode]
    ) -> BDDNode:
        """``p' in p + [lo, hi]`` (clamped to ``prange``) where ``sources[(lo, hi)]`` holds."""
        plo, phi = prange
        u = ctx.bdd.false
        for (olo, ohi), src in sources.items():
            move = ctx.bdd.false
            for c in range(plo, phi + 1):
                lo, hi = _clamp(c + olo, c + ohi, plo, phi)
                move |= ctx.eq(p, c) & value_range(ctx, p, lo, hi, primed=True)
            u |= src & move
        return u

    def velocity_part(
        self, ctx: SymbolicContext, names: Sequence[str], dom: tuple[Range, Range]
    ) -> BDDNode:
        """The velocity successors of one agent (``names = (vx, vy, act)``), clamped to ``dom``."""
        vx, vy, act = names
        (xlo, xhi), (ylo, yhi) = dom
        by_target: dict[tuple[Range, Range], BDDNode] = {}
        for jx in range(xlo, xhi + 1):
            ex = ctx.eq(vx, jx)
            for jy in range(ylo, yhi + 1):
                exy = ex & ctx.eq(vy, jy)
                for a in self.actions:
                    (sxl, sxh), (syl, syh) = self.vsucc[(jx, jy, a)]
                    key = (_clamp(sxl, sxh, xlo, xhi), _clamp(syl, syh, ylo, yhi))
                    by_target[key] = by_target.get(key, ctx.bdd.false) | (exy & ctx.eq(act, a))
        u = ctx.bdd.false
        for ((a0, a1), (b0, b1)), src in by_target.items():
            u |= (
                src
                & value_range(ctx, vx, a0, a1, primed=True)
                & value_range(ctx, vy, b0, b1, primed=True)
            )
        return u

    def collision_bdd(
        self,
        ctx: SymbolicContext,
        a: tuple[str, str],
        b: tuple[str, str],
        da: tuple[Range, Range],
        db: tuple[Range, Range],
    ) -> BDDNode:
        """``collide`` of two agents with position variables ``a = (x, y)``, ``b`` (same
        frame) and value ranges ``da``, ``db``: the staircase of :meth:`collide`."""
        u = ctx.bdd.false
        for n, b_max in enumerate(self.stair, start=1):
            u |= _within(ctx, a[0], b[0], da[0], db[0], n) & _within(
                ctx, a[1], b[1], da[1], db[1], b_max
            )
        return u


def _clamp(lo: int, hi: int, dlo: int, dhi: int) -> Range:
    lo, hi = max(lo, dlo), min(hi, dhi)
    if lo > hi:  # entirely outside: the nearest edge
        edge = dlo if hi < dlo else dhi
        return (edge, edge)
    return (lo, hi)


def value_range(ctx: SymbolicContext, name: str, lo: int, hi: int, *, primed: bool = False):  # noqa: ANN201
    """``lo <= name <= hi`` as a BDD (an integer variable)."""
    v = ctx.vars[name]
    dom = v.domain
    assert isinstance(dom, IntRange)
    lo, hi = max(lo, dom.lo), min(hi, dom.hi)
    if lo > hi:
        return ctx.bdd.false
    bits = v.pbits if primed else v.bits
    return _less_than(ctx, bits, hi - dom.lo + 1) & ~_less_than(ctx, bits, lo - dom.lo)


def value_range_set(ctx: SymbolicContext, name: str, values: Sequence[int]):  # noqa: ANN201
    """``name`` in ``values`` (runs of consecutive values as ranges)."""
    u = ctx.bdd.false
    vs = sorted(values)
    start = prev = None
    for v in [*vs, None]:
        if v is not None and prev is not None and v == prev + 1:
            prev = v
            continue
        if start is not None and prev is not None:
            u |= value_range(ctx, name, start, prev)
        start = prev = v
    return u


def _less_than(ctx: SymbolicContext, bits: Sequence[str], bound: int) -> BDDNode:
    bdd = ctx.bdd
    if bound <= 0:
        return bdd.false
    if bound >= 1 << len(bits):
        return bdd.true
    lt = bdd.false
    for k in range(len(bits)):
        x = bdd.var(bits[k])
        lt = (~x | lt) if (bound >> k) & 1 else (~x & lt)
    return lt


def _within(ctx: SymbolicContext, p: str, q: str, dp: Range, dq: Range, n: int) -> BDDNode:
    """``|p - q| <= n``."""
    u = ctx.bdd.false
    for c in range(dp[0], dp[1] + 1):
        lo, hi = max(c - n, dq[0]), min(c + n, dq[1])
        if lo <= hi:
            u |= ctx.eq(p, c) & value_range(ctx, q, lo, hi)
    return u


# ---------------------------------------------------------------- shared explicit view


class _Cells:
    """The explicit and symbolic view shared by the global and the local abstraction:
    agents ``0..n-1`` with value ranges ``doms`` and global names ``names(i)``."""

    model: CellModel
    doms: list[Domains]

    @property
    def n_agents(self) -> int:
        return len(self.doms)

    def _group(self, group: Group | None) -> Group:
        return tuple(range(self.n_agents)) if group is None else tuple(group)

    def state_variables(self, agent: AgentId) -> list[VariableDecl]:
        d = self.doms[agent]
        return [
            (f"x{agent}", IntRange(*d[0])),
            (f"y{agent}", IntRange(*d[1])),
            (f"vx{agent}", IntRange(*d[2])),
            (f"vy{agent}", IntRange(*d[3])),
        ]

    def action_variable(self, agent: AgentId) -> VariableDecl:
        return (f"act{agent}", IntRange(0, len(self.model.actions) - 1))

    def actions(self, agent: AgentId) -> tuple[int, ...]:
        return self.model.actions

    def _agent_successors(self, i: int, s: tuple, a: int) -> list[tuple[int, int, int, int]]:
        m = self.model
        d = self.doms[i]
        x, y, vx, vy = (int(v) for v in s)
        ox, oy = m.offsets[vx], m.offsets[vy]
        xs = _clamp(x + ox[0], x + ox[1], *d[0])
        ys = _clamp(y + oy[0], y + oy[1], *d[1])
        (sxl, sxh), (syl, syh) = m.vsucc[(vx, vy, a)]
        vxs, vys = _clamp(sxl, sxh, *d[2]), _clamp(syl, syh, *d[3])
        return list(
            itertools.product(
                range(xs[0], xs[1] + 1),
                range(ys[0], ys[1] + 1),
                range(vxs[0], vxs[1] + 1),
                range(vys[0], vys[1] + 1),
            )
        )

    def successors(
        self, state: State, joint_action: JointAction, group: Group | None = None
    ) -> set[State]:
        g = self._group(group)
        check_step(state, joint_action, g)
        per = [
            self._agent_successors(i, s, int(a))
            for i, s, a in zip(g, state, joint_action, strict=True)
        ]
        return {tuple(c) for c in itertools.product(*per)}

    def is_safe(self, state: State, group: Group | None = None) -> bool:
        m = self.model
        for s, t in itertools.combinations(state, 2):
            if m.collide(int(s[0]) - int(t[0]), int(s[1]) - int(t[1])):
                return False
        return True

    def is_safe_transition(
        self,
        state: State,
        joint_action: JointAction,
        next_state: State,
        group: Group | None = None,
    ) -> bool:
        return True  # collisions are a state predicate

    def propositions(self, group: Group | None = None) -> list[Proposition]:
        g = self._group(group)
        return ["collision"] + [f"collide{i}_{j}" for i, j in itertools.combinations(g, 2)]

    def label(self, state: State, group: Group | None = None) -> frozenset[Proposition]:
        g = self._group(group)
        m = self.model
        out = set()
        for (i, s), (j, t) in itertools.combinations(zip(g, state, strict=True), 2):
            if m.collide(int(s[0]) - int(t[0]), int(s[1]) - int(t[1])):
                out |= {f"collide{i}_{j}", "collision"}
        return frozenset(out)

    def valuation(self, state: State, group: Group | None = None) -> Valuation:
        out: dict[str, Value] = {}
        for i, s in zip(self._group(group), state, strict=True):
            out[f"x{i}"], out[f"y{i}"], out[f"vx{i}"], out[f"vy{i}"] = (int(v) for v in s)
        return out

    # ------------------------------------------------------------ symbolic view
    def declare(self, ctx: SymbolicContext, group: Group | None = None) -> None:
        """Declare the group's variables agent by agent (``x, y, vx, vy, act``)."""
        declare_group(self, ctx, group)  # type: ignore[arg-type]

    def transition_relation(
        self, ctx: SymbolicContext, group: Group | None = None
    ) -> list[BDDNode]:
        """Three parts per agent (``x``, ``y``, velocity; :meth:`CellModel.agent_parts`)."""
        self.declare(ctx, group)
        parts = []
        for i in self._group(group):
            names = (f"x{i}", f"y{i}", f"vx{i}", f"vy{i}", f"act{i}")
            parts += self.model.agent_parts(ctx, names, self.doms[i])
        return parts

    def _pair(self, ctx: SymbolicContext, i: int, j: int) -> BDDNode:
        di, dj = self.doms[i], self.doms[j]
        return self.model.collision_bdd(
            ctx, (f"x{i}", f"y{i}"), (f"x{j}", f"y{j}"), (di[0], di[1]), (dj[0], dj[1])
        )

    def safe_states(self, ctx: SymbolicContext, group: Group | None = None) -> StateBDD:
        """No two agents of the group may collide (the staircase, pair by pair)."""
        g = self._group(group)
        self.declare(ctx, g)
        u = ctx.invariant([n for i in g for n, _ in self.state_variables(i)])
        for i, j in itertools.combinations(g, 2):
            u &= ~self._pair(ctx, i, j)
        return u

    def safe_transitions(self, ctx: SymbolicContext, group: Group | None = None) -> list[BDDNode]:
        return []

    def proposition(
        self, ctx: SymbolicContext, name: Proposition, group: Group | None = None
    ) -> StateBDD:
        """``collision`` or ``collide{i}_{j}`` as a BDD.

        Raises:
            ShieldError: an unknown proposition, or one about agents outside the group.
        """
        g = self._group(group)
        check_proposition(name, self.propositions(g), g)
        self.declare(ctx, g)
        if name == "collision":
            u = ctx.bdd.false
            for i, j in itertools.combinations(g, 2):
                u |= self._pair(ctx, i, j)
            return u
        a, b = name[len("collide") :].split("_")
        return self._pair(ctx, int(a), int(b))


# ---------------------------------------------------------------- the global abstraction


class ParticleAbstraction(_Cells):
    """N identical mpe2 agents as a finite abstraction (module docstring).

    Implements :class:`~mbds_formal.envs.abstraction.LocalizableAbstraction`.

    Args:
        physics: the world's constants (:meth:`ParticlePhysics.from_world`).
        n_agents: number of agents (>= 1).
        position_resolution, velocity_resolution: cell sides in world units (per second
            for velocities).
        clearance: extra distance the collision predicate keeps (world units).
        extent: the global frame's half width (world units): positions outside
            ``[-extent, extent)`` have no global abstract state.
        brake: whether action 5 is the brake (else 5 actions).
        model: the cell tables to use instead of the ones built from ``physics`` at
            these resolutions (the learned abstraction passes its own,
            :class:`mbds_formal.models.abstraction.LearnedAbstraction`); its own
            resolutions and brake flag then hold.
        horizon: the steps the coasting fallback covers (:meth:`CellModel.coast_tail`;
            the envs pass their episode length). Unused with the brake.
        rest_cells: velocity cells per sign in ``(0, h_v]`` (:func:`rest_cells_for`;
            default 1 with the brake, 6 without).

    Raises:
        ShieldError: ``n_agents < 1``, an impossible resolution, a bad extent or horizon.
    """

    def __init__(
        self,
        physics: ParticlePhysics,
        n_agents: int,
        *,
        position_resolution: float = 0.05,
        velocity_resolution: float = 0.25,
        clearance: float = 0.01,
        extent: float = 8.0,
        brake: bool = True,
        model: CellModel | None = None,
        horizon: int = DEFAULT_HORIZON,
        rest_cells: int | None = None,
    ) -> None:
        if isinstance(n_agents, bool) or not isinstance(n_agents, int) or n_agents < 1:
            raise ShieldError(f"a particle world needs at least one agent, not {n_agents!r}")
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ShieldError(f"the fallback's horizon is a number of steps >= 1, not {horizon!r}")
        self.horizon = horizon
        self.model = model or CellModel(
            physics,
            position_resolution=position_resolution,
            velocity_resolution=velocity_resolution,
            clearance=clearance,
            brake=brake,
            rest_cells=rest_cells,
        )
        if not (isinstance(extent, (int, float)) and math.isfinite(extent) and extent > 0):
            raise ShieldError(f"extent must be a positive number of world units, not {extent!r}")
        self.cells = math.ceil(extent / self.model.hp)
        if self.cells > _MAX_CELLS:
            raise ShieldError(
                f"extent {extent} at position_resolution {self.model.hp} needs {self.cells} "
                f"cells per axis (at most {_MAX_CELLS}): use a coarser resolution"
            )
        self.physics = physics
        self.extent = float(extent)
        n = self.model.nv
        d: Domains = (
            (-self.cells, self.cells - 1),
            (-self.cells, self.cells - 1),
            (-n, n),
            (-n, n),
        )
        self.doms = [d] * n_agents
        self._localizers: dict[int, ParticleLocalizer] = {}
        self._savable_tables: PairwiseTables | None = None
        self._box_offsets: dict[tuple[int, int, int], tuple[int, int, int, int]] = {}

    def spec_params(self) -> dict[str, int]:
        """The integer parameters of ``specs/mpe/*.ltl`` for this abstraction."""
        return {
            "N": self.n_agents,
            "CELLS": self.cells,
            "VCELLS": self.model.nv,
            "Q2": self.model.q2,
            "C": self.model.c,
        }

    def abstract(self, concrete: object) -> State:
        """``(positions, velocities)`` (two ``(N, 2)`` arrays, world units) as an abstract state.

        Raises:
            ShieldError: wrong shapes, a position outside the frame, or a speed above the
                abstraction's velocity cells.
        """
        try:
            pair: tuple = tuple(concrete)  # type: ignore[arg-type]
            pos = np.asarray(pair[0], dtype=np.float64)
            vel = np.asarray(pair[1], dtype=np.float64)
        except (TypeError, ValueError, IndexError):
            raise ShieldError("a concrete particle state is (positions, velocities)") from None
        if pos.shape != (self.n_agents, 2) or vel.shape != (self.n_agents, 2):
            raise ShieldError(
                f"expected positions and velocities of shape ({self.n_agents}, 2), got "
                f"{pos.shape} and {vel.shape}"
            )
        m = self.model
        out = []
        for i in range(self.n_agents):
            x, y = m.position_cell(pos[i, 0]), m.position_cell(pos[i, 1])
            vx, vy = m.velocity_cell(vel[i, 0]), m.velocity_cell(vel[i, 1])
            if not (-self.cells <= x < self.cells and -self.cells <= y < self.cells):
                raise ShieldError(
                    f"agent {i} at ({pos[i, 0]:.3f}, {pos[i, 1]:.3f}) left the frame "
                    f"[-{self.extent}, {self.extent})^2: build the abstraction with a larger extent"
                )
            if max(abs(vx), abs(vy)) > m.nv:
                raise ShieldError(
                    f"agent {i} moves at ({vel[i, 0]:.3f}, {vel[i, 1]:.3f}), beyond the "
                    f"velocity cells (|v| <= {m.velocity_top():.3f} per axis)"
                )
            out.append((x, y, vx, vy))
        return tuple(out)

    # ------------------------------------------------------------ localization
    min_cluster_radius = 2
    """Radius 2 = one step each: agents of different groups cannot collide in one step."""

    lone_agent_free = True
    """The built-in predicate is pairwise and a local view's successors are clamped into
    its ranges, so the k-step game of one agent carrying no obligation allows every
    action (tested): group shields skip its synthesis
    (:mod:`mbds_formal.shields.local`)."""

    def savable(self, state: State) -> bool:
        """Whether ``state`` is safe and every pair of agents in it satisfies the fallback's
        terminal condition ``T`` (:meth:`PairwiseTables.brake_invariant`): both braking
        to rest, or without the brake both coasting for :attr:`horizon` steps, never
        collide. The envs draw start states until this holds. With the brake every safe
        state at rest is savable (braking at rest stays exactly put); without it a pair at
        rest needs a cell or two more than the collision distance, the drift its
        contact-force disturbance can cause (:meth:`CellModel.coast_tail`).

        Pairs whose fallback extents cannot touch (:func:`touching` on the boxes of
        :meth:`CellModel.stop_box`) satisfy ``T`` at once; the others are checked one by one."""
        if not self.is_safe(state):
            return False
        m = self.model
        rows = []
        for s in state:
            x, y, vx, vy = (int(v) for v in s)
            stop = m.stop_box(vx, vy, self.horizon)
            if stop is None:
                return False
            (xl, xh), (yl, yh) = stop[:2]
            rows.append((x + xl, x + xh, y + yl, y + yh))
        boxes = np.array(rows, dtype=np.int64).reshape(len(rows), 4)
        close = np.argwhere(np.triu(touching(boxes, m.q2), 1))
        if len(close) == 0:
            return True
        if self._savable_tables is None:
            self._savable_tables = PairwiseTables(m, 1, terminal=True, horizon=self.horizon)
        tables = self._savable_tables
        for i, j in close:
            a, b = state[int(i)], state[int(j)]
            p = (int(b[0]) - int(a[0]), int(b[1]) - int(a[1]))
            if not tables.brake_invariant(p, (int(a[2]), int(a[3])), (int(b[2]), int(b[3]))):
                return False
        return True

    def _boxes(self, state: State, t: int) -> np.ndarray:
        m = self.model
        offs = self._box_offsets
        rows = []
        for s in state:
            x, y, vx, vy = (int(v) for v in s)
            key = (vx, vy, t)
            o = offs.get(key)
            if o is None:
                (xl, xh), (yl, yh), _, _ = m.reach(vx, vy, t)
                # and the fallback's reach (braking or coasting): a tail that does not end
                # (never at the default resolutions) may go anywhere: such an agent is
                # grouped with every other
                stop = m.stop_box(vx, vy, self.horizon)
                far = 4 * _MAX_CELLS
                (sxl, sxh), (syl, syh) = ((-far, far), (-far, far)) if stop is None else stop[:2]
                xl, xh, yl, yh = min(xl, sxl), max(xh, sxh), min(yl, syl), max(yh, syh)
                o = offs[key] = (xl, xh, yl, yh)
            rows.append((x + o[0], x + o[1], y + o[2], y + o[3]))
        return np.array(rows, dtype=np.int64).reshape(len(rows), 4)

    def cluster(self, state: State, radius: int) -> list[Group]:
        """Connected components of "the cells the two agents reach within ``ceil(radius/2)``
        steps may collide" (``radius = 2k``: their k-step reachable sets can touch). With
        the brake, an agent's cells also cover its :meth:`CellModel.stop_box` (one step with
        any action, then braking to rest), so two agents of different groups are never
        constrained by the brake fallback's pair tables either."""
        t = max(1, math.ceil(radius / 2))
        b = self._boxes(tuple(state), t)
        n = len(b)
        near = touching(b, self.model.q2)
        parent = list(range(n))

        def find(a: int) -> int:
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        for i, j in zip(*np.nonzero(np.triu(near, 1)), strict=True):
            ri, rj = find(int(i)), find(int(j))
            if ri != rj:
                parent[max(ri, rj)] = min(ri, rj)
        comps: dict[int, list[int]] = {}
        for i in range(n):
            comps.setdefault(find(i), []).append(i)
        return sorted(tuple(g) for g in comps.values())

    def local_view(self, group: Group, state: State, k: int) -> ParticleLocalView:
        """The group's game over what it reaches within ``k`` steps (module docstring)."""
        loc = self._localizers.get(k)
        if loc is None:
            loc = self._localizers[k] = ParticleLocalizer(self, k)
        return loc.view(tuple(group), tuple(state))


# ---------------------------------------------------------------- local views


class LocalParticleAbstraction(_Cells):
    """Agents ``0..m-1`` of a group, with value ranges ``doms`` in a frame whose origin is
    the global cell ``origin`` (velocities are absolute). Implements
    :class:`~mbds_formal.envs.abstraction.FiniteAbstraction` and compiles spec atoms over
    the global variables (:meth:`compile_atom`).

    Args:
        model: the cell tables.
        doms: per agent, the ranges of ``x, y`` (relative to ``origin``) and ``vx, vy``.
        globals_: ``(global agent ids, origin cell (x, y))``.
    """

    def __init__(
        self, model: CellModel, doms: Sequence[Domains], globals_: tuple[Group, tuple[int, int]]
    ) -> None:
        self.model = model
        self.doms = list(doms)
        self.globals = globals_

    def abstract(self, concrete: object) -> State:
        """A state already in local values, checked against the ranges."""
        state = tuple(tuple(int(v) for v in s) for s in concrete)  # type: ignore[attr-defined]
        for i, s in enumerate(state):
            if not all(lo <= v <= hi for v, (lo, hi) in zip(s, self.doms[i], strict=True)):
                raise ShieldError(f"local state {s} of agent {i} outside its ranges {self.doms[i]}")
        return state

    def compile_atom(
        self, ctx: SymbolicContext, atom: Formula, group: Group | None = None, *, primed: bool
    ) -> BDDNode:
        """A spec atom over global variables (``x{g}``: agent ``g``'s global cell) as a BDD
        over the local ones: evaluated on every combination of the values of the local
        variables it mentions.

        Raises:
            ShieldError: the atom mentions an agent outside the group.
        """
        ids, (ox, oy) = self.globals
        local_of = {g: n for n, g in enumerate(ids)}
        names = sorted(variables_of(atom))
        cols = []
        for v in names:
            kind = v.rstrip("0123456789")
            num = v[len(kind) :]
            if kind not in ("x", "y", "vx", "vy") or not num or int(num) not in local_of:
                raise ShieldError(f"atom over {v}, not a variable of group {ids}")
            n = local_of[int(num)]
            axis = ("x", "y", "vx", "vy").index(kind)
            lo, hi = self.doms[n][axis]
            shift = (ox, oy, 0, 0)[axis]
            cols.append((f"{kind}{n}", [(c, c + shift) for c in range(lo, hi + 1)]))
        self.declare(ctx, group)
        u = ctx.bdd.false
        for combo in itertools.product(*(vals for _, vals in cols)):
            val: dict[str, Value] = {v: g for v, (_loc, g) in zip(names, combo, strict=True)}
            if eval_formula(atom, val):
                cube = ctx.bdd.true
                for (lname, _), (loc, _g) in zip(cols, combo, strict=True):
                    cube &= ctx.eq(lname, loc, primed=primed)
                u |= cube
        return u


@dataclass(frozen=True, eq=False)
class ParticleLocalView:
    """One group's local abstraction, anchored at the group's cells.

    Attributes:
        abstraction: the :class:`LocalParticleAbstraction` (agents ``0..m-1`` = the group).
        key: what the local game depends on: ``k`` and, per agent, its cell relative to
            the first agent's and its velocity cells.
        position: the origin (the first agent's global cell).
        anchor: the local state of the group's state.
        query_vars: every local state variable (a global state fixes them all).
        memory_estimate: bytes for the group game's BDD manager.
    """

    abstraction: LocalParticleAbstraction
    key: tuple
    position: tuple[int, int]
    anchor: State
    query_vars: tuple[str, ...]
    memory_estimate: int
    _seen: dict = field(default_factory=dict, compare=False, repr=False)
    _tables: GroupTables | None = field(default=None, compare=False, repr=False)
    _brake_tables: GroupTables | None = field(default=None, compare=False, repr=False)

    def explicit_tables(self, terminal: bool) -> GroupTables | None:
        """The group's tables in closed form for the built-in predicate
        (:class:`PairwiseTables`): without the terminal condition at ``k <= 2``; with it,
        the brake fallback at every ``k`` (with the brake); ``None`` where they do not
        apply (the shields then synthesize the game)."""
        return self._brake_tables if terminal else self._tables

    def to_local(self, state: State) -> tuple[int, ...] | None:
        """The local values (in :attr:`query_vars` order) of a global group state, or
        ``None`` if an agent is outside its ranges."""
        hit = self._seen.get(state, False)
        if hit is not False:
            return hit
        ox, oy = self.position
        out: list[int] = []
        local: tuple[int, ...] | None = None
        for s, d in zip(state, self.abstraction.doms, strict=True):
            vals = (int(s[0]) - ox, int(s[1]) - oy, int(s[2]), int(s[3]))
            if not all(lo <= v <= hi for v, (lo, hi) in zip(vals, d, strict=True)):
                break
            out += vals
        else:
            local = tuple(out)
        if len(self._seen) >= 4096:
            self._seen.clear()
        self._seen[state] = local
        return local


class PairwiseTables:
    """The bounded game of a group of particles, solved in closed form for ``k <= 2``
    (the built-in collision predicate only), as the tables of every group of every size.

    Why it is exact. Positions move with the *old* velocity, so the successor positions
    of a state do not depend on the action, and safety only reads positions. Write
    ``B = p + Δ(v)`` for the cell differences a pair can have one step after relative
    cell ``p`` with velocity cells ``v`` (``Δ``: the second agent's offsets minus the
    first's, :meth:`CellModel.offsets`). Then, at ``j = k - t`` steps to go:

    - ``j = 1``: every joint action is safe iff ``p`` and every point of ``B`` are safe
      (the last action cannot change where the agents are one step later);
    - ``j = 2``: joint action ``(a, b)`` is safe iff ``p`` and ``B`` are safe and so is
      ``B + Δ(V)``, ``V`` the velocity cells the agents can have after ``(a, b)``
      (:attr:`CellModel.vsucc`): the hull, per axis, of the offsets' differences over
      ``V`` (offsets are monotone in the velocity cell, so the union of the boxes is
      their hull). A box is safe iff its point nearest ``(0, 0)`` is (the collision
      predicate is monotone in ``|dx|`` and ``|dy|``).

    Both conditions are conjunctions over the pairs of the group of constraints on one
    pair each, and the successors are products over agents, so a joint action of a group
    is safe iff each pair's actions are safe for that pair: the group's tables are the
    pairs' tables (no game over the group is built). For ``k >= 3`` an intermediate
    choice couples the pairs and the shields synthesize the game (no tables here).
    Tested against the synthesized k-step shields on sampled pairs and triples.

    The terminal condition (``terminal=True``, with the brake): the brake fallback.
    A bounded game with no terminal condition can steer into a state from which no
    action is safe one step past its horizon (measured: ``docs/particles.md``). Let
    ``T`` be "if both agents brake from now on, they never collide": the brake is
    deterministic up to the cells, and :meth:`CellModel.brake_tail` bounds every brake
    trajectory of a velocity box until it is exactly at rest. ``(a, b)`` is allowed iff
    ``p`` and ``B`` are safe and ``T`` holds at every successor of ``(a, b)``: the
    relative boxes ``B + tail_1(n) - tail_0(n)`` are safe for every ``n``, the tails
    taken from the velocity cells after ``(a, b)``. ``T`` is a controlled invariant:
    from a state in ``T``, braking now keeps the pair in ``T`` (its tail is a suffix
    of the one before), so a group whose pairs all satisfy ``T`` always has a safe
    joint action, every agent braking, and every start at rest is in ``T``. The group
    condition is again the pairs' conjunction (``T`` of a group is ``T`` of each pair,
    the tails are per agent), so this is exact for the one-step game into ``T``. It
    does not read ``k``: for ``k > 1`` it is a sound under-approximation of the k-step
    game into ``T`` (its answer is winning there: brake for the remaining steps), and
    ``k`` still sets the groups' reach. Checked against an explicit search of the
    abstraction's brake successors, and in closed loop on mpe2's physics.
    """

    def __init__(
        self, model: CellModel, k: int, *, terminal: bool = False, horizon: int = DEFAULT_HORIZON
    ) -> None:
        if not terminal and not 1 <= k <= 2:
            raise ShieldError(f"closed-form particle tables exist for k <= 2 only, not k = {k}")
        if k < 1:
            raise ShieldError(f"k must be >= 1, not {k}")
        self.model = model
        self.k = k
        self.terminal = terminal
        self.horizon = int(horizon)
        self.fallback = BRAKE if model.brake else 0
        """The fallback's action: the brake, or coasting (mpe2's action 0, no force)."""
        self.actions = model.actions
        self._pairs: dict[tuple, frozenset[tuple[int, int]]] = {}
        self._hull: dict[tuple[Range, Range], Range] = {}
        self._tail_arrays: dict[tuple[int, int], tuple] = {}
        self._every: dict[tuple, frozenset[tuple[int, int]]] = {}
        self._sets: dict[bytes, frozenset[tuple[int, int]]] = {}
        self._pads: dict[tuple[tuple[int, int], int], np.ndarray] = {}
        self._extents: dict[tuple[int, tuple[int, int]], tuple[int, int, int, int] | None] = {}

    def _delta(self, j0: int, j1: int) -> Range:
        o0, o1 = self.model.offsets[j0], self.model.offsets[j1]
        return (o1[0] - o0[1], o1[1] - o0[0])

    def _delta_hull(self, r0: Range, r1: Range) -> Range:
        """The hull of ``Δ`` over velocity cells ``r0`` (first agent) and ``r1`` (second)."""
        key = (r0, r1)
        hit = self._hull.get(key)
        if hit is None:
            ds = [
                self._delta(j0, j1)
                for j0 in range(r0[0], r0[1] + 1)
                for j1 in range(r1[0], r1[1] + 1)
            ]
            hit = self._hull[key] = (min(d[0] for d in ds), max(d[1] for d in ds))
        return hit

    def _box_safe(self, bx: Range, by: Range) -> bool:
        cx = 0 if bx[0] <= 0 <= bx[1] else min(abs(bx[0]), abs(bx[1]))
        cy = 0 if by[0] <= 0 <= by[1] else min(abs(by[0]), abs(by[1]))
        return not self.model.collide(cx, cy)

    def extent(self, j: int, v: tuple[int, int]) -> tuple[int, int, int, int] | None:
        """Where an agent in velocity cells ``v`` can be, as cell offsets ``xlo, xhi, ylo,
        yhi`` from its cell, for :meth:`GroupTables.constraints`' quick test (two agents
        whose extents cannot touch constrain nothing): with the terminal condition, its
        :meth:`CellModel.stop_box` (now, one step on with any action, then braking to
        rest; ``None`` where a tail does not come to rest); without it, its
        :meth:`CellModel.reach` within ``j`` steps (memoised)."""
        key = (j, v)
        if key in self._extents:
            return self._extents[key]
        m = self.model
        box = m.stop_box(v[0], v[1], self.horizon) if self.terminal else m.reach(v[0], v[1], j)
        out = None if box is None else (box[0][0], box[0][1], box[1][0], box[1][1])
        self._extents[key] = out
        return out

    def pair(self, j: int, p: tuple[int, int], v0: tuple[int, int], v1: tuple[int, int]):  # noqa: ANN201
        """The safe ``(a, b)`` of a pair at relative cell ``p`` with velocity cells
        ``v0``, ``v1``, ``j`` steps before the horizon (memoised)."""
        key = (0 if self.terminal else j, p, v0, v1)
        hit = self._pairs.get(key)
        if hit is not None:
            return hit
        m = self.model
        dx, dy = self._delta(v0[0], v1[0]), self._delta(v0[1], v1[1])
        bx, by = (p[0] + dx[0], p[0] + dx[1]), (p[1] + dy[0], p[1] + dy[1])
        acts = self.actions
        if m.collide(*p) or not self._box_safe(bx, by):
            hit = frozenset()
        elif self.terminal:
            hit = self._brake_safe(bx, by, v0, v1)
        elif j == 1:
            hit = frozenset(itertools.product(acts, acts))
        else:
            ok = []
            for a in acts:
                (ax, ay) = m.vsucc[(v0[0], v0[1], a)]
                for b in acts:
                    (cx, cy) = m.vsucc[(v1[0], v1[1], b)]
                    hx, hy = self._delta_hull(ax, cx), self._delta_hull(ay, cy)
                    if self._box_safe(
                        (bx[0] + hx[0], bx[1] + hx[1]), (by[0] + hy[0], by[1] + hy[1])
                    ):
                        ok.append((a, b))
            hit = frozenset(ok)
        if len(self._pairs) >= 1 << 18:
            self._pairs.clear()
        self._pairs[key] = hit
        return hit

    def _tails_safe(self, bx: Range, by: Range, t0: list, t1: list, start: int) -> bool:
        """Whether the relative boxes ``(bx, by) + tail_1(n) - tail_0(n)`` are safe for every
        ``n >= start`` (a shorter tail holds its last entry: at rest)."""
        for n in range(start, max(len(t0), len(t1))):
            (x0, y0), (x1, y1) = t0[min(n, len(t0) - 1)], t1[min(n, len(t1) - 1)]
            if not self._box_safe(
                (bx[0] + x1[0] - x0[1], bx[1] + x1[1] - x0[0]),
                (by[0] + y1[0] - y0[1], by[1] + y1[1] - y0[0]),
            ):
                return False
        return True

    def brake_invariant(self, p: tuple[int, int], v0: tuple[int, int], v1: tuple[int, int]) -> bool:
        """``T`` at a pair state: relative cell ``p``, velocity cells ``v0``, ``v1``: both
        agents taking the fallback from now on (braking; without the brake, coasting for
        :attr:`horizon` steps) never collide (class docstring)."""
        m = self.model
        t0 = m.fallback_tail((v0[0], v0[0]), (v0[1], v0[1]), self.horizon)
        t1 = m.fallback_tail((v1[0], v1[0]), (v1[1], v1[1]), self.horizon)
        if t0 is None or t1 is None:
            return False
        return self._tails_safe((p[0], p[0]), (p[1], p[1]), t0, t1, 0)

    def _brake_tails(self, v: tuple[int, int]) -> tuple:
        """The brake tails after each action from velocity cells ``v``, as arrays
        (memoised): which actions have a tail that comes to rest; the tails, each padded
        with its last entry to the longest, as ``(action, n, (xlo, xhi, ylo, yhi))``; and
        their hull over every action with a tail and every ``n >= 1``."""
        hit = self._tail_arrays.get(v)
        if hit is None:
            m = self.model
            tails = [m.fallback_tail(*m.vsucc[(v[0], v[1], a)], self.horizon) for a in self.actions]
            has = np.array([t is not None for t in tails])
            length = max([len(t) for t in tails if t is not None] + [1])
            arr = np.zeros((len(tails), length, 4), dtype=np.int64)
            for i, t in enumerate(tails):
                if t is not None:
                    for n in range(length):
                        (xl, xh), (yl, yh) = t[min(n, len(t) - 1)]
                        arr[i, n] = (xl, xh, yl, yh)
            rest = arr[has, 1:] if length > 1 and has.any() else arr[has]
            hull = None
            if rest.size:
                hull = (
                    int(rest[..., 0].min()),
                    int(rest[..., 1].max()),
                    int(rest[..., 2].min()),
                    int(rest[..., 3].max()),
                )
            hit = self._tail_arrays[v] = (has, arr, hull)
        return hit

    def _padded(self, v: tuple[int, int], length: int) -> np.ndarray:
        """:meth:`_brake_tails`' tails from ``v``, each holding its last entry up to
        ``length`` (memoised)."""
        key = (v, length)
        hit = self._pads.get(key)
        if hit is None:
            arr = self._brake_tails(v)[1]
            hit = np.pad(arr, ((0, 0), (0, length - arr.shape[1]), (0, 0)), mode="edge")
            if len(self._pads) >= 1 << 12:
                self._pads.clear()
            self._pads[key] = hit
        return hit

    def _brake_safe(
        self, bx: Range, by: Range, v0: tuple[int, int], v1: tuple[int, int]
    ) -> frozenset[tuple[int, int]]:
        """The ``(a, b)`` after which both agents braking forever stay safe, from relative
        cells ``bx * by`` one step on (``terminal=True``, class docstring; ``n = 0`` is
        ``B`` itself, which :meth:`pair` has checked).

        The same check as :meth:`_tails_safe` for every ``(a, b)`` at once, on arrays
        (tested equal to it, one ``(a, b)`` at a time): first on the hull of both agents'
        tails (safe there: every ``(a, b)`` whose tails come to rest is safe), then per
        ``(a, b)`` and ``n``."""
        has0, t0, h0 = self._brake_tails(v0)
        has1, t1, h1 = self._brake_tails(v1)
        acts = self.actions
        if h0 is None or h1 is None:
            return frozenset()
        if self._box_safe(
            (bx[0] + h1[0] - h0[1], bx[1] + h1[1] - h0[0]),
            (by[0] + h1[2] - h0[3], by[1] + h1[3] - h0[2]),
        ):
            key = (v0, v1)
            every = self._every.get(key)
            if every is None:
                every = self._every[key] = frozenset(
                    (a, b)
                    for a, ok0 in zip(acts, has0, strict=True)
                    if ok0
                    for b, ok1 in zip(acts, has1, strict=True)
                    if ok1
                )
            return every
        length = max(t0.shape[1], t1.shape[1])
        if t0.shape[1] < length:
            t0 = self._padded(v0, length)
        if t1.shape[1] < length:
            t1 = self._padded(v1, length)
        # n = 0 is B itself (checked); a tail of length 1 repeats its last entry: B again
        a0, a1 = t0[:, None, 1:, :], t1[None, :, 1:, :]
        q2 = self.model.q2

        def gap(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
            # cells between 0 and [lo, hi], less one (CellModel.collide): lo > 0 gives lo,
            # hi < 0 gives -hi, an interval holding 0 gives 0
            return np.maximum(np.maximum(lo, -hi) - 1, 0)

        mx = gap(bx[0] + a1[..., 0] - a0[..., 1], bx[1] + a1[..., 1] - a0[..., 0])
        my = gap(by[0] + a1[..., 2] - a0[..., 3], by[1] + a1[..., 3] - a0[..., 2])
        ok = ~(mx * mx + my * my < q2).any(axis=2) & has0[:, None] & has1[None, :]
        key = ok.tobytes()
        hit = self._sets.get(key)
        if hit is None:
            # one frozenset per table: the group search memoises its own tables by it
            hit = frozenset((acts[i], acts[j]) for i, j in zip(*np.nonzero(ok), strict=True))
            if len(self._sets) >= 1 << 14:
                self._sets.clear()
            self._sets[key] = hit
        return hit


class GroupTables(PairConstraintTables):
    """:class:`PairwiseTables` for one group size, queried at a local group state (the
    flat ``x0, y0, vx0, vy0, x1, ...`` of :meth:`ParticleLocalView.to_local`): the
    ``explicit tables`` of :mod:`mbds_formal.shields.local` (the search over the pairs:
    :class:`~mbds_formal.envs.pairwise.PairConstraintTables`)."""

    def __init__(
        self, tables: PairwiseTables, size: int, plain: PairwiseTables | None = None
    ) -> None:
        super().__init__(tables.actions, size)
        self.tables = tables
        self.plain = plain
        """With the coasting fallback: the tables without the terminal condition, for
        the pairs that do not satisfy it yet (:meth:`constraints`)."""
        self.k = tables.k
        self.pairs = list(itertools.combinations(range(size), 2))
        self.fallback: int | None = tables.fallback if tables.terminal else None
        """The terminal condition's plan (:mod:`mbds_formal.shields.local`): brake, or
        coast; ``None`` without the terminal condition."""

    def constraints(self, t: int, local: tuple) -> Constraints:
        """The pairs' tables at ``local``, time ``t``, leaving out the pairs that allow
        every joint action (they constrain nothing). Pairs whose :meth:`PairwiseTables.
        extent` boxes cannot touch are left out at once, all pairs together on arrays
        (``touching``): their relative box of everywhere the two can be is safe, and it
        holds every box :meth:`PairwiseTables.pair` checks (with the terminal condition,
        every box :meth:`PairwiseTables._brake_safe` checks; without it, ``p``, ``B`` and
        ``B + Δ(V)``; tested); the rest are looked up."""
        j = self.k - t
        tab = self.tables
        ag = [local[4 * i : 4 * i + 4] for i in range(self.size)]
        far = 4 * _MAX_CELLS  # an extent that is None is everywhere
        rows = []
        for x, y, vx, vy in ag:
            e = tab.extent(j, (vx, vy))
            if e is None:
                rows.append((x - far, x + far, y - far, y + far))
            else:
                rows.append((x + e[0], x + e[1], y + e[2], y + e[3]))
        near = touching(np.array(rows, dtype=np.int64), tab.model.q2)
        every = len(tab.actions) ** 2
        cons = {}
        for i, n in self.pairs:
            if not near[i, n]:
                continue
            p = (ag[n][0] - ag[i][0], ag[n][1] - ag[i][1])
            v0, v1 = (ag[i][2], ag[i][3]), (ag[n][2], ag[n][3])
            if self.plain is not None and not tab.brake_invariant(p, v0, v1):
                # coasting: a pair the abstraction cannot certify yet (a crowded start)
                # plays the plain k-step game until it can; certified pairs stay so
                ok = self.plain.pair(j, p, v0, v1)
            else:
                ok = tab.pair(j, p, v0, v1)
            if len(ok) < every:
                cons[(i, n)] = ok
        return cons


class ParticleLocalizer:
    """Builds the :class:`ParticleLocalView` of groups for look-ahead ``k`` (cached)."""

    def __init__(self, base: ParticleAbstraction, k: int) -> None:
        self.base: ParticleAbstraction = weakref.proxy(base)
        self.model = base.model
        self.k = k
        self._views: dict[tuple[Group, State], ParticleLocalView] = {}
        self.pairwise = PairwiseTables(self.model, k) if k <= 2 else None
        self.braking = PairwiseTables(self.model, k, terminal=True, horizon=base.horizon)
        self._tables: dict[tuple[bool, int], GroupTables] = {}
        self._names: dict[int, tuple[str, ...]] = {}

    def _group_tables(self, terminal: bool, size: int) -> GroupTables | None:
        pair = self.braking if terminal else self.pairwise
        if pair is None:
            return None
        hit = self._tables.get((terminal, size))
        if hit is None:
            # without the brake the terminal condition (coasting) is one the abstraction
            # cannot always certify at a start: uncertified pairs play the plain game
            plain = self.pairwise if terminal and not self.model.brake else None
            hit = self._tables[(terminal, size)] = GroupTables(pair, size, plain)
        return hit

    def view(self, group: Group, state: State) -> ParticleLocalView:
        hit = self._views.get((group, state))
        if hit is not None:
            return hit
        m = self.model
        ox, oy = int(state[0][0]), int(state[0][1])
        doms: list[Domains] = []
        rel = []
        for s in state:
            x, y, vx, vy = int(s[0]) - ox, int(s[1]) - oy, int(s[2]), int(s[3])
            (xl, xh), (yl, yh), vxr, vyr = m.reach(vx, vy, self.k)
            doms.append(((x + xl, x + xh), (y + yl, y + yh), vxr, vyr))
            rel.append((x, y, vx, vy))
        local = LocalParticleAbstraction(m, doms, (group, (ox, oy)))
        anchor = tuple(rel)
        qv = self._names.get(len(group))
        if qv is None:  # the names depend on the size only
            qv = tuple(n for i in range(len(group)) for n, _ in local.state_variables(i))
            self._names[len(group)] = qv
        memory = _MEMORY_BY_SIZE[min(len(group), len(_MEMORY_BY_SIZE)) - 1]
        view = ParticleLocalView(
            local,
            (self.k, anchor),
            (ox, oy),
            anchor,
            qv,
            memory,
            {},
            self._group_tables(False, len(group)),
            self._group_tables(True, len(group)),
        )
        if len(self._views) >= 1 << 14:
            self._views.clear()
        self._views[(group, state)] = view
        return view
