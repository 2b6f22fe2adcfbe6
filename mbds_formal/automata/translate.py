"""Translation of safety formulas to automata: one entry point over registered translators.

:func:`translate` is how every stage turns a formula into its minimal
:class:`~.dfa.SafetyAutomaton`. A *translator* is anything with the
:class:`Translator` call signature; two are registered:

- ``"builtin"`` (the default): formula progression with canonical BDD states,
  :func:`.progression.translate_builtin`;
- ``"spot"``: Spot's ``monitor``/``det`` translation, :func:`.spot_backend.translate_spot`
  (needs Spot's Python bindings; their absence is reported only when it is asked for).

Both check syntactic safety with :func:`mbds_formal.ltl.classify.check_safety` first
and return the same minimal automaton (up to state numbering), so callers never
depend on which one ran.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal, Protocol

from mbds_formal.errors import BackendError
from mbds_formal.ltl.ast import Formula
from mbds_formal.symbolic.backend import BDDManager, BDDNode

from .dfa import SafetyAutomaton
from .progression import translate_builtin
from .spot_backend import translate_spot

__all__ = ["translate", "Translator", "Backend", "TRANSLATORS", "translator"]

Backend = Literal["builtin", "spot"]
"""The names of the registered translators."""


class Translator(Protocol):
    """What a translation backend is: the contract of :func:`translate` without ``backend``.

    It returns the minimal complete deterministic safety automaton of ``f``, its guards
    in ``manager`` (or ``care``'s manager, or one of its own) over the variables
    ``atom_vars`` names (default ``p0, p1, ...`` in order of first occurrence), restricted
    to ``care``; it raises :class:`~mbds_formal.errors.NotSafetyError` for a formula that
    is not syntactic safety and :class:`~mbds_formal.errors.BackendError` when what it
    needs is missing.
    """

    def __call__(
        self,
        f: Formula,
        *,
        manager: BDDManager | None = None,
        care: BDDNode | None = None,
        atom_vars: Mapping[Formula, str] | None = None,
    ) -> SafetyAutomaton: ...


TRANSLATORS: Mapping[str, Translator] = {"builtin": translate_builtin, "spot": translate_spot}
"""The registered translators by name (:data:`Backend`)."""


def translator(backend: str) -> Translator:
    """The translator registered as ``backend``.

    Raises:
        BackendError: no translator has that name.
    """
    t = TRANSLATORS.get(backend)
    if t is None:
        raise BackendError(
            f"unknown translation backend {backend!r}",
            hint="choose one of " + ", ".join(sorted(TRANSLATORS)),
        )
    return t


def translate(
    f: Formula,
    *,
    backend: Backend = "builtin",
    manager: BDDManager | None = None,
    care: BDDNode | None = None,
    atom_vars: Mapping[Formula, str] | None = None,
) -> SafetyAutomaton:
    """The minimal complete deterministic safety automaton of a safety formula.

    Args:
        f: a syntactic safety formula.
        backend: ``"builtin"`` (default, formula progression) or ``"spot"``.
        manager: the BDD manager the guards should live in (default: a fresh one).
        care: a BDD over the atom variables: the consistent letters. Guards are
            restricted to it; other letters are don't-cares.
        atom_vars: BDD variable name of each atom (default ``p0, p1, ...`` in
            order of first occurrence). Pass one mapping for automata that
            share a manager and are to be combined.

    Returns:
        A minimal automaton whose rejected words are exactly the bad prefixes of ``f``.

    Raises:
        NotSafetyError: ``f`` is not syntactic safety (names the sub-formula).
        BackendError: the requested backend is unknown or unavailable (Spot not installed).
        AutomatonError: ``care`` depends on variables that are not atoms of ``f``.
    """
    return translator(backend)(f, manager=manager, care=care, atom_vars=atom_vars)
