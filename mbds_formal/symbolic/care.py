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
    # Atoms over disjoint variables are independent: the care set is the conjunction of
    # the care sets of the connected components (one per agent for `pos[i] != c` atoms),
    # which keeps each quantification small.
    result = bdd.true
    for component in _components(constrained):
        cvars = sorted(set().union(*(_vars_of(a) for a, _ in component)))
        rel = ctx.invariant(cvars)
        for a, n in component:
            rel &= bdd.apply("<->", bdd.var(n), ctx.compile(a))
        result &= ctx.exist(cvars, rel)
    return result


def _components(constrained: Sequence[tuple[Atom, str]]) -> list[list[tuple[Atom, str]]]:
    """Group atoms into classes that share variables (transitively), in first-seen order."""
    parent: dict[str, str] = {}

    def find(x: str) -> str:
        while parent.setdefault(x, x) != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, _ in constrained:
        vs = sorted(_vars_of(a))
        for v in vs[1:]:
            parent[find(v)] = find(vs[0])
    groups: dict[str, list[tuple[Atom, str]]] = {}
    for a, n in constrained:
        groups.setdefault(find(min(_vars_of(a))), []).append((a, n))
    return list(groups.values())
