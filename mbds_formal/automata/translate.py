"""LTL safety formulas to minimal deterministic safety automata (builtin backend).

The translation is *formula progression with canonical BDD states*:

1. **NNF.** The formula is put in negation normal form over literals,
   ``& | X G W R`` (``U F M X[!]`` are refused: not syntactic safety; the check
   of :mod:`mbds_formal.ltl.classify` is used when it exists). Bounded sugar
   expands: ``X[n] f = X..X f``, ``F[a..b] f = X^a (f | X(f | ... X f))``,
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
from typing import Literal

from mbds_formal.errors import BackendError, NotSafetyError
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
from mbds_formal.ltl.classify import check_safety, nnf_children
from mbds_formal.ltl.printer import to_string
from mbds_formal.symbolic.backend import BDDManager, BDDNode, new_manager

from .minimize import minimize
from .safety import SafetyAutomaton, _split, copy_guard

__all__ = ["translate", "Backend"]

Backend = Literal["builtin", "spot"]


# ------------------------------------------------------------------ printing


def _fmt(f: Formula) -> str:
    """The formula in Spot syntax, fully parenthesised."""
    return to_string(f, full_parens=True)


# ------------------------------------------------------------------ NNF


class _NNF:
    """Negation normal form with bounded operators expanded; records chain implications."""

    def __init__(self) -> None:
        self.memo: dict[tuple[Formula, bool], Formula] = {}
        self.implications: list[tuple[Formula, Formula]] = []
        """Pairs ``(stronger, weaker)`` of valid implications between chain obligations."""

    def __call__(self, f: Formula, neg: bool = False) -> Formula:
        return fold((f, neg), self._children, self._combine, memo=self.memo)  # type: ignore[arg-type]

    _children = staticmethod(nnf_children)

    def _combine(self, item: tuple[Formula, bool], args: list[Formula]) -> Formula:
        f, neg = item
        pos = f.pos
        if isinstance(f, Const):
            return Const(f.value != neg, pos=pos)
        if isinstance(f, AP | Cmp):
            return Not(f, pos=pos) if neg else f
        if isinstance(f, Not):
            return args[0]
        if isinstance(f, UnOp):
            if f.op == "X":
                return UnOp("X", args[0], pos=pos)
            if f.op == "X[!]":
                return UnOp("X" if neg else "X[!]", args[0], pos=pos)
            op = {"F": "G", "G": "F"}[f.op] if neg else f.op
            return UnOp(op, args[0], pos=pos)  # type: ignore[arg-type]
        if isinstance(f, Bounded):
            g = args[0]
            op = f.op if not neg or f.op == "X" else {"F": "G", "G": "F"}[f.op]
            if op == "X":
                return self._xs(g, f.lo)
            if f.hi < f.lo:  # an empty window
                return Const(op == "G", pos=pos)
            chain = g
            for _ in range(f.hi - f.lo):
                nxt = BinOp("|" if op == "F" else "&", g, UnOp("X", chain), pos=pos)
                self.implications.append((chain, nxt) if op == "F" else (nxt, chain))
                chain = nxt
            return self._xs(chain, f.lo)
        assert isinstance(f, BinOp), f
        op = f.op
        if op in ("&", "|"):
            dual_op: Literal["&", "|"] = "|" if op == "&" else "&"
            return BinOp(dual_op if neg else op, args[0], args[1], pos=pos)
        if op == "->":
            return BinOp("&" if neg else "|", args[0], args[1], pos=pos)
        if op in ("<->", "xor"):
            return BinOp(
                "|",
                BinOp("&", args[0], args[1], pos=pos),
                BinOp("&", args[2], args[3], pos=pos),
                pos=pos,
            )
        dual = {"U": "R", "R": "U", "W": "M", "M": "W"}
        return BinOp(dual[op] if neg else op, args[0], args[1], pos=pos)  # type: ignore[arg-type]

    @staticmethod
    def _xs(g: Formula, n: int) -> Formula:
        for _ in range(n):
            g = UnOp("X", g)
        return g


def _first_unsafe(g: Formula, allow_strong_next: bool) -> Formula | None:
    """The first sub-formula of an NNF formula outside the safety fragment."""
    stack = [g]
    seen: set[int] = set()  # the NNF is a DAG: `<->` shares its sides
    while stack:
        h = stack.pop()
        if id(h) in seen:
            continue
        seen.add(id(h))
        if isinstance(h, UnOp):
            if h.op == "F" or (h.op == "X[!]" and not allow_strong_next):
                return h
            stack.append(h.arg)
        elif isinstance(h, BinOp):
            if h.op in ("U", "M"):
                return h
            stack.extend((h.rhs, h.lhs))
    return None


def _check_safety(f: Formula, nnf_f: Formula) -> None:
    """Raise :class:`NotSafetyError` unless ``f`` is syntactic safety.

    :func:`mbds_formal.ltl.classify.check_safety` names the offending
    sub-formula with a hint; the second check guards this module's own NNF.
    """
    check_safety(f)
    bad = _first_unsafe(nnf_f, allow_strong_next=True)
    if bad is not None:  # pragma: no cover - the two NNFs agree on the fragment
        raise NotSafetyError(
            f"not a safety formula: {_fmt(bad)} is not in the safety fragment",
            subformula=_fmt(bad),
        )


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
            if g.op in ("X", "X[!]"):  # X[!] only when the classifier accepted it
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
        _, lo, hi = _split(u)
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


def _translate_builtin(
    f: Formula,
    *,
    manager: BDDManager | None,
    care: BDDNode | None,
    atom_vars: Mapping[Formula, str] | None,
) -> SafetyAutomaton:
    nnf = _NNF()
    g = nnf(f)
    _check_safety(f, g)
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
            raise ValueError(
                "the care set depends on variables that are not atoms of the formula: "
                f"{sorted(extra)}"
            )
        care_priv = copy_guard(care, mgr, to_priv)
    pg = _Progression(mgr, atom_var)
    init = pg.ob(g)
    pg.close()
    chain = mgr.true
    for strong, weak in nnf.implications:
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
        BackendError: the requested backend is unavailable.
    """
    if backend == "spot":
        from .spot_backend import translate_spot

        return translate_spot(f, manager=manager, care=care, atom_vars=atom_vars)
    if backend != "builtin":
        raise BackendError(f"unknown translation backend {backend!r}; choose builtin or spot")
    return _translate_builtin(f, manager=manager, care=care, atom_vars=atom_vars)
