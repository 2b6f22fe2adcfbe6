"""The runtime monitor: a spec's explicit safety automata run on the executed trace.

:class:`RuntimeMonitor` is the independent judge of a shielded (or unshielded)
run, item 4 of the product-shield issue. It compiles the spec into its
obligations (:func:`~mbds_formal.shields.obligations.compile_spec`: one minimal
safety automaton per guarantee instance) and steps every automaton explicitly,
with :class:`~mbds_formal.shields.obligations.ObligationTracker`, on the
abstraction's valuation of each state. It never looks at a shield's BDDs, so a
shield whose game were wrong would be caught here. Every obligation is
monitored, including the invariants a shield need not carry because the
abstraction's own safety predicate implies them (``implied``).

What the monitor reads. A step is ``(state, executed, next_state)``: the
environment's state before the step, the joint action the environment was told
to execute (the shield's output, or the agents' actions when there is no
shield; *stay* for an agent the environment ignores), and the environment's
state after the step. The real next state alone would hide the violations that
matter most: the gridworld resolves collisions physically (agents that would
share a cell or swap stay put, :mod:`mbds_formal.envs.gridworld_v0`), so the
positions after a step never show a collision. The monitor therefore also reads
what the *abstraction* predicts for the executed action,
``abstraction.successors(state, executed)``:

- if ``next_state`` is one of the predictions (the environment did what its
  model says: always, on the gridworld, when nothing collided), it is the only
  state read;
- otherwise the environment deviated from its model (it resolved a collision):
  every automaton reads ``next_state``, and an obligation is also violated if
  reading one of the predicted states instead would take its automaton to the
  sink. An unshielded collision thus reaches ``no_collision``'s sink although
  the agents never shared a cell.

The automata always continue from the environment's real state: the memory of
an obligation (the steps spent in a doorway, whether agent 0 went in first) is
that of the real trace, and the prediction is a one-step look at what the
executed action attempted. Without ``next_state`` the (unique) prediction is
read, which is the closed loop on the abstraction (``mbds simulate``).

Counting. An automaton that reaches its rejecting sink stays there until the
next :meth:`RuntimeMonitor.reset`, so each obligation is violated at most once
per episode; :meth:`RuntimeMonitor.step` reports it in the step it happens.
The counts accumulate over episodes: per obligation (episodes in which it was
violated) and per agent (violations of obligations that mention the agent, the
obligation's ``agents``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from mbds_formal.envs.abstraction import AgentId, FiniteAbstraction, JointAction, State
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.spec import Spec
from mbds_formal.shields.obligations import (
    CompiledSpec,
    Memory,
    Obligation,
    ObligationTracker,
    compile_spec,
)

__all__ = ["RuntimeMonitor", "Violation"]


@dataclass(frozen=True)
class Violation:
    """One obligation reaching its sink.

    Attributes:
        episode: the episode (0 for the first :meth:`RuntimeMonitor.reset`).
        t: the step of the episode (0: the initial state already violates it).
        obligation: the violated obligation (its ``name``, ``agents``, ``where()``).
    """

    episode: int
    t: int
    obligation: Obligation

    @property
    def name(self) -> str:
        return self.obligation.name

    def describe(self) -> str:
        """``file:line:col: t=5: name violated`` (where the guarantee is written)."""
        return f"{self.obligation.where()}: t={self.t}: {self.name} violated"


class RuntimeMonitor:
    """Every obligation of a spec, stepped explicitly on an executed trace (module docstring).

    Args:
        spec: a parsed spec, or one already compiled for ``abstraction``.
        abstraction: the abstraction whose states are read (``successors``, ``valuation``).

    Attributes:
        obligations: every obligation of the spec, in file order.
        t: steps read in the current episode.
        episodes: episodes started (resets).
        episode_violations: the violations of the current episode, in order.
        counts: per obligation name, the episodes in which it was violated.
        agent_counts: per agent, the violations of obligations that mention it.
        total: violations since construction.
        first: the first violation since construction (``None``: none yet).

    Raises:
        ShieldError: (positioned) the spec does not fit the abstraction.
    """

    def __init__(self, spec: Spec | CompiledSpec, abstraction: FiniteAbstraction) -> None:
        # the monitor checks every obligation, so it skips the "implied" analysis (BDDs)
        compiled = (
            spec
            if isinstance(spec, CompiledSpec)
            else compile_spec(spec, abstraction, builtin=False)
        )
        self.spec = compiled
        self.abstraction = abstraction
        self.obligations: list[Obligation] = list(compiled.obligations)
        self.tracker = ObligationTracker(self.obligations, abstraction)
        self._by_name = {o.name: o for o in self.obligations}
        self.t = 0
        self.episodes = 0
        self.episode_violations: list[Violation] = []
        self.counts: dict[str, int] = dict.fromkeys(self._by_name, 0)
        self.agent_counts: dict[AgentId, int] = dict.fromkeys(range(abstraction.n_agents), 0)
        self.total = 0
        self.first: Violation | None = None
        self._started = False
        self._violated: set[str] = set()

    # ------------------------------------------------------------ views
    @property
    def memory(self) -> Memory:
        """Every obligation's automaton state after the last state read."""
        return self.tracker.memory

    @property
    def violated(self) -> frozenset[str]:
        """The obligations violated in the current episode."""
        return frozenset(self._violated)

    def obligation(self, name: str) -> Obligation:
        """The obligation called ``name``.

        Raises:
            ShieldError: no obligation has that name.
        """
        try:
            return self._by_name[name]
        except KeyError:
            raise ShieldError(f"the spec has no obligation {name!r}") from None

    def involving(self, names: Iterable[str], agent: AgentId) -> list[str]:
        """The names among ``names`` of obligations that mention ``agent``."""
        return [n for n in names if agent in self._by_name[n].agents]

    # ------------------------------------------------------------ stepping
    def _record(self, memory: Memory) -> list[str]:
        new = []
        for o, q in zip(self.obligations, memory, strict=True):
            if o.violated(q) and o.name not in self._violated:
                self._violated.add(o.name)
                v = Violation(self.episodes - 1, self.t, o)
                self.episode_violations.append(v)
                self.counts[o.name] += 1
                for i in o.agents:
                    self.agent_counts[i] = self.agent_counts.get(i, 0) + 1
                self.total += 1
                if self.first is None:
                    self.first = v
                new.append(o.name)
        return new

    def reset(self, state: State) -> list[str]:
        """Start an episode: read its initial state.

        Returns:
            The obligations the initial state already violates (usually none).
        """
        self.episodes += 1
        self.t = 0
        self._violated = set()
        self.episode_violations = []
        self._started = True
        return self._record(self.tracker.reset(tuple(state)))

    def reads(
        self, state: State, executed: JointAction, next_state: State | None = None
    ) -> tuple[State, list[State]]:
        """The states the monitor reads for a step (module docstring).

        Returns:
            ``(real, attempted)``: the state the automata continue from, and the
            predicted states also checked for a violation (empty unless the
            environment deviated from the abstraction).

        Raises:
            ShieldError: no ``next_state`` although the abstraction predicts several.
        """
        predicted = self.abstraction.successors(tuple(state), tuple(int(a) for a in executed))
        if next_state is None:
            if len(predicted) != 1:
                raise ShieldError(
                    f"{len(predicted)} possible successors: give the monitor the next state"
                )
            return next(iter(predicted)), []
        real = tuple(next_state)
        if real in predicted:
            return real, []
        return real, sorted(predicted)

    def step(
        self, state: State, executed: JointAction, next_state: State | None = None
    ) -> list[str]:
        """Read one step of the executed trace.

        Args:
            state: the environment's state before the step.
            executed: the joint action it executed (agent order).
            next_state: its state after the step (``None``: the abstraction's
                prediction, which must then be unique).

        Returns:
            The names of the obligations violated by this step (each at most once an
            episode; their sink persists until :meth:`reset`).

        Raises:
            ShieldError: :meth:`reset` was not called, or the state or action has the
                wrong number of agents.
        """
        if not self._started:
            raise ShieldError("RuntimeMonitor.step before reset: give it the initial state first")
        real, attempted = self.reads(state, executed, next_state)
        before = self.tracker.memory
        after = self.tracker.advance(real)
        if attempted:
            merged = list(after)
            for s in attempted:
                val = self.abstraction.valuation(s)
                for n, (o, q) in enumerate(zip(self.obligations, before, strict=True)):
                    if o.sink is not None and o.violated(o.step(q, val)):
                        merged[n] = o.sink  # violated: the sink persists, as it would
            self.tracker.memory = after = tuple(merged)
        self.t += 1
        return self._record(after)

    def per_agent(self, names: Sequence[str]) -> dict[AgentId, list[str]]:
        """``names`` split by the agents their obligations mention (every agent a key)."""
        return {i: self.involving(names, i) for i in range(self.abstraction.n_agents)}
