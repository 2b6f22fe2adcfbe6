"""shields stage: k-step look-ahead shields and the shielding schemes built on them."""

from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.check import MaskingShielding, Shielding, TraceStep, check_shielding
from mbds_formal.shields.dynamic import (
    DynamicShielding,
    GroupShield,
    GroupShieldFactory,
    LocalGridAbstraction,
    cluster_agents,
)
from mbds_formal.shields.factored import FactoredShielding
from mbds_formal.shields.files import MealyMachine, ShieldFile, verify_machine
from mbds_formal.shields.kstep import KStepShield, ShieldGame, nearest, spec_invariants

__all__ = [
    "CentralizedShielding",
    "DynamicShielding",
    "FactoredShielding",
    "GroupShield",
    "GroupShieldFactory",
    "KStepShield",
    "LocalGridAbstraction",
    "MaskingShielding",
    "MealyMachine",
    "ShieldFile",
    "ShieldGame",
    "Shielding",
    "TraceStep",
    "check_shielding",
    "cluster_agents",
    "nearest",
    "spec_invariants",
    "verify_machine",
]
