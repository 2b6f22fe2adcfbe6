"""shields stage: k-step look-ahead shields and the shielding schemes built on them."""

from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.check import MaskingShielding, Shielding, TraceStep, check_shielding
from mbds_formal.shields.dynamic import (
    DynamicShielding,
    GroupShield,
    GroupShieldFactory,
    ObligationWatch,
    cluster_agents,
)
from mbds_formal.shields.factored import FactoredShielding
from mbds_formal.shields.files import MealyMachine, ShieldFile, verify_machine
from mbds_formal.shields.kstep import KStepShield, ShieldGame, nearest
from mbds_formal.shields.obligations import (
    CompiledSpec,
    Obligation,
    ObligationTracker,
    compile_spec,
)

__all__ = [
    "CentralizedShielding",
    "CompiledSpec",
    "Obligation",
    "ObligationTracker",
    "compile_spec",
    "DynamicShielding",
    "FactoredShielding",
    "GroupShield",
    "GroupShieldFactory",
    "KStepShield",
    "ObligationWatch",
    "MaskingShielding",
    "MealyMachine",
    "ShieldFile",
    "ShieldGame",
    "Shielding",
    "TraceStep",
    "check_shielding",
    "cluster_agents",
    "nearest",
    "verify_machine",
]
