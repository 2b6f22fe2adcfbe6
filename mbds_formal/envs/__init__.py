"""envs stage: environments and their given finite abstractions.

- the abstraction protocol every shield is built on (:mod:`.abstraction`:
  :class:`FiniteAbstraction`, :class:`LocalizableAbstraction`);
- the gridworld: its maps (:func:`load_map`, :class:`GridMap`), its abstraction
  (:class:`GridworldAbstraction`) and the PettingZoo env (:mod:`gridworld_v0`);
- the particle worlds (mpe2 with a brake): the PettingZoo envs :mod:`spread_v0`
  and :mod:`adversary_v0` and their sound abstraction of momentum
  (:class:`ParticleAbstraction`).

Names are imported on first use, so importing one environment does not load the
others (the particle worlds load mpe2 and pygame).
"""

from __future__ import annotations

from mbds_formal._lazy import lazy_exports

_EXPORTS: dict[str, tuple[str, str | None]] = {
    "FiniteAbstraction": ("mbds_formal.envs.abstraction", "FiniteAbstraction"),
    "LocalizableAbstraction": ("mbds_formal.envs.abstraction", "LocalizableAbstraction"),
    "LocalView": ("mbds_formal.envs.abstraction", "LocalView"),
    "GridMap": ("mbds_formal.envs.gridworld_maps", "GridMap"),
    "load_map": ("mbds_formal.envs.gridworld_maps", "load_map"),
    "GridworldAbstraction": ("mbds_formal.envs.gridworld_abstraction", "GridworldAbstraction"),
    "gridworld_v0": ("mbds_formal.envs.gridworld_v0", None),
    "ParticleAbstraction": ("mbds_formal.envs.particle_abstraction", "ParticleAbstraction"),
    "spread_v0": ("mbds_formal.envs.spread_v0", None),
    "adversary_v0": ("mbds_formal.envs.adversary_v0", None),
}
"""Public name -> (module, attribute; ``None``: the module itself)."""

__all__ = list(_EXPORTS)


__getattr__, __dir__ = lazy_exports("mbds_formal.envs", _EXPORTS, globals())
