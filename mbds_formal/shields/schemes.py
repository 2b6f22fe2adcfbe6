"""The registry of shielding schemes: one place that knows the names and how to build each.

``central`` (:class:`~mbds_formal.shields.centralized.CentralizedShielding`),
``factored`` (:class:`~mbds_formal.shields.factored.FactoredShielding`) and ``dynamic``
(:class:`~mbds_formal.shields.dynamic.DynamicShielding`) are registered here; a new
scheme registers a :class:`Scheme` with :func:`register`.

- :func:`make` builds a scheme by name from an abstraction, ``k`` and options (the
  experiment runner, the benchmarks and ``mbds simulate`` all go through it);
- :func:`synthesize` builds a scheme at its start cells and enumerates the Mealy
  machines of its shields into a :class:`~mbds_formal.shields.files.ShieldFile`
  (``mbds synth``);
- :func:`from_file` rebuilds the scheme a shield file describes (``mbds check``,
  ``mbds simulate --shield``).

An unknown name is a :class:`~mbds_formal.errors.ShieldError` that lists the known ones.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mbds_formal.envs.abstraction import FiniteAbstraction, Group, State
from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
from mbds_formal.envs.gridworld_maps import GridMap
from mbds_formal.errors import FormatError, ShieldError
from mbds_formal.ltl.spec import Spec
from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.dynamic import DynamicShielding
from mbds_formal.shields.factored import FactoredShielding
from mbds_formal.shields.files import ShieldFile
from mbds_formal.shields.interface import Shielding
from mbds_formal.shields.local import AnyGroupShield, GroupShield, GroupShieldFactory
from mbds_formal.shields.mealy import enumerate_mealy
from mbds_formal.shields.obligations import CompiledSpec, compile_spec
from mbds_formal.symbolic.backend import BackendName

__all__ = [
    "Scheme",
    "register",
    "get",
    "names",
    "stored_names",
    "make",
    "from_file",
    "synthesize",
]

Groups = Callable[
    [Any, GridworldAbstraction, State, CompiledSpec | None], list[tuple[Group, AnyGroupShield]]
]
"""``(scheme just reset, abstraction, state, compiled spec) -> [(group, its shield)]``: the
group shields whose Mealy machines a shield file stores."""


@dataclass(frozen=True)
class Scheme:
    """One registered shielding scheme.

    Attributes:
        name: the name users give (``--scheme``, shield files, experiment configs).
        build: ``build(abstraction, k, *, spec, terminal, duration, backend, **options)``.
        options: the scheme's own keyword options (beyond ``spec``, ``terminal``,
            ``duration`` and ``backend``), stored in a shield file's ``config``.
        defaults: ``defaults(k)``: the value :func:`synthesize` stores for each option
            left ``None``.
        groups: how to read a freshly reset scheme's group shields for a shield file
            (``None``: the scheme cannot be stored in a file).
        summary: one line for listings.
    """

    name: str
    build: Callable[..., Shielding]
    options: tuple[str, ...] = ()
    defaults: Callable[[int], dict[str, int]] = lambda k: {}
    groups: Groups | None = None
    summary: str = ""


_REGISTRY: dict[str, Scheme] = {}


def register(scheme: Scheme) -> None:
    """Add a scheme to the registry.

    Raises:
        ShieldError: the name is taken.
    """
    if scheme.name in _REGISTRY:
        raise ShieldError(f"a shielding scheme named {scheme.name!r} is already registered")
    _REGISTRY[scheme.name] = scheme


def names() -> tuple[str, ...]:
    """The registered scheme names, in registration order."""
    return tuple(_REGISTRY)


def stored_names() -> tuple[str, ...]:
    """The registered schemes a shield file can hold."""
    return tuple(n for n, s in _REGISTRY.items() if s.groups is not None)


def get(name: str) -> Scheme:
    """The registered scheme called ``name``.

    Raises:
        ShieldError: no such scheme (the message lists the known ones).
    """
    hit = _REGISTRY.get(name)
    if hit is None:
        raise ShieldError(
            f"unknown shielding scheme {name!r}: expected one of {', '.join(_REGISTRY)}"
        )
    return hit


def make(
    scheme: str,
    abstraction: FiniteAbstraction,
    k: int,
    *,
    spec: Spec | CompiledSpec | None = None,
    terminal: bool = False,
    duration: int | None = None,
    backend: BackendName | None = None,
    **options: int | None,
) -> Shielding:
    """The scheme called ``scheme`` on ``abstraction`` with look-ahead ``k``.

    Args:
        scheme: a registered name (:func:`names`).
        abstraction: the abstraction (over all agents).
        k: the look-ahead.
        spec: a spec (parsed or compiled) whose obligations the shields carry
            (``None``: the abstraction's built-in predicate only).
        terminal: end every shield's horizon in the controlled invariant.
        duration: steps a shield is used before it is recomputed (``None``: ``k``).
        backend: the BDD backend.
        options: the scheme's own options (:attr:`Scheme.options`; ``None``: the
            scheme's default): ``radius``, the clustering radius of ``dynamic`` (default
            ``2k``); ``region_size`` and ``capacity``, the regions of ``factored``.

    Raises:
        ShieldError: an unknown scheme, an option the scheme does not take, or what the
            scheme's constructor refuses (a spec it cannot carry, positioned).
    """
    entry = get(scheme)
    extra = [n for n, v in options.items() if v is not None and n not in entry.options]
    if extra:
        takes = ", ".join(entry.options) or "none"
        raise ShieldError(f"the {scheme} scheme takes no {', '.join(extra)} (its options: {takes})")
    given = {n: v for n, v in options.items() if v is not None}
    return entry.build(
        abstraction, k, spec=spec, terminal=terminal, duration=duration, backend=backend, **given
    )


def _config_int(config: dict[str, Any], key: str, *, required: bool) -> int | None:
    value = config.get(key)
    if value is None:
        if required:
            raise FormatError(f"$.config: missing field {key!r}", file="<config>")
        return None
    if not isinstance(value, int) or isinstance(value, bool):
        raise FormatError(
            f"$.config.{key}: expected int, got {type(value).__name__}", file="<config>"
        )
    return value


def from_file(sf: ShieldFile, ab: GridworldAbstraction | None = None) -> Shielding:
    """The shielding scheme a file's ``scheme``, ``config`` and spec describe.

    Raises:
        FormatError: a config field missing or of the wrong type.
        ShieldError: an unknown scheme, or a stored spec that does not fit the map and agents.
    """
    entry = get(sf.scheme)
    ab = ab or GridworldAbstraction(sf.grid, sf.agents)
    options = {n: _config_int(sf.config, n, required=True) for n in entry.options}
    return make(
        sf.scheme,
        ab,
        sf.k,
        spec=sf.compiled(ab),
        terminal=sf.terminal,
        duration=_config_int(sf.config, "duration", required=False),
        backend=None,
        **options,
    )


def synthesize(
    grid: GridMap,
    agents: int,
    k: int,
    scheme: str,
    start: Sequence[tuple[int, int]],
    *,
    terminal: bool = False,
    spec: Spec | None = None,
    spec_name: str = "builtin",
    spec_text: str | None = None,
    radius: int | None = None,
    region_size: int | None = None,
    capacity: int | None = None,
    duration: int | None = None,
    max_states: int = 20_000,
) -> ShieldFile:
    """Synthesize the shields of a scheme from ``start`` and enumerate their Mealy machines.

    ``central``: one machine over all agents; ``factored``: one machine per non-empty
    region's shield; ``dynamic``: one per initial group. Every scheme keeps the
    gridworld's built-in predicate and carries the obligations of ``spec`` (a parsed
    spec; ``spec_text`` is stored in the file so that ``mbds check`` can rebuild its
    automata): a machine's states then include the automaton states of the obligations
    with memory. Options the scheme does not take (``radius`` for ``central``, say) are
    not stored; those it takes and left ``None`` get the scheme's defaults.

    Raises:
        ShieldError: an unknown scheme or one a file cannot hold, a bad start, a spec
            that does not fit, or a machine above ``max_states``.
    """
    entry = get(scheme)
    if entry.groups is None:
        raise ShieldError(
            f"the {scheme} scheme cannot be stored in a shield file "
            f"(those that can: {', '.join(stored_names())})"
        )
    ab = GridworldAbstraction(grid, agents)
    state = ab.abstract(start)
    if not ab.is_safe(state):
        raise ShieldError(f"start cells {list(start)} are not distinct free cells")
    compiled = None if spec is None else compile_spec(spec, ab)
    if compiled is not None and spec_text is None:
        raise ShieldError("a spec needs its text (spec_text) to be stored in the shield file")
    cells = tuple(int(s[0]) for s in state)
    sf = ShieldFile(grid, agents, k, scheme, tuple(start), [], terminal, spec_name)
    sf.spec_text = spec_text if compiled is not None else None
    given = {"radius": radius, "region_size": region_size, "capacity": capacity}
    defaults = entry.defaults(k)
    sf.config = {n: given[n] if given.get(n) is not None else defaults[n] for n in entry.options}
    if duration is not None:
        sf.config["duration"] = duration
    shielding = from_file(sf, ab)
    shielding.reset(state)
    for g, gs in sorted(entry.groups(shielding, ab, state, compiled), key=lambda e: e[0]):
        mine = tuple(cells[i] for i in g)

        def allowed(t: int, cs: tuple[int, ...], q: tuple[int, ...] = (), gs=gs) -> frozenset:
            return gs.allowed(t, tuple((c,) for c in cs), q)

        # a shield that needed no synthesis (closed-form tables) carries no obligation
        monitors, memory = (
            (gs.shield.game.monitors, gs.shield.memory) if isinstance(gs, GroupShield) else ([], ())
        )
        sf.machines.append(
            enumerate_mealy(
                allowed,
                ab,
                g,
                mine,
                k,
                monitors=monitors,
                memory=memory,
                max_states=max_states,
            )
        )
    return sf


# ---------------------------------------------------------------- the built-in schemes


def _central_groups(
    sh: CentralizedShielding, ab: GridworldAbstraction, state: State, spec: CompiledSpec | None
) -> list[tuple[Group, AnyGroupShield]]:
    # the central shield on the cells reachable in k steps: the same machine, much faster
    group = tuple(range(ab.n_agents))
    factory = GroupShieldFactory(ab, sh.k, terminal=sh.terminal, cache=False, spec=spec)
    memory = dict(zip((o.index for o in sh.game.monitors), sh.memory, strict=True))
    return [(group, factory.build(group, state, memory))]


def _factored_groups(
    sh: FactoredShielding, ab: GridworldAbstraction, state: State, spec: CompiledSpec | None
) -> list[tuple[Group, AnyGroupShield]]:
    return [(g, gs) for g, gs, _t in sh.shields.values()]


def _dynamic_groups(
    sh: DynamicShielding, ab: GridworldAbstraction, state: State, spec: CompiledSpec | None
) -> list[tuple[Group, AnyGroupShield]]:
    return [(g, gs) for g, (gs, _t) in [*sh.shields.items(), *sh.free.items()]]


register(
    Scheme(
        "central",
        CentralizedShielding,
        groups=_central_groups,
        summary="one k-step shield over every agent (the baseline that does not scale)",
    )
)
register(
    Scheme(
        "factored",
        FactoredShielding,
        options=("region_size", "capacity"),
        defaults=lambda k: {"region_size": 3, "capacity": 2},
        groups=_factored_groups,
        summary="one shield per fixed region (ElSayed-Aly et al., AAMAS 2021)",
    )
)
register(
    Scheme(
        "dynamic",
        DynamicShielding,
        options=("radius",),
        defaults=lambda k: {"radius": 2 * k},
        groups=_dynamic_groups,
        summary="per-group shields that merge, split and recompute (Algorithm 1)",
    )
)
