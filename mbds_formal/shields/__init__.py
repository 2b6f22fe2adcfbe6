"""shields stage: k-step look-ahead shields and the shielding schemes built on them.

The names a user starts from: the three schemes (built by name through
:mod:`mbds_formal.shields.schemes`), :func:`compile_spec`, the :class:`Shielding`
interface and its declared :class:`Capabilities` (:func:`supports`), shield files
(:class:`ShieldFile`, :func:`load`, :func:`save`) with their :class:`MealyMachine`\\ s and
:func:`verify_machine`, and the closed-loop :func:`check_shielding`. The building blocks
(``ShieldGame``, ``KStepShield``, ``nearest``, ``GroupShieldFactory``, ``ObligationWatch``,
``cluster_agents``, ``TraceStep``, ...) stay importable from their modules.
"""

from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.check import check_shielding
from mbds_formal.shields.dynamic import DynamicShielding
from mbds_formal.shields.factored import FactoredShielding
from mbds_formal.shields.files import ShieldFile, load, save
from mbds_formal.shields.interface import Capabilities, MaskingShielding, Shielding, supports
from mbds_formal.shields.mealy import MealyMachine, verify_machine
from mbds_formal.shields.obligations import compile_spec

__all__ = [
    "CentralizedShielding",
    "DynamicShielding",
    "FactoredShielding",
    "compile_spec",
    "Shielding",
    "MaskingShielding",
    "Capabilities",
    "supports",
    "ShieldFile",
    "load",
    "save",
    "check_shielding",
    "MealyMachine",
    "verify_machine",
]
