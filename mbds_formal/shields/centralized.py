"""Centralized shielding: one k-step shield over all agents (the baseline that does not scale).

The shield is synthesized at :meth:`CentralizedShielding.reset` and again
whenever it expires (``k`` steps after its synthesis) or the state leaves its
precomputed region (the abstraction did not predict it). This is Algorithm 1
with a single group that never changes.
"""

from __future__ import annotations

from mbds_formal.envs.abstraction import FiniteAbstraction, JointAction, State, all_agents
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.spec import Spec
from mbds_formal.shields.kstep import KStepShield, ShieldGame
from mbds_formal.symbolic.backend import BackendName

__all__ = ["CentralizedShielding"]


class CentralizedShielding:
    """One k-step shield over every agent, recomputed on expiry or escape.

    Args:
        abstraction: the finite abstraction (states are over all agents).
        k: look-ahead horizon (>= 1).
        terminal: require the horizon to end in the controlled invariant
            (see :mod:`mbds_formal.shields.kstep`).
        spec: a spec of state/transition invariants; ``None`` for the built-in predicate.
        backend: BDD backend.

    Attributes:
        recomputations: how many shields were synthesized so far.
        interventions: how many agent actions were replaced so far.
    """

    def __init__(
        self,
        abstraction: FiniteAbstraction,
        k: int,
        *,
        terminal: bool = False,
        spec: Spec | None = None,
        backend: BackendName | None = None,
    ) -> None:
        if k < 1:
            raise ShieldError(f"the look-ahead k must be >= 1, not {k}")
        self.abstraction = abstraction
        self.k = k
        self.terminal = terminal
        self.game = ShieldGame(abstraction, all_agents(abstraction), spec=spec, backend=backend)
        self.shield: KStepShield | None = None
        self.t = 0
        self.recomputations = 0
        self.interventions = 0
        self._cache: dict[State, KStepShield] = {}

    def _synthesize(self, state: State) -> None:
        # Shields are anchored at a state and immutable: reuse one anchored at the same state.
        sh = self._cache.get(state)
        if sh is None:
            sh = self.game.kstep(state, self.k, terminal=self.terminal)
            if len(self._cache) > 4096:
                self._cache.clear()
            self._cache[state] = sh
        self.shield = sh
        self.t = 0
        self.recomputations += 1

    def reset(self, state: State) -> None:
        """Start an episode in ``state`` (an abstract state over all agents)."""
        self._synthesize(tuple(state))

    def _current(self, state: State) -> KStepShield:
        """The shield for ``state`` now: the current one, or a new one on expiry or escape."""
        if self.shield is None or self.t >= self.k or not self.shield.covers(self.t, state):
            self._synthesize(state)
        assert self.shield is not None
        return self.shield

    def safe_actions(self, state: State) -> tuple[frozenset[int], ...]:
        """Per agent, the actions it has in some joint action :meth:`step` would execute
        unchanged in ``state`` now (see :class:`~mbds_formal.shields.check.MaskingShielding`).

        Does not advance the clock; on expiry or escape it synthesizes the shield that
        :meth:`step` would synthesize (once: the next ``step`` reuses it).

        Raises:
            ShieldError: no safe joint action exists in ``state``.
        """
        state = tuple(state)
        shield = self._current(state)
        sets = shield.safe_actions(self.t, state)
        if not all(sets):
            shield.decide(self.t, state, tuple(0 for _ in sets))  # raises the step's error
        return sets

    def step(self, state: State, proposed: JointAction) -> tuple[JointAction, tuple[bool, ...]]:
        """The executed joint action and the per-agent "replaced" flags.

        Raises:
            ShieldError: no safe joint action exists in ``state`` (cannot happen with
                ``terminal=True`` from a state of the controlled invariant).
        """
        state = tuple(state)
        if len(proposed) != self.abstraction.n_agents:
            raise ShieldError(
                f"a joint action of {len(proposed)} actions for {self.abstraction.n_agents} agents"
            )
        shield = self._current(state)
        out, flags = shield.decide(self.t, state, tuple(proposed))
        self.t += 1
        self.interventions += sum(flags)
        return out, flags

    def counters(self) -> dict[str, int]:
        """Recomputations (shields synthesized) and interventions so far, as the other
        schemes report theirs."""
        return {"recomputes": self.recomputations, "interventions": self.interventions}

    # the closed-loop checker branches on the manager's state through these
    def snapshot(self) -> tuple[KStepShield | None, int]:
        """The manager's state (hashable, cheap): the current shield and its time."""
        return (self.shield, self.t)

    def restore(self, snap: tuple[KStepShield | None, int]) -> None:
        """Go back to a :meth:`snapshot`."""
        self.shield, self.t = snap
