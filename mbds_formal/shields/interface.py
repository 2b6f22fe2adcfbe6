"""The interface every shielding scheme shares, and the optional capabilities it declares.

A shielding scheme is an object with ``reset(state)`` and ``step(state, proposed) ->
(executed, replaced)`` (:class:`Shielding`). Beyond that a scheme may offer

- ``snapshot`` — ``snapshot()`` / ``restore(snap)``: its whole state as a hashable value,
  and going back to one (:class:`SnapshotShielding`; the closed-loop checker branches on
  it);
- ``safe_actions`` — ``safe_actions(state)``: per agent, the actions it would let through
  now (:class:`MaskingShielding`; action masks);
- ``counters`` — ``counters()``: what it did so far, as ``name -> int``
  (:class:`CountingShielding`; reports and benchmarks).

A scheme *declares* what it offers in a class attribute ``capabilities``
(:class:`Capabilities`); callers ask :func:`supports` instead of probing for methods. A
scheme that declares nothing offers nothing beyond ``reset``/``step``. A declaration the
object does not live up to (a declared method missing) is refused by :func:`supports`
with a :class:`~mbds_formal.errors.ShieldError` naming the method.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, ClassVar, Literal, Protocol, TypeGuard, overload, runtime_checkable

from mbds_formal.envs.abstraction import JointAction, State
from mbds_formal.errors import ShieldError

__all__ = [
    "Capability",
    "Capabilities",
    "NONE",
    "EVERY",
    "Shielding",
    "SnapshotShielding",
    "MaskingShielding",
    "CountingShielding",
    "capabilities_of",
    "supports",
    "missing_capability",
]

Capability = Literal["snapshot", "safe_actions", "counters"]
"""The name of an optional capability."""

_METHODS: dict[str, tuple[str, ...]] = {
    "snapshot": ("snapshot", "restore"),
    "safe_actions": ("safe_actions",),
    "counters": ("counters",),
}
"""The methods each capability promises."""


@dataclass(frozen=True)
class Capabilities:
    """What a scheme offers beyond ``reset``/``step`` (module docstring).

    Declared on the scheme's class: ``capabilities = Capabilities(snapshot=True, ...)``.
    """

    snapshot: bool = False
    safe_actions: bool = False
    counters: bool = False

    def names(self) -> tuple[str, ...]:
        """The declared capabilities, in declaration order."""
        return tuple(f.name for f in fields(self) if getattr(self, f.name))


NONE = Capabilities()
"""What a scheme without a declaration offers: nothing beyond ``reset``/``step``."""

EVERY = Capabilities(snapshot=True, safe_actions=True, counters=True)
"""Every optional capability (what the built-in schemes declare)."""


class Shielding(Protocol):
    """The interface every shielding scheme shares: ``reset`` and ``step``.

    ``step(state, proposed)`` returns the executed joint action and, per agent, whether
    its action was replaced. Optional capabilities are declared in ``capabilities``
    (module docstring); they are not part of this protocol, so that any object with
    ``reset`` and ``step`` is a scheme.
    """

    def reset(self, state: State) -> None: ...

    def step(self, state: State, proposed: JointAction) -> tuple[JointAction, tuple[bool, ...]]: ...


@runtime_checkable
class SnapshotShielding(Shielding, Protocol):
    """A scheme whose state can be saved and restored (capability ``snapshot``).

    ``snapshot()`` is hashable and cheap; ``restore(snapshot())`` changes nothing, and
    after ``restore(s)`` the scheme answers as it did when ``s`` was taken.
    """

    capabilities: ClassVar[Capabilities]

    def snapshot(self) -> Any: ...

    def restore(self, snap: Any) -> None: ...


@runtime_checkable
class MaskingShielding(Shielding, Protocol):
    """A scheme that can tell, before a step, which actions it would let through
    (capability ``safe_actions``).

    ``safe_actions(state)[i]`` is the set of actions ``a`` of agent ``i`` (global agent
    order) such that some joint proposal in which agent ``i`` proposes ``a`` is executed
    unchanged by ``step(state, proposal)`` now; an action outside the set is changed in
    every joint proposal. It does not advance the scheme's clock: ``safe_actions`` then
    ``step`` gives the same result as ``step`` alone (a scheme may build the shields
    ``step`` would build for this state, once). It raises where ``step`` would (no safe
    joint action). Used for action masks (``infos[agent]["action_mask"]``).
    """

    capabilities: ClassVar[Capabilities]

    def safe_actions(self, state: State) -> tuple[frozenset[int], ...]: ...


@runtime_checkable
class CountingShielding(Shielding, Protocol):
    """A scheme that reports what it did (capability ``counters``).

    ``counters()`` maps a counter name to its value since construction. The names the
    built-in schemes share: ``recomputes`` (shields built for a group that is new,
    expired or escaped its shield), ``merges`` and ``splits`` (dynamic shielding) and
    ``interventions`` (agent actions replaced).
    """

    capabilities: ClassVar[Capabilities]

    def counters(self) -> dict[str, int]: ...


def capabilities_of(shielding: object) -> Capabilities:
    """The capabilities ``shielding`` declares (:data:`NONE` when it declares none).

    Raises:
        ShieldError: ``capabilities`` is there but not a :class:`Capabilities`.
    """
    caps = getattr(type(shielding), "capabilities", NONE)
    if not isinstance(caps, Capabilities):
        raise ShieldError(
            f"{type(shielding).__name__}.capabilities is a {type(caps).__name__}, not a "
            "mbds_formal.shields.interface.Capabilities"
        )
    return caps


@overload
def supports(
    shielding: object, capability: Literal["snapshot"]
) -> TypeGuard[SnapshotShielding]: ...


@overload
def supports(
    shielding: object, capability: Literal["safe_actions"]
) -> TypeGuard[MaskingShielding]: ...


@overload
def supports(
    shielding: object, capability: Literal["counters"]
) -> TypeGuard[CountingShielding]: ...


@overload
def supports(shielding: object, capability: Capability) -> bool: ...


def supports(shielding: object, capability: Capability) -> bool:
    """Whether ``shielding`` declares ``capability`` (and so has its methods).

    Raises:
        ShieldError: an unknown capability name, or a declared capability whose
            methods the object lacks.
    """
    methods = _METHODS.get(capability)
    if methods is None:
        raise ShieldError(
            f"unknown shielding capability {capability!r}: expected one of {', '.join(_METHODS)}"
        )
    if not getattr(capabilities_of(shielding), capability):
        return False
    missing = [m for m in methods if not callable(getattr(shielding, m, None))]
    if missing:
        raise ShieldError(
            f"{type(shielding).__name__} declares the capability {capability!r} but has no "
            f"{'/'.join(m + '()' for m in missing)}"
        )
    return True


def missing_capability(shielding: object, capability: Capability, purpose: str) -> ShieldError:
    """The error to raise when ``shielding`` does not support ``capability``, which
    ``purpose`` needs::

        if not supports(shielding, "snapshot"):
            raise missing_capability(shielding, "snapshot", "the exhaustive check")
    """
    declared = ", ".join(capabilities_of(shielding).names()) or "none"
    methods = "/".join(m + "()" for m in _METHODS[capability])
    return ShieldError(
        f"{type(shielding).__name__} does not declare the capability {capability!r} "
        f"({methods}), which {purpose} needs (it declares: {declared})"
    )
