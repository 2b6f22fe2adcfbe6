"""A shield in the loop of a PettingZoo parallel environment.

:class:`ShieldedParallelEnv` wraps an environment that exposes its abstract
model (:class:`ShieldableEnv`, e.g. :class:`~mbds_formal.envs.gridworld_v0.GridworldEnv`)
and puts a shielding scheme (:class:`~mbds_formal.shields.CentralizedShielding`,
:class:`~mbds_formal.shields.FactoredShielding`,
:class:`~mbds_formal.shields.DynamicShielding`, or any object with
``reset(state)`` and ``step(state, proposed) -> (executed, replaced)``) between
the agents' actions and the environment:

- ``mode="substitute"`` (the paper's setting): the shield replaces unsafe
  actions; every agent whose action was replaced gets ``penalty`` added to its
  reward, so that it learns to avoid proposing it.
- ``mode="mask"``: every info also carries ``"action_mask"``, an ``int8`` array
  as long as the agent's action space (``Discrete(n)``), with 1 for the actions the
  shield allows at the *next* decision (PettingZoo's convention; the observation
  space is unchanged). The scheme must declare the ``safe_actions`` capability
  (:mod:`mbds_formal.shields.interface`); the mask comes from
  ``shielding.safe_actions(state)`` — per agent, the actions that appear in
  at least one safe joint action of its shield group. The shield still decides
  every step (a safety net: a per-agent mask cannot rule out a bad *combination*
  of allowed actions), but no penalty is added: an agent that sampled from its
  mask did nothing wrong, and the learner is meant to use the mask instead.

Frozen agents (at their goal, see ``env.frozen``) propose *stay* to the shield,
since that is what the environment will do with them; this is not counted as a
replacement. Should the shield move a frozen agent (to make room for another),
the wrapper passes it in ``env.step(..., unfreeze=...)`` so that the environment
executes exactly what the shield decided.

Violations. Given ``monitor=`` (a :class:`~mbds_formal.marl.monitor.RuntimeMonitor`,
or a spec to build one from), the wrapper runs the spec's explicit automata on
the executed trace and reports ``infos[agent]["violations"]``: the names of the
obligations mentioning that agent violated at this step (``[]`` otherwise).
:class:`MonitoredParallelEnv` does the same for an unshielded environment, so
shielded and unshielded runs are judged by the same monitor.
"""

from __future__ import annotations

from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from mbds_formal.envs.abstraction import FiniteAbstraction, JointAction, State
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.spec import Spec
from mbds_formal.marl.monitor import RuntimeMonitor
from mbds_formal.shields.interface import (
    MaskingShielding,
    Shielding,
    missing_capability,
    supports,
)
from mbds_formal.shields.obligations import CompiledSpec

__all__ = ["ShieldableEnv", "ShieldedParallelEnv", "MonitoredParallelEnv", "StepResult"]

Mode = Literal["substitute", "mask"]
MonitorArg = RuntimeMonitor | Spec | CompiledSpec | None

StepResult = tuple[
    dict[str, Any],
    dict[str, float],
    dict[str, bool],
    dict[str, bool],
    dict[str, dict[str, Any]],
]
"""What a parallel environment's ``step`` returns: observations, rewards, terminations,
truncations and infos, each keyed by agent."""


@runtime_checkable
class ShieldableEnv(Protocol):
    """A parallel environment whose abstract model a shield can use.

    ``possible_agents`` fixes the agent order of the abstraction's states and
    joint actions. Optionally, the environment has a ``frozen`` property (a
    tuple of bools in agent order: agents whose next action is ignored) and
    then its ``step`` accepts ``unfreeze=`` (agents whose action must be
    executed anyway), as :class:`~mbds_formal.envs.gridworld_v0.GridworldEnv`.
    """

    possible_agents: list[str]
    abstraction: FiniteAbstraction

    def abstract_state(self) -> State: ...


class _Delegating(BaseParallelWrapper[str, Any, int]):
    """A parallel wrapper whose agents and metadata are the wrapped environment's."""

    @property
    def possible_agents(self) -> list[str]:
        """The wrapped environment's agents, in the abstraction's order."""
        return list(self.env.possible_agents)

    @property
    def agents(self) -> list[str]:
        """The wrapped environment's live agents."""
        return list(self.env.agents)

    @property
    def metadata(self) -> dict[str, Any]:
        """The wrapped environment's metadata."""
        return dict(getattr(self.env, "metadata", {}))


class ShieldedParallelEnv(_Delegating):
    """A :class:`ShieldableEnv` with a shielding scheme between agents and environment.

    Args:
        env: the environment (observation/action spaces, agents, render, close and
            state are its own).
        shielding: the scheme (``reset(state)``; ``step(state, proposed)`` ->
            ``(executed, replaced)``); mask mode needs one that declares the
            ``safe_actions`` capability (:mod:`mbds_formal.shields.interface`).
        mode: ``"substitute"`` or ``"mask"`` (module docstring).
        penalty: added to the reward of every agent whose action was replaced
            (substitute mode only).
        monitor: a runtime monitor on ``env.abstraction`` (or a spec to build one
            from): every info then carries ``"violations"`` (module docstring).

    Attributes:
        interventions: actions replaced in this episode.
        total_interventions: actions replaced since construction.
        last_executed: the joint action executed by the last step (agent order).
        monitor: the runtime monitor, or ``None``.

    Raises:
        ShieldError: ``env`` is not a :class:`ShieldableEnv`, ``shielding`` lacks
            ``reset``/``step`` (or does not declare ``safe_actions`` in mask mode), or
            ``mode`` is unknown.
    """

    def __init__(
        self,
        env: Any,
        shielding: Shielding,
        mode: Mode = "substitute",
        penalty: float = -1.0,
        monitor: MonitorArg = None,
    ) -> None:
        missing = [
            name
            for name in ("possible_agents", "abstraction", "abstract_state", "reset", "step")
            if not hasattr(env, name)
        ]
        if missing or not callable(env.abstract_state):
            lacks = ", ".join(missing) or "a callable abstract_state"
            raise ShieldError(
                f"{type(env).__name__} cannot be shielded: it lacks {lacks} (a ShieldableEnv "
                "needs possible_agents, abstraction and abstract_state(), e.g. "
                "mbds_formal.envs.gridworld_v0.GridworldEnv)"
            )
        if mode not in ("substitute", "mask"):
            raise ShieldError(f"unknown shield mode {mode!r}: expected 'substitute' or 'mask'")
        lacking = [m for m in ("reset", "step") if not callable(getattr(shielding, m, None))]
        if lacking:
            raise ShieldError(
                f"{type(shielding).__name__} is not a shielding scheme: it lacks "
                f"{', '.join(m + '()' for m in lacking)}"
            )
        self._masking: MaskingShielding | None = None
        if supports(shielding, "safe_actions"):
            self._masking = shielding
        elif mode == "mask":
            raise missing_capability(shielding, "safe_actions", "mode 'mask'")
        super().__init__(env)
        self.shielding = shielding
        self.mode: Mode = mode
        self.penalty = float(penalty)
        self.interventions = 0
        self.total_interventions = 0
        self.last_executed: JointAction = ()
        self.monitor = _as_monitor(monitor, env)

    def _frozen(self) -> tuple[bool, ...]:
        frozen = getattr(self.env, "frozen", None)
        n = len(self.env.possible_agents)
        return tuple(bool(f) for f in frozen) if frozen is not None else (False,) * n

    # ------------------------------------------------------------ masks
    def action_masks(self) -> dict[str, np.ndarray]:
        """Per agent, the ``int8`` mask of the actions the shield allows now (1 = allowed).

        A frozen agent's mask allows *stay* only (its action is ignored). An agent
        with no allowed action (never, for a correct shield) also gets *stay* only.

        Raises:
            ShieldError: the scheme does not declare ``safe_actions``, or returned the
                wrong length.
        """
        if self._masking is None:
            raise missing_capability(self.shielding, "safe_actions", "action_masks()")
        agents = self.env.possible_agents
        safe = tuple(self._masking.safe_actions(self.env.abstract_state()))
        if len(safe) != len(agents):
            raise ShieldError(f"safe_actions gave {len(safe)} action sets for {len(agents)} agents")
        out = {}
        for a, allowed, frozen in zip(agents, safe, self._frozen(), strict=True):
            mask = np.zeros(int(self.env.action_space(a).n), dtype=np.int8)
            for act in () if frozen else allowed:
                mask[int(act)] = 1
            if not mask.any():
                mask[0] = 1
            out[a] = mask
        return out

    def _add_masks(self, infos: dict[str, dict[str, Any]]) -> None:
        if self.mode != "mask" or not self.env.agents:
            return
        for a, mask in self.action_masks().items():
            if a in infos:
                infos[a]["action_mask"] = mask

    # ------------------------------------------------------------ episode
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        """Reset the environment, then the shield on its abstract state.

        Returns:
            The environment's observations and infos (plus ``"action_mask"`` in mask mode).
        """
        obs, infos = self.env.reset(seed=seed, options=options)
        self.shielding.reset(self.env.abstract_state())
        self.interventions = 0
        self.last_executed = ()
        infos = {a: dict(i) for a, i in infos.items()}
        if self.monitor is not None:
            _report(infos, self.monitor, self.env, self.monitor.reset(self.env.abstract_state()))
        self._add_masks(infos)
        return obs, infos

    def step(self, actions: dict[str, Any]) -> StepResult:
        """Shield the agents' actions, then step the environment with the executed ones.

        Args:
            actions: ``agent -> action``; frozen agents may be left out (they propose stay).

        Returns:
            The environment's step result; ``infos[agent]["shield"]`` is
            ``{"proposed": a, "executed": b, "replaced": bool}`` (``proposed`` is what the
            shield saw: 0 for a frozen agent), and in mask mode ``infos[agent]["action_mask"]``
            is the mask for the next decision (left out once the episode is over). With a
            monitor, ``infos[agent]["violations"]`` lists the obligations mentioning the
            agent that this step violated.

        Raises:
            ShieldError: an action missing for a non-frozen live agent, or the shield fails.
        """
        agents = self.env.possible_agents
        if not self.env.agents:
            return self.env.step({})
        frozen = self._frozen()
        live = set(self.env.agents)
        proposed = []
        for a, f in zip(agents, frozen, strict=True):
            if f or a not in live:
                proposed.append(0)
            elif a in actions:
                proposed.append(int(actions[a]))
            else:
                raise ShieldError(f"no action for {a}, which is live and not frozen")
        state = self.env.abstract_state()
        executed, replaced = self.shielding.step(state, tuple(proposed))
        executed = tuple(int(b) for b in executed)
        replaced = tuple(bool(r) for r in replaced)
        if len(executed) != len(agents) or len(replaced) != len(agents):
            raise ShieldError(
                f"the shield answered {len(executed)} actions / {len(replaced)} flags "
                f"for {len(agents)} agents"
            )
        self.last_executed = executed
        env_actions = {a: b for a, b in zip(agents, executed, strict=True) if a in live}
        unfreeze = [a for a, f, b in zip(agents, frozen, executed, strict=True) if f and b != 0]
        if unfreeze:
            result = self.env.step(env_actions, unfreeze=unfreeze)
        else:
            result = self.env.step(env_actions)
        obs, rewards, terminations, truncations, infos = result
        n_replaced = sum(replaced)
        self.interventions += n_replaced
        self.total_interventions += n_replaced
        rewards = dict(rewards)
        infos = {a: dict(i) for a, i in infos.items()}
        for a, p, b, r in zip(agents, proposed, executed, replaced, strict=True):
            if a not in infos:
                continue
            infos[a]["shield"] = {"proposed": p, "executed": b, "replaced": r}
            if r and self.mode == "substitute" and a in rewards:
                rewards[a] = rewards[a] + self.penalty
        if self.monitor is not None:
            names = self.monitor.step(state, executed, self.env.abstract_state())
            _report(infos, self.monitor, self.env, names)
        self._add_masks(infos)
        return obs, rewards, terminations, truncations, infos


def _as_monitor(monitor: MonitorArg, env: Any) -> RuntimeMonitor | None:
    if monitor is None or isinstance(monitor, RuntimeMonitor):
        return monitor
    if isinstance(monitor, Spec | CompiledSpec):
        return RuntimeMonitor(monitor, env.abstraction)
    raise ShieldError(
        f"monitor must be a RuntimeMonitor, a Spec or a CompiledSpec, not {type(monitor).__name__}"
    )


def _report(
    infos: dict[str, dict[str, Any]], monitor: RuntimeMonitor, env: Any, names: list[str]
) -> None:
    """``infos[agent]["violations"]``: the names among ``names`` that mention the agent."""
    for i, a in enumerate(env.possible_agents):
        if a in infos:
            infos[a]["violations"] = monitor.involving(names, i)


class MonitoredParallelEnv(_Delegating):
    """A :class:`ShieldableEnv` with a runtime monitor and no shield (the unshielded run).

    The environment steps the agents' actions unchanged; the monitor reads the
    executed joint action (*stay* for a frozen agent, whose action the environment
    ignores) and every info carries ``"violations"``, as in :class:`ShieldedParallelEnv`.

    Args:
        env: the environment.
        monitor: a :class:`~mbds_formal.marl.monitor.RuntimeMonitor` on ``env.abstraction``,
            or a spec (parsed or compiled) to build one from.

    Raises:
        ShieldError: ``env`` is not a :class:`ShieldableEnv`, or ``monitor`` is neither a
            monitor nor a spec.
    """

    def __init__(self, env: Any, monitor: RuntimeMonitor | Spec | CompiledSpec) -> None:
        missing = [
            n for n in ("possible_agents", "abstraction", "abstract_state") if not hasattr(env, n)
        ]
        if missing:
            raise ShieldError(
                f"{type(env).__name__} cannot be monitored: it lacks {', '.join(missing)} "
                "(a ShieldableEnv, e.g. mbds_formal.envs.gridworld_v0.GridworldEnv)"
            )
        mon = _as_monitor(monitor, env)
        if mon is None:
            raise ShieldError("MonitoredParallelEnv needs a monitor (or a spec)")
        super().__init__(env)
        self.monitor: RuntimeMonitor = mon

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        """Reset the environment, then the monitor on its abstract state."""
        obs, infos = self.env.reset(seed=seed, options=options)
        infos = {a: dict(i) for a, i in infos.items()}
        _report(infos, self.monitor, self.env, self.monitor.reset(self.env.abstract_state()))
        return obs, infos

    def step(self, actions: dict[str, Any]) -> StepResult:
        """Step the environment with ``actions``; the monitor reads the executed step."""
        if not self.env.agents:
            return self.env.step(actions)
        agents = self.env.possible_agents
        frozen = getattr(self.env, "frozen", None) or (False,) * len(agents)
        live = set(self.env.agents)
        state = self.env.abstract_state()
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        # the environment validated the actions; frozen and dead agents stayed
        executed = tuple(
            0 if f or a not in live else int(actions[a])
            for a, f in zip(agents, frozen, strict=True)
        )
        names = self.monitor.step(state, executed, self.env.abstract_state())
        infos = {a: dict(i) for a, i in infos.items()}
        _report(infos, self.monitor, self.env, names)
        return obs, rewards, terminations, truncations, infos
