"""automata stage: deterministic safety automata (monitors) with BDD guards.

:func:`translate` turns a safety formula into the minimal complete
deterministic :class:`SafetyAutomaton`; :mod:`.minimize` prunes, minimises and
compares automata.
"""

from .dfa import Edge, Guard, Letter, SafetyAutomaton, StateId, Valuation, atom_label
from .dot import to_dot
from .hoa import read_hoa, to_hoa
from .jsonio import from_json, to_json
from .minimize import bad_states, counterexample, equivalent, is_minimal, minimize, prune
from .translate import translate

__all__ = [
    "SafetyAutomaton",
    "StateId",
    "Guard",
    "Edge",
    "Valuation",
    "Letter",
    "atom_label",
    "translate",
    "minimize",
    "prune",
    "is_minimal",
    "equivalent",
    "counterexample",
    "bad_states",
    "to_hoa",
    "read_hoa",
    "to_dot",
    "to_json",
    "from_json",
]
