"""A decentralized control-barrier-function (CBF) safety filter: the paper's MADDPG+CBF
baseline, behind the same :class:`~mbds_formal.shields.interface.Shielding` interface as
the shields.

The filter follows the decentralized CBFs of Cai et al. 2021 ("Safe multi-agent
reinforcement learning through decentralized multiple control barrier functions"):
one barrier per pair of agents on their distance,

    h_ij(x) = |p_i - p_j| - d_min          (d_min: the sum of the radii)

and the discrete-time condition ``h(x') >= (1 - gamma) h(x)`` (the set ``h >= 0`` is
then forward invariant while the condition can be met: ``h`` decays at most
geometrically towards 0). Each agent enforces its own constraints from what it can
observe (positions and velocities), without knowing the others' actions: the
condition must hold against *every* action of the neighbour (robust, so two agents
that both enforce it never rely on each other's choice).

Relative degree. Where positions integrate the *previous* velocity (mpe2: ``p' = p +
v dt``, then ``v' = f(v, a)``), the action at step ``t`` first moves the agent at
``t + 2``; ``h`` at ``t + 1`` is already fixed. The condition is therefore imposed one
step later, on the first barrier values the action changes::

    h_ij(t + 2 | a_i, a_j) >= (1 - gamma) h_ij(t + 1)     for every a_j

On a discrete action set the filter picks, per agent, the admissible action nearest
the proposal (nearest in the next velocity it gives; ties to the lower action index);
the proposal itself when it is admissible. With discrete actions a CBF can get stuck:
no action meets every constraint (a neighbour that may accelerate at us from every
side). Then the filter takes the action with the largest worst-case slack and counts
it (``counters()["stuck"]``); there is no guarantee in that step, which is why the
shields, not this filter, carry the formal guarantee.

Parameters. ``gamma`` (default 0.5, in ``(0, 1]``) is the decay rate of Cai et al.'s
discrete-time condition; ``1`` allows ``h`` to drop to 0 in one step, smaller is more
cautious. ``margin`` (default 0) is added to ``d_min``. ``d_min`` and ``dt`` come from
the environment, as does the nominal next velocity of every action
(:class:`BarrierModel`; the particle worlds'
:class:`~mbds_formal.envs.particles.ParticlePhysics` is one, and
:meth:`CBFFilter.for_env` reads it, the number of agents and the action set off an
env). The nominal model leaves out mpe2's contact forces: simple adversary has none;
in simple spread they are nonzero at every distance but change a velocity by about
``5e-7`` per step 0.01 beyond the radius sum and ``7e-3`` at contact, a push apart.
Every agent constrains itself against *every* other agent (the sensing radius of Cai
et al. is the whole plane: with ``N <= 48`` that is cheap). Nothing here is specific to
particles. No QP is solved: the action set is finite and searched exhaustively.

Where it cannot keep the distance. The condition looks one step past the fixed one:
a one-step look-ahead on a system with momentum, with no argument that a feasible step
is followed by a feasible one. The *robust* form assumes the neighbour may accelerate
at us from wherever it is, and that worst case often leaves no admissible action (two
agents closing head-on at full speed 0.8 apart: ``tests/shields/test_cbf.py``). The
filter is then ``stuck`` for that agent and step (``counters()["stuck"]``) and executes
the action with the largest worst-case slack (usually the brake); that step carries no
guarantee, and a neighbour that really did the worst (one that is not filtered) could
collide. Measured (``particle_loop``, 100 episodes of 25 steps per row, seeds 0..99,
``gamma`` 0.5, margin 0): no pair came nearer than the radius sum in any row — spread
and adversary, N = 4 and 8, with and without the brake, random and adversarial
proposals — while stuck agent-steps were 0.2 to 0.8 % with random proposals and 5 to
8 % with adversarial ones (e.g. spread, N = 8, adversarial: 1075 of 20000 with the
brake, 1550 without). Zero collisions there is an observation, not a guarantee; the
shields, not this filter, carry the formal guarantee.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, ClassVar, Protocol

import numpy as np

from mbds_formal.envs.abstraction import JointAction, State
from mbds_formal.errors import ShieldError
from mbds_formal.shields.interface import Capabilities

__all__ = ["BarrierModel", "CBFFilter"]

Concrete = tuple[np.ndarray, np.ndarray]
"""Positions and velocities, two ``(N, 2)`` arrays in world units."""


def _is_int(v: object) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_real(v: object) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


class BarrierModel(Protocol):
    """What the CBF filter needs of the dynamics (deterministic, nominal)."""

    @property
    def dt(self) -> float: ...

    @property
    def min_distance(self) -> float: ...

    def velocity_options(self, vel: np.ndarray, n_actions: int) -> np.ndarray:
        """``(N, A, 2)``: each agent's velocity after one step under each of its ``A``
        actions, from velocities ``vel`` (``(N, 2)``)."""
        ...


class CBFFilter:
    """The decentralized CBF filter (module docstring).

    Args:
        model: the dynamics (:class:`BarrierModel`).
        n_agents: how many agents.
        n_actions: actions per agent (0 .. n_actions - 1).
        concrete: returns the current positions and velocities (the env's
            ``concrete_state``); the filter reads it at every step, the ``state``
            argument of :meth:`step` (the abstract state the shields use) is not needed.
        gamma: the decay rate in ``(0, 1]``.
        margin: extra distance added to the model's ``min_distance`` (>= 0).

    Raises:
        ShieldError: fewer than 2 agents, no actions, ``gamma`` outside (0, 1], a
            negative margin.
    """

    capabilities: ClassVar[Capabilities] = Capabilities(
        snapshot=True, safe_actions=True, counters=True
    )
    concrete_only: ClassVar[bool] = True
    """The filter reads the concrete state itself: callers may pass ``None`` as ``state``
    (the closed loop then skips abstracting the world)."""

    def __init__(
        self,
        model: BarrierModel,
        n_agents: int,
        n_actions: int,
        concrete: Callable[[], Concrete],
        *,
        gamma: float = 0.5,
        margin: float = 0.0,
    ) -> None:
        if not _is_int(n_agents) or n_agents < 2:
            raise ShieldError(f"the CBF filter needs at least 2 agents, not {n_agents!r}")
        if not _is_int(n_actions) or n_actions < 1:
            raise ShieldError(f"the CBF filter needs at least one action, not {n_actions!r}")
        if not (_is_real(gamma) and 0.0 < gamma <= 1.0):
            raise ShieldError(f"gamma must be a number in (0, 1], not {gamma!r}")
        if not (_is_real(margin) and 0.0 <= margin < math.inf):
            raise ShieldError(f"margin must be a finite number >= 0 (world units), not {margin!r}")
        self.model = model
        self.n_agents = int(n_agents)
        self.n_actions = int(n_actions)
        self.concrete = concrete
        self.gamma = float(gamma)
        self.d_min = float(model.min_distance) + float(margin)
        self._counts = {"interventions": 0, "stuck": 0, "steps": 0}

    @classmethod
    def for_env(cls, env: Any, *, gamma: float = 0.5, margin: float = 0.0) -> CBFFilter:
        """The filter for a particle env (:class:`~mbds_formal.envs.particles.ParticleEnv`):
        its ``physics`` as the model, its agents, its action set and its
        ``concrete_state``.

        Raises:
            ShieldError: an env without those, or the constructor's errors.
        """
        physics = getattr(env, "physics", None)
        concrete = getattr(env, "concrete_state", None)
        agents = getattr(env, "possible_agents", None)
        if physics is None or not callable(concrete) or not agents:
            raise ShieldError(
                f"the CBF filter needs an env with physics, possible_agents and "
                f"concrete_state() (a particle env); {type(env).__name__} is not one"
            )
        if not callable(getattr(physics, "velocity_options", None)):
            raise ShieldError(
                f"the env's physics ({type(physics).__name__}) has no velocity_options(): "
                "the CBF filter cannot predict its agents"
            )
        n_actions = int(env.action_space(agents[0]).n)
        return cls(physics, len(agents), n_actions, concrete, gamma=gamma, margin=margin)

    # ------------------------------------------------------------ the condition
    def _check_state(self, pos: Any, vel: Any) -> tuple[np.ndarray, np.ndarray]:
        pos = np.asarray(pos, dtype=float)
        vel = np.asarray(vel, dtype=float)
        want = (self.n_agents, 2)
        if pos.shape != want or vel.shape != want:
            raise ShieldError(
                f"the CBF filter is for {self.n_agents} agents: positions and velocities "
                f"of shape {want}, not {pos.shape} and {vel.shape}"
            )
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            raise ShieldError("the CBF filter got a position or velocity that is not finite")
        return pos, vel

    def _slack(self, pos: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The slack (:meth:`slack`) and the velocity options ``(N, A, 2)``."""
        dt = float(self.model.dt)
        p1 = pos + vel * dt  # fixed already: the velocity of the step before
        opts = np.asarray(self.model.velocity_options(vel, self.n_actions), dtype=float)
        p2 = p1[:, None, :] + opts * dt  # (N, A, 2)
        h1 = np.linalg.norm(p1[:, None, :] - p1[None, :, :], axis=-1) - self.d_min  # (N, N)
        # h2[i, a, j, b] = |p2[i, a] - p2[j, b]| - d_min
        diff = p2[:, :, None, None, :] - p2[None, None, :, :, :]
        h2 = np.linalg.norm(diff, axis=-1) - self.d_min  # (N, A, N, B)
        worst = h2.min(axis=3)  # (N, A, N): the neighbour's worst action
        s = worst - (1.0 - self.gamma) * h1[:, None, :]
        idx = np.arange(len(pos))
        s[idx, :, idx] = np.inf  # no constraint with oneself
        return s.min(axis=2), opts

    def slack(self, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """``(N, A)``: per agent ``i`` and own action ``a``, the worst case over every other
        agent ``j`` and every action ``b`` of ``j`` of
        ``h_ij(t + 2 | a, b) - (1 - gamma) h_ij(t + 1)``; ``a`` is admissible for ``i``
        when it is ``>= 0``.

        Raises:
            ShieldError: positions or velocities of the wrong shape, or not finite.
        """
        pos, vel = self._check_state(pos, vel)
        return self._slack(pos, vel)[0]

    def _decide(self, proposed: JointAction) -> tuple[JointAction, tuple[bool, ...], int]:
        if len(proposed) != self.n_agents:
            raise ShieldError(
                f"the CBF filter is for {self.n_agents} agents, got {len(proposed)} actions"
            )
        acts: list[int] = []
        for i, a in enumerate(proposed):
            if isinstance(a, bool) or not isinstance(a, (int, np.integer)):
                raise ShieldError(f"action {a!r} of agent {i} is not an integer")
            if not 0 <= int(a) < self.n_actions:
                raise ShieldError(f"action {a} of agent {i} is not in 0..{self.n_actions - 1}")
            acts.append(int(a))
        pos, vel = self._check_state(*self.concrete())
        slack, opts = self._slack(pos, vel)
        out: list[int] = []
        stuck = 0
        for i, a in enumerate(acts):
            ok = slack[i] >= 0.0
            if ok[a]:
                out.append(a)
                continue
            if ok.any():
                dist = np.linalg.norm(opts[i] - opts[i, a], axis=-1)
                dist[~ok] = np.inf
                out.append(int(np.argmin(dist)))  # argmin takes the lowest index on ties
            else:
                stuck += 1
                out.append(int(np.argmax(slack[i])))
        executed = tuple(out)
        replaced = tuple(p != e for p, e in zip(acts, executed, strict=True))
        return executed, replaced, stuck

    # ------------------------------------------------------------ Shielding
    def reset(self, state: State | None = None) -> None:
        """Nothing to reset: the filter is memoryless."""

    def step(
        self, state: State | None, proposed: JointAction
    ) -> tuple[JointAction, tuple[bool, ...]]:
        """The executed joint action for ``proposed`` now, and which agents it replaced.

        Raises:
            ShieldError: a proposal of the wrong length or outside the action set, or a
                concrete state of the wrong shape.
        """
        executed, replaced, stuck = self._decide(proposed)
        self._counts["steps"] += 1
        self._counts["interventions"] += sum(replaced)
        self._counts["stuck"] += stuck
        return executed, replaced

    def safe_actions(self, state: State | None = None) -> tuple[frozenset[int], ...]:
        """Per agent, the actions that meet its CBF constraints now (all of them with the
        largest slack when none does: what :meth:`step` would execute)."""
        slack = self.slack(*self.concrete())
        out = []
        for row in slack:
            ok = np.nonzero(row >= 0.0)[0]
            out.append(frozenset(int(a) for a in ok) or frozenset({int(np.argmax(row))}))
        return tuple(out)

    def counters(self) -> dict[str, int]:
        """``interventions`` (actions replaced), ``stuck`` (agents with no admissible
        action, per step) and ``steps``."""
        return dict(self._counts)

    def snapshot(self) -> Any:
        """The filter is memoryless: its decisions depend on the concrete state only."""
        return None

    def restore(self, snap: Any) -> None:
        """Nothing to restore (memoryless)."""
