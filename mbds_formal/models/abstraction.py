"""The learned abstraction: the particle abstraction's cells with a calibrated world
model's successors in place of the known physics.

:class:`~mbds_formal.envs.particle_abstraction.ParticleAbstraction` builds its cell
tables from mpe2's equations (interval arithmetic on the cells). Here the same tables
come from a learned model, so that every shielding scheme (centralized, factored,
dynamic, the k-step game, the explicit tables) runs on it unchanged:

- **Velocity successors.** For each velocity cell box ``(jx, jy)`` and action ``a``, a
  sound bound of the predicted next velocity over *every* velocity in the box: the
  cell is cut into ``8 x 8`` sub-boxes and each is bounded by the mean-value form
  (:func:`mean_value_boxes`: the value at the centre plus an interval enclosure of the
  network's Jacobian times the half-width), intersected with plain interval bound
  propagation (:meth:`~mbds_formal.models.world.WorldModel.predict_boxes`). Plain
  propagation alone is far too loose (measured on a trained 32x64x32 model: the next
  velocity of the cell ``(0, 0.25]^2`` under "right" bounded to ``[-1.58, 1.51]``, where
  samples give ``[0.50, 0.69]``; with 8 x 8 sub-boxes and the mean-value form
  ``[0.47, 0.71]``); that box is inflated by the calibrated
  residual radius (:class:`~mbds_formal.models.conformal.Calibration`) and rounded out to
  velocity cells.
- **Position offsets** are kinematics, not dynamics: mpe2 moves a position by the
  *current* velocity, ``x' = x + v dt``, so the next position is known exactly from the
  state (the frame time ``dt`` is the env's), and the offsets are the given
  abstraction's (:func:`~mbds_formal.envs.particles.position_offsets`). What is
  unknown, and learned, is the next velocity: damping, mass, the action's force, the
  contact forces. The model also predicts the displacement ``dx``; that output is
  calibrated and checked with the others (it tells whether the model learned the
  kinematics) but the abstraction does not need it. Taking it from the model instead
  would cost one position cell either way for an agent at rest (the radius is never
  exactly 0), which makes every start next to another agent unsavable.
- **The velocity domain** is not taken from the physics (the learner does not know the
  terminal speed): it is the smallest square of velocity cells ``[-nv, nv]^2`` that the
  inflated successors never leave (grown from ``nv = 1`` until it is invariant). A
  covered trajectory from rest therefore never leaves it.
- **What is still given**: the agents' radius (the collision predicate is geometry, as
  in the paper, where agents know their sizes), the frame time ``dt`` and the cell
  resolutions.

Soundness, stated. If a transition of an agent is *covered* (every component of the
true ``[dx, dy, vx', vy']`` within the calibrated radius of the model's prediction),
then the abstract state of its true successor is among the abstract successors
(tested on mpe2 with Hypothesis). Coverage holds per transition with probability at
least ``1 - δ`` under exchangeability (split conformal); over an episode the union
bound gives the guarantee derived in ``docs/models.md``. Contact forces are not
modelled: they are in the residual, hence in the radius.

Not supported: the brake. The brake law stops an agent *exactly* (the given
abstraction's zero velocity cell); an inflated learned box never reaches exact rest,
so the brake fallback's tails would never end. The paper's third experiment is
standard MPE without the brake, and so is this abstraction (``brake=False`` models
only; a brake model is refused with a message that says so).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from mbds_formal.envs.abstraction import State
from mbds_formal.envs.particle_abstraction import (
    _COAST_STEPS,
    DEFAULT_HORIZON,
    CellModel,
    ParticleAbstraction,
    Range,
    rest_cells_for,
)
from mbds_formal.envs.particles import EPS, ParticlePhysics, position_offsets
from mbds_formal.errors import ShieldError

__all__ = ["LearnedCellModel", "LearnedAbstraction", "attach_model", "mean_value_boxes"]

Boxes = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``(v_lo (B, 2), v_hi (B, 2), a (B,)) -> (lo (B, 4), hi (B, 4))``: sound bounds on the
predicted ``[dx, dy, vx', vy']`` over every velocity of each box."""

_TABLES: dict[str, dict[tuple[float, ...], LearnedCellModel]] = {}
"""Cell tables per model (by its content: weights, normalisation, radius) and
(resolutions, clearance, radius, dt): every env a process builds on one model shares
them, also when each run loads the model file again (the tables cost seconds)."""
_TABLES_MAX = 8


def _tables_of(model: Any) -> dict[tuple[float, ...], LearnedCellModel]:
    h = hashlib.sha256()
    world = getattr(model, "model", None)
    parts = [np.asarray(model.calibration.radius, dtype=np.float64)]
    for name in ("encoder", "decoder"):
        part = getattr(world, name, None)
        parts += [np.asarray(getattr(part, f, 0.0), dtype=np.float64) for f in ("mean", "std")]
    dyn = getattr(world, "dynamics", None)
    layers = getattr(dyn, "layers", None)
    if layers is None:  # not the MLP: no content to hash, so nothing is shared
        return {}
    for w, b in layers:
        parts += [np.asarray(w, dtype=np.float64), np.asarray(b, dtype=np.float64)]
    for a in parts:
        h.update(str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    key = h.hexdigest()
    if key not in _TABLES and len(_TABLES) >= _TABLES_MAX:
        _TABLES.pop(next(iter(_TABLES)))
    return _TABLES.setdefault(key, {})


_MAX_VCELLS = 64
"""The velocity domain search gives up beyond this many cells per sign (the given
abstraction needs 9 at its default resolution)."""

#: The wider candidates for an invariant velocity box that :meth:`LearnedCellModel.coast_tail`
#: tries, as fractions of the converged box's width added each way, once the boxes stop
#: growing with none found at an eighth.
_WIDER = (0.25, 0.5, 1.0, 2.0, 4.0)


def mean_value_boxes(
    world: Any, lo: np.ndarray, hi: np.ndarray, a: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on ``world.predict(v, a)`` over every ``v`` of each box ``[lo, hi]``
    (``(B, 2)`` each; ``a``: ``(B,)``), tighter than plain interval propagation: the
    mean-value form ``f(B) ⊆ f(c) + J(B) (B - c)`` with ``c`` the box's centre and
    ``J(B)`` an interval enclosure of the network's Jacobian over the box (forward mode
    through the layers; a ReLU whose pre-activation interval straddles 0 has slope
    ``[0, 1]``), intersected with the plain bounds (``world.predict_boxes``). Both are
    sound, so the intersection is.

    Rounding: ``f(c)`` is enclosed by the plain bounds of the degenerate box ``[c, c]``
    (which pad for float error); the enclosure's width is added once more for the
    rounding of ``predict`` at other points of the box, and every interval sum of the
    Jacobian is padded by ``1e-12`` of its magnitude (float64 products and sums of
    ~100 terms err by far less). The residual radius the bounds are inflated by is
    orders of magnitude larger than any of these margins.
    """
    enc, dyn, dec = world.encoder, world.dynamics, world.decoder
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    a = np.asarray(a, int)
    c = (lo + hi) / 2.0
    rho = (hi - lo) / 2.0
    clo, chi = world.predict_boxes(c, c, a)
    zlo, zhi = enc.encode_box(lo, hi)
    hlo, hhi = dyn._input(zlo, a), dyn._input(zhi, a)
    B, n_in = hlo.shape
    J = np.zeros((B, n_in, 2))
    J[:, 0, 0] = 1.0 / enc.std[0]
    J[:, 1, 1] = 1.0 / enc.std[1]
    Jlo, Jhi = J.copy(), J.copy()
    last = len(dyn.layers) - 1
    for i, (w, b) in enumerate(dyn.layers):
        wp, wn = np.maximum(w, 0.0), np.minimum(w, 0.0)
        plo = hlo @ wp.T + hhi @ wn.T + b
        phi = hhi @ wp.T + hlo @ wn.T + b
        mag = np.maximum(np.abs(hlo), np.abs(hhi)) @ np.abs(w).T + np.abs(b)
        err = 1e-12 * mag + 1e-300
        plo, phi = plo - err, phi + err
        nJlo = np.stack([Jlo[:, :, k] @ wp.T + Jhi[:, :, k] @ wn.T for k in (0, 1)], axis=2)
        nJhi = np.stack([Jhi[:, :, k] @ wp.T + Jlo[:, :, k] @ wn.T for k in (0, 1)], axis=2)
        jabs = np.maximum(np.abs(Jlo), np.abs(Jhi))
        jm = np.stack([jabs[:, :, k] @ np.abs(w).T for k in (0, 1)], axis=2)
        Jlo, Jhi = nJlo - 1e-12 * jm, nJhi + 1e-12 * jm
        if i < last:
            act = (plo > 0)[:, :, None]
            dead = (phi <= 0)[:, :, None]
            Jlo = np.where(act, Jlo, np.where(dead, 0.0, np.minimum(Jlo, 0.0)))
            Jhi = np.where(act, Jhi, np.where(dead, 0.0, np.maximum(Jhi, 0.0)))
            hlo, hhi = np.maximum(plo, 0.0), np.maximum(phi, 0.0)
    m = np.maximum(np.abs(Jlo), np.abs(Jhi)) * dec.std[None, :, None]
    r = np.einsum("boj,bj->bo", m, rho) * (1 + 1e-9)
    slack = chi - clo
    olo, ohi = clo - r - slack, chi + r + slack
    ilo, ihi = world.predict_boxes(lo, hi, a)
    return np.maximum(olo, ilo), np.minimum(ohi, ihi)


class LearnedCellModel(CellModel):
    """:class:`CellModel` tables from a calibrated world model (module docstring).

    Args:
        boxes: the model's batched interval bounds (:data:`Boxes`).
        radius: the calibrated residual bound per output ``[dx, dy, vx', vy']``.
        n_actions: the model's actions (5: mpe2's standard actions; 6 is refused).
        physics: the env's constants; only ``radius`` (the agents' size) and ``dt`` (the
            frame time of the position update) are used.
        position_resolution, velocity_resolution, clearance, rest_cells: as the given
            abstraction.
        splits: each velocity cell is bounded as ``splits x splits`` sub-boxes (the
            hull of their bounds; finer is tighter and slower).

    Raises:
        ShieldError: a brake model, a radius that is not 4 finite numbers >= 0, bad
            resolutions, or successors that leave every velocity square up to
            :data:`_MAX_VCELLS` cells (the model extrapolates without bound).
    """

    def __init__(
        self,
        boxes: Boxes,
        radius: np.ndarray,
        *,
        n_actions: int,
        physics: ParticlePhysics,
        position_resolution: float,
        velocity_resolution: float,
        clearance: float,
        splits: int = 8,
        rest_cells: int | None = None,
    ) -> None:
        if isinstance(splits, bool) or not isinstance(splits, int) or splits < 1:
            raise ShieldError(f"splits must be an integer >= 1, not {splits!r}")
        self.splits = splits
        if n_actions != 5:
            raise ShieldError(
                f"the learned abstraction models mpe2 without the brake (5 actions), not a "
                f"model of {n_actions} actions: the brake stops an agent exactly, which an "
                "inflated learned box never does; collect and train with --no-brake"
            )
        r = np.asarray(radius, dtype=np.float64)
        if r.shape != (4,) or not np.all(np.isfinite(r)) or np.any(r < 0):
            raise ShieldError(f"a calibration radius is 4 finite numbers >= 0, not {radius!r}")
        self._geometry(
            physics,
            position_resolution=position_resolution,
            velocity_resolution=velocity_resolution,
            clearance=clearance,
            brake=False,
            rest_cells=rest_cells,
        )
        self.delta = 0.0  # contact forces are in the calibrated residual
        self.radius = r
        self._boxes = boxes
        self._build(boxes)

    def _bounds(self, boxes: Boxes, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The inflated output bounds of each ``(jx, jy, a)`` of ``keys``: the hull over
        the cell's ``splits x splits`` sub-boxes (one sub-box for an exactly-zero axis)."""
        j = keys[:, :2]
        inner = self.velocity_edges(np.abs(j) - 1)  # the end nearer 0 (0 for |j| <= 1)
        outer = self.velocity_edges(np.abs(j))  # the far end (0 for j = 0)
        lo = np.where(j >= 0, inner, -outer)
        hi = np.where(j >= 0, outer, -inner)
        return self._box_bounds(boxes, lo, hi, keys[:, 2])

    def _box_bounds(
        self, boxes: Boxes, vlo: np.ndarray, vhi: np.ndarray, acts: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The inflated output bounds over every velocity of each box ``[vlo, vhi]``
        (``(K, 2)``) with action ``acts`` (``(K,)``): the hull over ``splits x splits``
        sub-boxes of each."""
        s = self.splits
        frac = np.arange(s + 1, dtype=np.float64) / s
        k = len(acts)
        lo = np.empty((k, s, s, 2))
        hi = np.empty((k, s, s, 2))
        for axis in (0, 1):
            edges = vlo[:, axis, None] + (vhi - vlo)[:, axis, None] * frac[None, :]  # (K, s + 1)
            left, right = edges[:, :-1], edges[:, 1:]
            if axis == 0:
                lo[..., 0], hi[..., 0] = left[:, :, None], right[:, :, None]
            else:
                lo[..., 1], hi[..., 1] = left[:, None, :], right[:, None, :]
        acts = np.broadcast_to(np.asarray(acts)[:, None, None], (k, s, s))
        flat = k * s * s
        plo, phi = np.empty((flat, 4)), np.empty((flat, 4))
        lo2, hi2, a2 = lo.reshape(flat, 2), hi.reshape(flat, 2), acts.reshape(flat)
        step = 1 << 14
        for i in range(0, flat, step):
            blo, bhi = boxes(lo2[i : i + step], hi2[i : i + step], a2[i : i + step])
            blo, bhi = np.asarray(blo, dtype=np.float64), np.asarray(bhi, dtype=np.float64)
            if blo.shape != (len(a2[i : i + step]), 4) or bhi.shape != blo.shape:
                raise ShieldError(
                    f"the model's interval bounds have shapes {blo.shape} and {bhi.shape}, "
                    f"not ({len(a2[i : i + step])}, 4)"
                )
            plo[i : i + step], phi[i : i + step] = blo, bhi
        if not (np.all(np.isfinite(plo)) and np.all(np.isfinite(phi))):
            raise ShieldError("the model's interval bounds are not finite (a broken model)")
        plo = plo.reshape(k, s * s, 4).min(axis=1)
        phi = phi.reshape(k, s * s, 4).max(axis=1)
        return plo - self.radius, phi + self.radius

    def coast_tail(self, rx: Range, ry: Range, horizon: int) -> list[tuple[Range, Range]] | None:
        """The coasting fallback's tail (:meth:`CellModel.coast_tail`) from the model: the
        velocity box is followed through the model's inflated bounds for action 0, the
        displacement ``Σ v dt`` with it (kinematics), until a box ``B`` is found that
        the model maps into itself. Every later velocity stays in ``B`` (where the
        transitions are covered), so the rest of the ``horizon`` steps moves the agent
        by at most ``(horizon - n) dt B``: unlike the known physics, the model gives no
        decay to sum, so the horizon (the episode's length) sets the settle box. At each
        step the box widened by an eighth each way is tried as ``B`` (it holds the box,
        so every later velocity); the box is followed while it shrinks by 2% a step or
        more, and the tail settles at the smallest invariant ``B`` seen. Where the boxes
        converge with none found (the network's interval bounds expand about as much as
        the dynamics damp, near rest), the converged box widened by each of :data:`_WIDER`
        is tried once. ``None`` if no invariant box is found in :data:`_COAST_STEPS`
        steps."""
        key = (rx, ry, horizon)
        if key in self._coasts:
            return self._coasts[key]
        if rx[0] != rx[1] or ry[0] != ry[1]:
            hull = self._box_tail(rx, ry, horizon)
            self._coasts[key] = hull
            return hull
        dt = float(self.physics.dt)
        lo = np.array([self.velocity_hull(rx)[0], self.velocity_hull(ry)[0]])
        hi = np.array([self.velocity_hull(rx)[1], self.velocity_hull(ry)[1]])
        disp = np.zeros((2, 2))  # per axis: lo, hi of the displacement so far
        entries: list[tuple[Range, Range]] = [((0, 0), (0, 0))]
        best: tuple[int, np.ndarray, np.ndarray, np.ndarray, int] | None = None
        zero = np.zeros(1, np.int64)

        def widened(f: float) -> tuple[np.ndarray, np.ndarray, bool]:
            """The box widened by ``f`` of its width each way, and whether the model maps
            it into itself."""
            w = f * (hi - lo) + 1e-6
            clo, chi = lo - w, hi + w
            slo, shi = self._box_bounds(self._boxes, clo[None], chi[None], zero)
            return clo, chi, bool(np.all(slo[0, 2:] >= clo) and np.all(shi[0, 2:] <= chi))

        tried_wider = False
        for n in range(_COAST_STEPS):
            # a candidate invariant box: this step's box widened by an eighth each way
            clo, chi, invariant = widened(0.125)
            if invariant:
                if best is None or np.max(chi - clo) < np.max(best[2] - best[1]):
                    best = (n, clo, chi, disp.copy(), len(entries))
            nlo, nhi = self._box_bounds(self._boxes, lo[None], hi[None], zero)
            nlo, nhi = nlo[0, 2:], nhi[0, 2:]
            grown = np.max(np.abs(nlo - lo) + np.abs(nhi - hi))
            if best is None and not tried_wider and n > 0 and grown <= 0.02 * np.max(hi - lo):
                # the boxes converged with no invariant widening by an eighth: where the
                # network's interval bounds expand about as much as the dynamics damp (near
                # rest), only a wider box is mapped into itself; try wider ones, once
                tried_wider = True
                for f in _WIDER:
                    clo, chi, invariant = widened(f)
                    if invariant:
                        best = (n, clo, chi, disp.copy(), len(entries))
                        break
            if best is not None and np.max(nhi - nlo) > 0.98 * np.max(hi - lo):
                break  # no longer shrinking: the best invariant box will not improve
            disp = disp + np.stack([lo, hi], axis=1) * dt
            disp = np.stack(
                [disp[:, 0] - EPS * np.abs(disp[:, 0]), disp[:, 1] + EPS * np.abs(disp[:, 1])],
                axis=1,
            )
            entries.append(
                (
                    position_offsets(1.0, self.hp, (float(disp[0, 0]), float(disp[0, 1]))),
                    position_offsets(1.0, self.hp, (float(disp[1, 0]), float(disp[1, 1]))),
                )
            )
            lo, hi = nlo, nhi
        out: list[tuple[Range, Range]] | None = None
        if best is not None:
            n, blo, bhi, d, upto = best
            rest = max(horizon - n, 0) * dt
            box = []
            for a in (0, 1):
                low = float(d[a, 0] + min(0.0, blo[a] * rest))
                high = float(d[a, 1] + max(0.0, bhi[a] * rest))
                box.append(
                    position_offsets(1.0, self.hp, (low - EPS * abs(low), high + EPS * abs(high)))
                )
            out = [*entries[:upto], (box[0], box[1])]
        self._coasts[key] = out
        return out

    def _box_tail(self, rx: Range, ry: Range, horizon: int) -> list[tuple[Range, Range]] | None:
        """The tail of a box of velocity cells: entry by entry, the hull of its cells' own
        tails (a shorter tail holding its last entry, which holds every later step).
        Every start velocity lies in one of the cells, so this holds every coast; it is
        far tighter than following the whole box through the network, whose interval
        bounds grow on wide boxes (measured: a box of 2 x 3 cells around rest diverged
        within 12 steps, where each of its cells settles)."""
        tails = []
        for jx in range(rx[0], rx[1] + 1):
            for jy in range(ry[0], ry[1] + 1):
                t = self.coast_tail((jx, jx), (jy, jy), horizon)
                if t is None:
                    return None
                tails.append(t)
        out: list[tuple[Range, Range]] = []
        for n in range(max(len(t) for t in tails)):
            es = [t[min(n, len(t) - 1)] for t in tails]
            out.append(
                (
                    (min(e[0][0] for e in es), max(e[0][1] for e in es)),
                    (min(e[1][0] for e in es), max(e[1][1] for e in es)),
                )
            )
        return out

    def _cells(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Velocity cells (unclipped) of the closed intervals ``[lo, hi]``."""

        return self.velocity_cells_of(lo), self.velocity_cells_of(hi)

    def _build(self, boxes: Boxes) -> None:
        done: dict[tuple[int, int, int], tuple[Range, Range]] = {}
        n = 1
        while True:
            js = range(-n, n + 1)
            todo = [
                (jx, jy, a)
                for jx in js
                for jy in js
                for a in self.actions
                if (jx, jy, a) not in done
            ]
            if todo:
                keys = np.array(todo, dtype=np.int64)
                lo, hi = self._bounds(boxes, keys)
                clo, chi = self._cells(lo[:, 2:], hi[:, 2:])
                for i, k in enumerate(todo):
                    done[k] = (
                        (int(clo[i, 0]), int(chi[i, 0])),
                        (int(clo[i, 1]), int(chi[i, 1])),
                    )
            reach = max(
                max(abs(x0), abs(x1), abs(y0), abs(y1))
                for (jx, jy, _a), ((x0, x1), (y0, y1)) in done.items()
                if abs(jx) <= n and abs(jy) <= n
            )
            if reach <= n:
                break
            if reach > _MAX_VCELLS:
                raise ShieldError(
                    f"the learned model's calibrated velocity successors leave every square "
                    f"of up to {_MAX_VCELLS} velocity cells "
                    f"(|v| <= {self.velocity_edge(_MAX_VCELLS):.3g}): "
                    "the model extrapolates without bound; train on more data or use a "
                    "coarser velocity resolution"
                )
            n = reach
        self.nv = n
        self.vsucc = {k: v for k, v in done.items() if abs(k[0]) <= n and abs(k[1]) <= n}
        dt = float(self.physics.dt)
        self.offsets = {
            j: position_offsets(dt, self.hp, self.velocity_interval(j)) for j in range(-n, n + 1)
        }


class LearnedAbstraction(ParticleAbstraction):
    """:class:`ParticleAbstraction` on a learned model's cell tables (module docstring):
    usable by every scheme in its place (it is one).

    Args:
        model: a calibrated model (:class:`mbds_formal.models.files.LearnedModel`): its
            ``model.predict_boxes``, ``calibration.radius`` and ``model.n_actions`` are
            used, and its recorded resolutions unless given here.
        physics: the env's constants (for the agents' radius).
        n_agents, clearance, extent: as :class:`ParticleAbstraction`.
        position_resolution, velocity_resolution, rest_cells: the cells (default: the
            model's; ``rest_cells`` as :class:`ParticleAbstraction`'s without the brake
            where the model names none).

    Velocities outside the learned domain (only after an uncovered transition) are
    mapped to the nearest velocity cell by :meth:`abstract` and counted in
    :attr:`escapes`, so that a run reports them instead of stopping.
    """

    def __init__(
        self,
        model: Any,
        physics: ParticlePhysics,
        n_agents: int,
        *,
        position_resolution: float | None = None,
        velocity_resolution: float | None = None,
        clearance: float = 0.01,
        extent: float = 8.0,
        horizon: int = DEFAULT_HORIZON,
        rest_cells: int | None = None,
    ) -> None:
        res = _resolution(model)
        hp = float(
            res.get("position_resolution", 0.05)
            if position_resolution is None
            else position_resolution
        )
        hv = float(
            res.get("velocity_resolution", 0.25)
            if velocity_resolution is None
            else velocity_resolution
        )
        named = res.get("velocity_rest_cells")
        m = rest_cells_for(
            False, (None if named is None else int(named)) if rest_cells is None else rest_cells
        )
        key = (hp, hv, m, float(clearance), float(physics.radius), float(physics.dt))
        per_model = _tables_of(model)
        cells = per_model.get(key)
        if cells is None:
            from mbds_formal.models.world import WorldModel

            world = model.model
            # the MLP: the mean-value form; any other model: its own sound bounds
            bounds: Boxes = (
                (lambda lo, hi, a: mean_value_boxes(world, lo, hi, a))
                if isinstance(world, WorldModel)
                else world.predict_boxes
            )
            cells = per_model[key] = LearnedCellModel(
                bounds,
                model.calibration.radius,
                n_actions=int(world.n_actions),
                physics=physics,
                position_resolution=hp,
                velocity_resolution=hv,
                clearance=clearance,
                rest_cells=m,
            )
        super().__init__(
            physics,
            n_agents,
            position_resolution=hp,
            velocity_resolution=hv,
            clearance=clearance,
            extent=extent,
            brake=False,
            model=cells,
            horizon=horizon,
        )
        self.learned = model
        self.escapes = 0
        """How many agent velocities :meth:`abstract` had to map into the domain."""

    def abstract(self, concrete: object) -> State:
        try:
            pair: tuple[Any, ...] = tuple(concrete)  # type: ignore[arg-type]
            pos, vel = (np.asarray(c, dtype=np.float64) for c in pair)
        except (TypeError, ValueError):
            raise ShieldError("a concrete particle state is (positions, velocities)") from None
        top = self.model.velocity_top()
        if vel.ndim == 2 and np.any(np.abs(vel) > top):
            self.escapes += int(np.count_nonzero(np.any(np.abs(vel) > top, axis=-1)))
            vel = np.clip(vel, -top, top)
        return super().abstract((pos, vel))


def _resolution(model: Any) -> Mapping[str, float]:
    meta = getattr(model, "meta", None) or {}
    res = meta.get("resolution", {}) if isinstance(meta, Mapping) else {}
    return res if isinstance(res, Mapping) else {}


def attach_model(env: Any, model: Any) -> LearnedAbstraction:
    """Put a learned abstraction in place of ``env.abstraction`` (after checking that the
    model was trained on this env: :func:`mbds_formal.models.files.check_compatible`), so
    that every scheme and loop that reads ``env.abstraction`` shields with the model.
    The env's own physics still moves the world and counts the collisions.

    Raises:
        ModelError: the model does not fit the env (what differs, and what to do).
        ShieldError: the model gives no usable abstraction (:class:`LearnedCellModel`).
    """
    from mbds_formal.models.files import check_compatible

    task = str(env.metadata.get("name", "")).removesuffix("_v0")
    check_compatible(model, task=task, brake=bool(env.brake), physics=env.physics)
    base = env.abstraction
    ab = LearnedAbstraction(
        model,
        env.physics,
        base.n_agents,
        clearance=base.model.clearance,
        extent=base.extent,
        horizon=base.horizon,
    )
    env.abstraction = ab
    return ab
