"""Which letters over a formula's atoms can occur: the *care set* of a spec.

Atoms over finite-domain variables are not independent: ``x = 1`` and
``x = 2`` never hold together, and ``pos0 != pos1`` with ``pos1 != pos2``
constrains ``pos0 != pos2`` only through the domains. The care set is

    C(p_0 .. p_n) = ∃ bits. Inv(bits) ∧ ∧_i (p_i ↔ [[atom_i]](bits))

computed by bit-blasting the variables (domain invariants included) and
quantifying the bits away. A safety automaton translated with this care set
treats letters outside it as don't-cares, so inconsistent letters neither add
states nor edges.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from mbds_formal.ltl.ast import AP, Atom, Cmp, Domain, Var
from mbds_formal.symbolic.backend import BDDNode
from mbds_formal.symbolic.context import SymbolicContext

__all__ = ["care_set"]


def _vars_of(atom: Atom) -> set[str]:
    if isinstance(atom, AP):
        return {atom.name}
    out: set[str] = set()
    stack: list[object] = [atom.lhs, atom.rhs]
    while stack:
        t = stack.pop()
        if isinstance(t, Var):
            out.add(t.name)
        elif hasattr(t, "lhs"):
            stack += [t.lhs, t.rhs]  # type: ignore[attr-defined]
    return out


def care_set(
    atoms: Sequence[Atom],
    domains: Mapping[str, Domain],
    *,
    atom_vars: Sequence[str] | None = None,
    context: SymbolicContext | None = None,
) -> BDDNode | None:
    """The consistent valuations of ``atoms`` as a BDD over ``atom_vars``.

    Args:
        atoms: the atoms of a formula (``AP`` naming boolean variables, ``Cmp``).
        domains: the declared variables of the spec and their domains.
        atom_vars: BDD variable names of the atoms (default ``p0, p1, ...``).
        context: where to build it (default: a fresh context).

    Returns:
        The care set, or ``None`` when every letter is consistent (no atom
        mentions a declared non-boolean variable, so nothing constrains them).
    """
    names = list(atom_vars) if atom_vars is not None else [f"p{i}" for i in range(len(atoms))]
    constrained = [
        (a, n)
        for a, n in zip(atoms, names, strict=True)
        if isinstance(a, Cmp) and _vars_of(a) <= set(domains)
    ]
    if not constrained:
        return None
    ctx = context if context is not None else SymbolicContext()
    bdd = ctx.bdd
    missing = [n for n in names if n not in bdd.vars]
    if missing:
        bdd.declare(*missing)
    used = sorted(set().union(*(_vars_of(a) for a, _ in constrained)))
    for v in used:
        if v not in ctx.vars:
            ctx.declare(v, domains[v])
    rel = ctx.invariant(used)
    for a, n in constrained:
        rel &= bdd.apply("<->", bdd.var(n), ctx.compile(a))
    return ctx.exist(used, rel)

