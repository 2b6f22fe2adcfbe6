"""Centralized shielding: one k-step shield over all agents (the baseline that does not scale).

The shield is synthesized at :meth:`CentralizedShielding.reset` and again
whenever it expires (``k`` steps after its synthesis) or the state leaves its
precomputed region (the abstraction did not predict it). This is Algorithm 1
with a single group that never changes. It carries every obligation of the spec;
the automaton states of those with memory are tracked explicitly on the states
the scheme is given (:class:`~mbds_formal.shields.obligations.ObligationTracker`),
and every shield is anchored at the product state (state, automaton states).
"""

from __future__ import annotations

from typing import ClassVar

from mbds_formal.envs.abstraction import FiniteAbstraction, JointAction, State, all_agents
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.spec import Spec
from mbds_formal.shields.interface import EVERY, Capabilities
from mbds_formal.shields.kstep import KStepShield, ShieldGame, check_duration
from mbds_formal.shields.obligations import CompiledSpec, Memory, ObligationTracker
from mbds_formal.symbolic.backend import BackendName

__all__ = ["CentralizedShielding"]


class CentralizedShielding:
    """One k-step shield over every agent, recomputed on expiry or escape.

    Args:
        abstraction: the finite abstraction (states are over all agents).
        k: look-ahead horizon (>= 1).
        terminal: require the horizon to end in the controlled invariant
            (see :mod:`mbds_formal.shields.kstep`).
        spec: a spec file (parsed or compiled); every guarantee instance is carried.
        builtin: also keep the abstraction's own safety predicate (default True).
        duration: steps a shield is used before it is recomputed (default ``k``, the
            paper's; see :func:`~mbds_formal.shields.kstep.check_duration`).
        backend: BDD backend.

    Attributes:
        recomputations: how many shields were synthesized so far.
        interventions: how many agent actions were replaced so far.
    """

    capabilities: ClassVar[Capabilities] = EVERY  # snapshot/restore, safe_actions, counters

    def __init__(
        self,
        abstraction: FiniteAbstraction,
        k: int,
        *,
        terminal: bool = False,
        spec: Spec | CompiledSpec | None = None,
        builtin: bool = True,
        duration: int | None = None,
        backend: BackendName | None = None,
    ) -> None:
        if k < 1:
            raise ShieldError(f"the look-ahead k must be >= 1, not {k}")
        self.abstraction = abstraction
        self.k = k
        self.duration = check_duration(k, duration)
        self.terminal = terminal
        self.game = ShieldGame(
            abstraction, all_agents(abstraction), spec=spec, builtin=builtin, backend=backend
        )
        self.tracker = ObligationTracker(self.game.monitors, abstraction)
        self.shield: KStepShield | None = None
        self.t = 0
        self.recomputations = 0
        self.interventions = 0
        self._pending = False  # a step was taken: the next state given is read by the monitors
        self._cache: dict[tuple[State, Memory], KStepShield] = {}

    @property
    def memory(self) -> Memory:
        """The automaton states of the monitors after the last state read."""
        return self.tracker.memory

    def _synthesize(self, state: State) -> None:
        # Shields are anchored at a product state and immutable: reuse one anchored there.
        key = (state, self.memory)
        sh = self._cache.get(key)
        if sh is None:
            sh = self.game.kstep(state, self.k, terminal=self.terminal, memory=self.memory)
            if len(self._cache) > 4096:
                self._cache.clear()
            self._cache[key] = sh
        self.shield = sh
        self.t = 0
        self.recomputations += 1

    def reset(self, state: State) -> None:
        """Start an episode in ``state`` (an abstract state over all agents)."""
        state = tuple(state)
        self.tracker.reset(state)
        self._pending = False
        self._synthesize(state)

    def _current(self, state: State) -> KStepShield:
        """The shield for ``state`` now: the current one, or a new one on expiry or escape."""
        if self._pending:
            self.tracker.advance(state)
            self._pending = False
        mem = self.memory
        if (
            self.shield is None
            or self.t >= self.duration
            or not self.shield.covers(self.t, state, mem)
        ):
            self._synthesize(state)
        assert self.shield is not None
        return self.shield

    def safe_actions(self, state: State) -> tuple[frozenset[int], ...]:
        """Per agent, the actions it has in some joint action :meth:`step` would execute
        unchanged in ``state`` now (see :class:`~mbds_formal.shields.interface.MaskingShielding`).

        Does not advance the clock; on expiry or escape it synthesizes the shield that
        :meth:`step` would synthesize (once: the next ``step`` reuses it).

        Raises:
            ShieldError: no safe joint action exists in ``state``.
        """
        state = tuple(state)
        shield = self._current(state)
        sets = shield.safe_actions(self.t, state, self.memory)
        if not all(sets):
            shield.decide(self.t, state, tuple(0 for _ in sets), self.memory)  # raises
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
        out, flags = shield.decide(self.t, state, tuple(proposed), self.memory)
        self.t += 1
        self._pending = True
        self.interventions += sum(flags)
        return out, flags

    def counters(self) -> dict[str, int]:
        """Recomputations (shields synthesized) and interventions so far, as the other
        schemes report theirs."""
        return {"recomputes": self.recomputations, "interventions": self.interventions}

    # the closed-loop checker branches on the manager's state through these
    def snapshot(self) -> tuple:
        """The manager's state (hashable, cheap): the shield, its time, the automaton states."""
        return (self.shield, self.t, self.tracker.memory, self._pending)

    def restore(self, snap: tuple) -> None:
        """Go back to a :meth:`snapshot`."""
        self.shield, self.t, self.tracker.memory, self._pending = snap
