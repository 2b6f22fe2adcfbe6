"""mbds-formal: a formal-methods toolkit for safe multi-agent reinforcement learning.

The names a user starts from are here (imported on first use, so ``import
mbds_formal`` stays cheap)::

    from mbds_formal import load_spec, translate, DynamicShielding, gridworld_v0

- specs: :func:`load_spec`, :func:`parse_spec`, :func:`parse_formula`;
- automata: :func:`translate` (a safety formula to its minimal deterministic
  automaton), :func:`read_hoa`, :func:`to_hoa`;
- games: :func:`read_slugsin`, :func:`read_structuredslugs`, :func:`solve_gr1`;
- shields: :func:`compile_spec` (a spec's obligations over an abstraction) and the
  three schemes :class:`CentralizedShielding`, :class:`FactoredShielding`,
  :class:`DynamicShielding`;
- environments: :mod:`gridworld_v0` (the PettingZoo gridworld), :func:`load_map`,
  :class:`GridworldAbstraction`;
- training: :class:`ShieldedParallelEnv` (the shield wrapper) and
  :class:`RuntimeMonitor`.

The stages themselves are sub-packages (``docs/architecture.md``):
:mod:`mbds_formal.ltl`, :mod:`mbds_formal.automata`, :mod:`mbds_formal.symbolic`,
:mod:`mbds_formal.games`, :mod:`mbds_formal.envs`, :mod:`mbds_formal.shields`,
:mod:`mbds_formal.marl`.
"""

from __future__ import annotations

from mbds_formal._lazy import lazy_exports

__version__ = "0.1.0"

_EXPORTS: dict[str, tuple[str, str | None]] = {
    "load_spec": ("mbds_formal.ltl.spec", "load_spec"),
    "parse_spec": ("mbds_formal.ltl.spec", "parse_spec"),
    "parse_formula": ("mbds_formal.ltl.parser", "parse_formula"),
    "translate": ("mbds_formal.automata.translate", "translate"),
    "read_hoa": ("mbds_formal.automata.hoa", "read_hoa"),
    "to_hoa": ("mbds_formal.automata.hoa", "to_hoa"),
    "read_slugsin": ("mbds_formal.games.slugs", "read_slugsin"),
    "read_structuredslugs": ("mbds_formal.games.structured", "read_structuredslugs"),
    "solve_gr1": ("mbds_formal.games.gr1", "solve_gr1"),
    "compile_spec": ("mbds_formal.shields.obligations", "compile_spec"),
    "CentralizedShielding": ("mbds_formal.shields.centralized", "CentralizedShielding"),
    "FactoredShielding": ("mbds_formal.shields.factored", "FactoredShielding"),
    "DynamicShielding": ("mbds_formal.shields.dynamic", "DynamicShielding"),
    "gridworld_v0": ("mbds_formal.envs.gridworld_v0", None),
    "load_map": ("mbds_formal.envs.gridworld_maps", "load_map"),
    "GridworldAbstraction": ("mbds_formal.envs.gridworld_abstraction", "GridworldAbstraction"),
    "ShieldedParallelEnv": ("mbds_formal.marl.wrapper", "ShieldedParallelEnv"),
    "RuntimeMonitor": ("mbds_formal.marl.monitor", "RuntimeMonitor"),
}
"""Public name -> (module, attribute; ``None``: the module itself)."""

__all__ = ["__version__", *_EXPORTS]


__getattr__, __dir__ = lazy_exports("mbds_formal", _EXPORTS, globals())
