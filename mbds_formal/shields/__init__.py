"""shields stage: k-step look-ahead shields and the shielding schemes built on them."""

from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.check import Shielding, TraceStep, check_shielding
from mbds_formal.shields.kstep import KStepShield, ShieldGame, nearest, spec_invariants

__all__ = [
    "CentralizedShielding",
    "KStepShield",
    "ShieldGame",
    "Shielding",
    "TraceStep",
    "check_shielding",
    "nearest",
    "spec_invariants",
]
