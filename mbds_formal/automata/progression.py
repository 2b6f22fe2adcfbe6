"""The builtin translator: LTL safety formulas to minimal deterministic safety automata.

Reached through :func:`mbds_formal.automata.translate.translate` (``backend="builtin"``,
the default).

The translation is *formula progression with canonical BDD states*:

1. **NNF.** The formula is put in negation normal form over literals,
   ``& | X G W R`` (``X[!]`` is read as ``X``, equal on infinite words; ``U F M``
   are refused: not syntactic safety). The NNF
   is :func:`mbds_formal.ltl.classify.nnf` and the refusal its
   :func:`~mbds_formal.ltl.classify.check_safety`; then bounded sugar
   expands (:func:`unfold_safety`): ``X[n] f = X..X f``, ``F[a..b] f = X^a (f | X(f | ... X f))``,
   ``G[a..b] f = X^a (f & X(f & ... X f))``.
2. **Obligation variables.** Every sub-formula that can be pending at the next
   position gets one BDD variable ``v_ψ``: the root, each argument of ``X``, and
   each ``G``/``W``/``R`` sub-formula. The atoms are BDD variables placed *above*
   all obligation variables.
3. **Progression.** ``prog(ψ)`` is a BDD over atoms (the current letter) and
   obligation variables (what must hold from the next position on):
   ``prog(p) = p``, ``prog(X ψ) = v_ψ``, ``prog(G ψ) = prog(ψ) ∧ v_Gψ``,
   ``prog(ψ W χ) = prog(χ) ∨ (prog(ψ) ∧ v_ψWχ)``,
   ``prog(ψ R χ) = prog(χ) ∧ (prog(ψ) ∨ v_ψRχ)``. A *state* is a BDD ``S`` over
   obligation variables (initially ``v_root``); ``T = S[v_ψ := prog(ψ)]``
   (one simultaneous substitution). The successors are the distinct nodes of
   ``T`` at the boundary between the atom block and the obligation block, and
   the guard of a successor is the disjunction of the atom paths reaching it,
   so the alphabet is never enumerated. The ``false`` node is the sink.
4. **Bounded chains.** The expansion of ``F[0..m] f`` makes obligations
   ``F[0..i] f`` with ``F[0..i] f ⇒ F[0..i+1] f`` (and dually for ``G``). The
   conjunction ``C`` of these valid implications is conjoined to every state,
   so ``v_i ∧ v_j`` and ``v_min(i,j)`` become one BDD: ``G(r -> F[0..k] a)``
   explores ``k + 2`` states, not ``2^k``. Since ``C`` holds on every word,
   ``S ∧ C`` is equivalent to ``S``; it is ``false`` only when ``S`` is.
5. **Pruning and minimisation.** States from which every infinite path
   reaches the sink are merged into it (:func:`~.minimize.prune`), so the
   rejected prefixes are exactly the bad prefixes; then partition refinement
   (:func:`~.minimize.minimize`).

The translation runs in a shared private BDD manager (atoms ``p0 ..`` in a
fixed top block, obligation variables below, no reordering); automata made
without ``manager=`` live in it, and with ``manager=`` the guards are copied
into the caller's manager over the atom variables only.
"""

from __future__ import annotations

from collections.abc import Mapping

from mbds_formal.errors import AutomatonError
from mbds_formal.ltl.ast import (
    AP,
    Atom,
    BinOp,
    Bounded,
    Cmp,
    Const,
    Formula,
    Not,
    UnOp,
    atoms,
    fold,
)
from mbds_formal.ltl.classify import check_safety, first_unsafe, nnf
from mbds_formal.ltl.printer import to_string
from mbds_formal.symbolic.backend import BDDManager, BDDNode, new_manager

from .dfa import SafetyAutomaton, copy_guard, split_node
from .minimize import minimize

__all__ = ["translate_builtin", "unfold_safety"]


# ---------------------------------------------------------- bounded sugar


def _fmt(f: Formula) -> str:
    """The formula in Spot syntax, fully parenthesised."""
    return to_string(f, full_parens=True)


class _Unfold:
    """Expands the bounded operators of an NNF formula into ``X``, ``&`` and ``|``, and
    records the valid implications between the obligations of each chain (step 4)."""

    def __init__(self) -> None:
        self.memo: dict[Formula, Formula] = {}
        self.implications: list[tuple[Formula, Formula]] = []
        """Pairs ``(stronger, weaker)`` of valid implications between chain obligations."""

    def __call__(self, g: Formula) -> Formula:
        return fold(g, self._children, self._combine, memo=self.memo)  # type: ignore[arg-type]

    @staticmethod
    def _children(g: Formula) -> list[Formula]:
        if isinstance(g, UnOp | Bounded):
            return [g.arg]
        if isinstance(g, BinOp):
            return [g.lhs, g.rhs]
        return []  # constants, atoms and negated atoms (the formula is in NNF)

    def _combine(self, g: Formula, args: list[Formula]) -> Formula:
        pos = g.pos
        if isinstance(g, UnOp):
            return g if args[0] is g.arg else UnOp(g.op, args[0], pos=pos)
        if isinstance(g, BinOp):
            if args[0] is g.lhs and args[1] is g.rhs:
                return g
            return BinOp(g.op, args[0], args[1], pos=pos)
        if not isinstance(g, Bounded):
            return g
        h = args[0]
        if g.op == "X":
            return _xs(h, g.lo)
        if g.hi < g.lo:  # an empty window
            return Const(g.op == "G", pos=pos)
        chain = h
        for _ in range(g.hi - g.lo):
            nxt = BinOp("|" if g.op == "F" else "&", h, UnOp("X", chain), pos=pos)
            self.implications.append((chain, nxt) if g.op == "F" else (nxt, chain))
            chain = nxt
        return _xs(chain, g.lo)


def _xs(g: Formula, n: int) -> Formula:
    for _ in range(n):
        g = UnOp("X", g)
    return g


def unfold_safety(f: Formula) -> tuple[Formula, list[tuple[Formula, Formula]]]:
    """Step 1: the NNF of a safety formula (:func:`~mbds_formal.ltl.classify.nnf`, the one
    NNF) with its bounded operators expanded, over literals, ``& | X G W R``; and the
    valid implications ``(stronger, weaker)`` between the obligations of each bounded chain.

    Raises:
        NotSafetyError: ``f`` is not syntactic safety (names the sub-formula, with a hint).
    """
    g = nnf(f)
    if first_unsafe(g) is not None:
        check_safety(f)  # the same search on the same NNF: raises, naming the sub-formula
    unfold = _Unfold()
    return unfold(g), unfold.implications


# ------------------------------------------------------------ progression


class _Progression:
    """Obligation variables and their progressions ``prog(ψ)`` in one manager."""

    def __init__(self, mgr: BDDManager, atom_var: Mapping[Atom, str]) -> None:
        self.mgr = mgr
        self.atom_var = atom_var
        self.ob_var: dict[Formula, str] = {}
        self.defs: dict[str, BDDNode] = {}
        self.pending: list[Formula] = []
        self.memo: dict[Formula, BDDNode] = {}

    def ob(self, g: Formula) -> BDDNode:
        """The variable ``v_g`` (constants stay constants)."""
        if isinstance(g, Const):
            return self.mgr.true if g.value else self.mgr.false
        v = self.ob_var.get(g)
        if v is None:
            v = f"_ob{len(self.ob_var)}"
            if v not in self.mgr.vars:
                self.mgr.declare(v)
            self.ob_var[g] = v
            self.pending.append(g)
        return self.mgr.var(v)

    def close(self) -> None:
        """Compute ``prog`` of every obligation, creating new ones as they appear."""
        while self.pending:
            g = self.pending.pop()
            self.defs[self.ob_var[g]] = self.prog(g)

    def prog(self, g: Formula) -> BDDNode:
        return fold(g, self._prog_children, self._prog_combine, memo=self.memo)  # type: ignore[arg-type]

    @staticmethod
    def _prog_children(g: Formula) -> list[Formula]:
        # in the order the definitions below evaluate them (it numbers the obligations)
        if isinstance(g, UnOp) and g.op == "G":
            return [g.arg]
        if isinstance(g, BinOp):
            return [g.lhs, g.rhs] if g.op in ("&", "|") else [g.rhs, g.lhs]
        return []

    def _prog_combine(self, g: Formula, args: list[BDDNode]) -> BDDNode:
        mgr = self.mgr
        if isinstance(g, Const):
            return mgr.true if g.value else mgr.false
        if isinstance(g, AP | Cmp):
            return mgr.var(self.atom_var[g])
        if isinstance(g, Not):
            assert isinstance(g.arg, AP | Cmp), g
            return ~mgr.var(self.atom_var[g.arg])
        if isinstance(g, UnOp):
            if g.op in ("X", "X[!]"):  # the same on infinite words
                return self.ob(g.arg)
            assert g.op == "G", g
            return args[0] & self.ob(g)
        assert isinstance(g, BinOp), g
        if g.op == "&":
            return args[0] & args[1]
        if g.op == "|":
            return args[0] | args[1]
        rhs, lhs = args
        if g.op == "W":
            return rhs | (lhs & self.ob(g))
        assert g.op == "R", g
        return rhs & (lhs | self.ob(g))


def _boundary(mgr: BDDManager, t: BDDNode, num_atoms: int) -> dict[BDDNode, BDDNode]:
    """Split ``t`` at the atom/obligation boundary: successor node -> guard."""
    var_cache: dict[str, BDDNode] = {}

    def below(u: BDDNode) -> bool:
        return u.var is None or mgr.level_of_var(u.var) >= num_atoms

    def children(u: BDDNode) -> list[BDDNode]:
        if below(u):
            return []
        _, lo, hi = split_node(u)
        return [lo, hi]

    def combine(u: BDDNode, args: list[dict[BDDNode, BDDNode]]) -> dict[BDDNode, BDDNode]:
        if below(u):
            return {u: mgr.true}
        var = u.var
        x = var_cache.get(var)
        if x is None:
            x = var_cache[var] = mgr.var(var)
        out: dict[BDDNode, BDDNode] = {}
        for node, g in args[0].items():
            out[node] = ~x & g
        for node, g in args[1].items():
            out[node] = (out[node] | (x & g)) if node in out else (x & g)
        return out

    memo: dict = {}
    out = fold(t, children, combine, memo=memo, key=int)
    memo.clear()
    return out


_WORK: list[tuple[BDDManager, int]] = []


def _work_manager(num_atoms: int) -> tuple[BDDManager, int]:
    """The shared translation manager and the size of its atom block.

    Creating a CUDD manager costs milliseconds, more than translating a small
    formula, so one manager is kept: atom variables ``p0 .. p{block-1}`` on
    top, obligation variables ``_ob0, _ob1, ...`` (reused between translations)
    below. A formula with more atoms than the block gets a new, larger manager.
    """
    if _WORK and _WORK[0][1] >= num_atoms:
        return _WORK[0]
    block = max(64, 2 * num_atoms)
    mgr = new_manager()
    mgr.declare(*(f"p{i}" for i in range(block)))
    _WORK[:] = [(mgr, block)]
    return _WORK[0]


def translate_builtin(
    f: Formula,
    *,
    manager: BDDManager | None = None,
    care: BDDNode | None = None,
    atom_vars: Mapping[Formula, str] | None = None,
) -> SafetyAutomaton:
    """The builtin translator (formula progression, the module docstring); the contract is
    :func:`~mbds_formal.automata.translate.translate`'s."""
    g, implications = unfold_safety(f)
    atom_list = atoms(f)
    if atom_vars is None:
        names = [f"p{i}" for i in range(len(atom_list))]
    else:
        names = [atom_vars[a] for a in atom_list]
    if manager is None and care is not None:
        manager = care.bdd
    mgr, block = _work_manager(len(atom_list))
    priv = [f"p{i}" for i in range(len(atom_list))]
    atom_var = dict(zip(atom_list, priv, strict=True))
    care_priv = mgr.true
    if care is not None:
        to_priv = dict(zip(names, priv, strict=True))
        extra = manager.support(care) - set(names)  # type: ignore[union-attr]
        if extra:
            raise AutomatonError(
                "the care set depends on variables that are not atoms of the formula: "
                f"{sorted(extra)}",
                hint="build the care set over the atom variables only (atom_vars)",
            )
        care_priv = copy_guard(care, mgr, to_priv)
    pg = _Progression(mgr, atom_var)
    init = pg.ob(g)
    pg.close()
    chain = mgr.true
    for strong, weak in implications:
        vs, vw = pg.ob_var.get(strong), pg.ob_var.get(weak)
        if vs is not None and vw is not None:
            chain = chain & (~mgr.var(vs) | mgr.var(vw))
    init = init & chain
    ids: dict[BDDNode, int] = {init: 0}
    order = [init]
    edges: list[list[tuple[BDDNode, int]]] = []
    k = block
    i = 0
    while i < len(order):
        s = order[i]
        i += 1
        t = mgr.let(pg.defs, s) if s.var is not None and pg.defs else s
        t = t & care_priv
        merged: dict[int, BDDNode] = {}
        for node, guard in _boundary(mgr, t, k).items():
            if care is not None:
                # letters outside the care set reach ``false`` in ``t``: drop them
                guard = guard & care_priv
                if guard == mgr.false:
                    continue
            nxt = node & chain
            d = ids.get(nxt)
            if d is None:
                d = ids[nxt] = len(order)
                order.append(nxt)
            merged[d] = (merged[d] | guard) if d in merged else guard
        edges.append(sorted(((gd, d) for d, gd in merged.items()), key=lambda e: e[1]))
    sink = ids.get(mgr.false)
    raw = SafetyAutomaton(
        mgr,
        atom_list,
        priv,
        num_states=len(order),
        initial=0,
        sink=sink,
        edges=edges,
        care=care_priv,
        name=_fmt(f),
        check=False,
    )
    aut = minimize(raw)
    if manager is None:
        return aut
    # copy the guards into the caller's manager, over the caller's variable names
    missing = [v for v in names if v not in manager.vars]
    if missing:
        manager.declare(*missing)
    rename = dict(zip(priv, names, strict=True))
    memo: dict[object, BDDNode] = {}
    return SafetyAutomaton(
        manager,
        aut.atoms,
        names,
        num_states=aut.num_states,
        initial=aut.initial,
        sink=aut.sink,
        edges=[[(copy_guard(gd, manager, rename, memo), d) for gd, d in es] for es in aut.edges],
        care=manager.true if care is None else care,
        name=aut.name,
        check=False,
    )
