"""Spot as an alternative translation backend (``translate(f, backend="spot")``).

Registered in :mod:`.translate` as the ``"spot"`` translator. The formula is
printed in Spot syntax (atoms as quoted APs, named by their labels), translated with
``spot.translate(f, "monitor", "det")`` and post-processed to a deterministic
monitor, written as HOA and read back with :func:`~.hoa.read_hoa`, then
minimised, so both backends return the same kind of :class:`SafetyAutomaton`
(the same minimal automaton, up to state numbering). When ``import spot`` fails, a
:class:`~mbds_formal.errors.BackendError` says so, and only when Spot is asked for:
importing this module never imports Spot.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import ModuleType

from mbds_formal.errors import BackendError
from mbds_formal.ltl.ast import Formula, atoms
from mbds_formal.ltl.classify import check_safety
from mbds_formal.ltl.printer import to_string
from mbds_formal.symbolic.backend import BDDManager, BDDNode, new_manager

from .dfa import SafetyAutomaton, atom_label, copy_guard
from .hoa import read_hoa
from .minimize import minimize

__all__ = ["import_spot", "translate_spot"]


def import_spot() -> ModuleType:
    """Spot's Python bindings (the ``spot`` module).

    Raises:
        BackendError: ``import spot`` fails; says how to get Spot, or to use the builtin
            translator.
    """
    try:
        import spot
    except ImportError as e:
        raise BackendError(
            f"Spot is not installed: `import spot` failed ({e}); the spot translation "
            "backend needs Spot's Python bindings",
            hint="install Spot with its Python bindings (https://spot.lre.epita.fr/install.html,"
            " e.g. apt-get install python3-spot, or conda install -c conda-forge spot), "
            "or use the builtin translator (backend='builtin', the default)",
        ) from e
    return spot


def _spot_text(f: Formula) -> str:
    """``f`` as Spot reads it: fully parenthesised, comparisons as quoted propositions."""
    return to_string(f, full_parens=True, quote_cmp=True)


def translate_spot(
    f: Formula,
    *,
    manager: BDDManager | None = None,
    care: BDDNode | None = None,
    atom_vars: Mapping[Formula, str] | None = None,
) -> SafetyAutomaton:
    """Translate with Spot; same contract as :func:`~.translate.translate`.

    Raises:
        BackendError: Spot's Python bindings are not installed.
        NotSafetyError: ``f`` is not syntactic safety (checked before Spot runs).
    """
    spot = import_spot()
    check_safety(f)
    aut_spot = spot.translate(_spot_text(f), "monitor", "det")
    aut_spot = spot.postprocess(aut_spot, "monitor", "det", "small")
    aut = read_hoa(aut_spot.to_str("hoa"), file="<spot>")
    # AP order as in the builtin backend: atoms of f in order of first occurrence
    own = atoms(f)
    by_label = {atom_label(x): x for x in own}
    index = {atom_label(x): i for i, x in enumerate(aut.atoms)}
    names = [f"p{i}" if atom_vars is None else atom_vars[x] for i, x in enumerate(own)]
    mgr = manager if manager is not None else (care.bdd if care is not None else new_manager())
    missing = [v for v in names if v not in mgr.vars]
    if missing:
        mgr.declare(*missing)
    rename = {aut.var_names[index[lab]]: names[i] for i, lab in enumerate(by_label) if lab in index}
    memo: dict[object, BDDNode] = {}
    care_node = mgr.true if care is None else care
    edges = []
    for es in aut.edges:
        row = []
        for g, d in es:
            h = copy_guard(g, mgr, rename, memo) & care_node
            if h != mgr.false:
                row.append((h, d))
        edges.append(row)
    out = SafetyAutomaton(
        mgr,
        own,
        names,
        num_states=aut.num_states,
        initial=aut.initial,
        sink=aut.sink,
        edges=edges,
        care=care_node,
        name=_spot_text(f),
        check=False,
    )
    return minimize(out)
