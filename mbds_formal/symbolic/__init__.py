"""symbolic stage: BDD backends, finite-domain variables, partitioned relations."""

from mbds_formal.symbolic.backend import (
    BackendName,
    BDDManager,
    BDDNode,
    and_exists,
    available_backends,
    new_manager,
)
from mbds_formal.symbolic.context import FDVar, StateBDD, SymbolicContext, Valuation, Value
from mbds_formal.symbolic.relation import PartitionedRelation, cluster

__all__ = [
    "BDDManager",
    "BDDNode",
    "BackendName",
    "new_manager",
    "available_backends",
    "and_exists",
    "SymbolicContext",
    "FDVar",
    "Value",
    "Valuation",
    "StateBDD",
    "PartitionedRelation",
    "cluster",
]
