"""Independent oracles for the automata tests (nothing here imports translate.py).

- :func:`lasso_sat`: the LTL semantics on ultimately periodic words ``u·v^ω``,
  written from the definition (fixpoint characterisation of every operator on
  the finite lasso graph), vectorised with numpy over *all* lassos of one shape.
- :func:`lasso_rejects`: whether an automaton's run on ``u·v^ω`` ever reaches
  the sink, from an explicit transition table.
- :func:`dead_states`: the states with no infinite sink-free path.
- :func:`explicit_minimal_size`: Moore minimisation of an explicit DFA.
"""

from __future__ import annotations

import numpy as np

from mbds_formal.ltl.ast import AP, BinOp, Bounded, Cmp, Const, Formula, Not, UnOp


def all_lassos(k: int, n: int) -> np.ndarray:
    """Letters of every word of length ``n`` over ``k`` atoms: ``(2**(k*n), n)`` letter ids."""
    w = np.arange(2 ** (k * n), dtype=np.int64)
    return np.stack([(w >> (k * i)) & ((1 << k) - 1) for i in range(n)], axis=1)


def lasso_sat(f: Formula, props: list[Formula], letters: np.ndarray, loop: int) -> np.ndarray:
    """Per row of ``letters`` (``u·v``, ``v`` from index ``loop``): does ``u·v^ω ⊨ f``?"""
    n = letters.shape[1]
    nxt = np.array([*range(1, n), loop])
    index = {p: j for j, p in enumerate(props)}

    def shift(z: np.ndarray, m: int) -> np.ndarray:
        for _ in range(m):
            z = z[:, nxt]
        return z

    def ev(g: Formula) -> np.ndarray:
        if isinstance(g, Const):
            return np.full(letters.shape, g.value)
        if isinstance(g, AP | Cmp):
            return ((letters >> index[g]) & 1).astype(bool)
        if isinstance(g, Not):
            return ~ev(g.arg)
        if isinstance(g, UnOp):
            a = ev(g.arg)
            if g.op in ("X", "X[!]"):
                return shift(a, 1)
            z = np.full(letters.shape, g.op == "G")
            for _ in range(n + 1):
                z = (a & z[:, nxt]) if g.op == "G" else (a | z[:, nxt])
            return z
        if isinstance(g, Bounded):
            a = ev(g.arg)
            if g.op == "X":
                return shift(a, g.lo)
            z = np.full(letters.shape, g.op == "G")
            for m in range(g.lo, g.hi + 1):
                s = shift(a, m)
                z = (z & s) if g.op == "G" else (z | s)
            return z
        assert isinstance(g, BinOp), g
        a, b = ev(g.lhs), ev(g.rhs)
        op = g.op
        if op == "&":
            return a & b
        if op == "|":
            return a | b
        if op == "->":
            return ~a | b
        if op == "<->":
            return a == b
        if op == "xor":
            return a != b
        # a U b = μz. b ∨ (a ∧ X z);  a W b = νz. b ∨ (a ∧ X z)
        # a R b = νz. b ∧ (a ∨ X z);  a M b = μz. b ∧ (a ∨ X z)
        z = np.full(letters.shape, op in ("W", "R"))
        for _ in range(n + 1):
            z = (b | (a & z[:, nxt])) if op in ("U", "W") else (b & (a | z[:, nxt]))
        return z

    return ev(f)[:, 0]


def transition_table(aut, props: list[Formula]) -> np.ndarray:  # type: ignore[no-untyped-def]
    """``delta[state, letter]`` with letter bit ``j`` the value of ``props[j]``."""
    k = len(props)
    delta = np.zeros((aut.num_states, 2**k), dtype=np.int64)
    for s in range(aut.num_states):
        for letter in range(2**k):
            val = {p: bool((letter >> j) & 1) for j, p in enumerate(props)}
            delta[s, letter] = aut.successor(s, val)
    return delta


def lasso_rejects(aut, delta: np.ndarray, letters: np.ndarray, loop: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Does the run on ``u·v^ω`` reach the sink? (the sink is absorbing)"""
    states = np.full(letters.shape[0], aut.initial, dtype=np.int64)
    n = letters.shape[1]
    for i in range(n):
        states = delta[states, letters[:, i]]
    # loop-start states repeat within num_states rounds
    for _ in range(aut.num_states):
        for i in range(loop, n):
            states = delta[states, letters[:, i]]
    if aut.sink is None:
        return np.zeros(letters.shape[0], dtype=bool)
    return states == aut.sink


def dead_states(delta: np.ndarray, sink: int | None) -> set[int]:
    """Non-sink states from which every infinite path reaches the sink."""
    n = delta.shape[0]
    alive = {s for s in range(n) if s != sink}
    changed = True
    while changed:
        changed = False
        for s in list(alive):
            if not any(int(d) in alive for d in delta[s]):
                alive.discard(s)
                changed = True
    return {s for s in range(n) if s != sink and s not in alive}


def explicit_minimal_size(delta: np.ndarray, accepting: list[bool], initial: int) -> int:
    """Number of states of the minimal complete DFA (reachable part, Moore refinement)."""
    reach = {initial}
    stack = [initial]
    while stack:
        s = stack.pop()
        for d in delta[s]:
            if int(d) not in reach:
                reach.add(int(d))
                stack.append(int(d))
    states = sorted(reach)
    block = {s: int(accepting[s]) for s in states}
    count = len(set(block.values()))
    while True:
        sig = {s: (block[s], tuple(block[int(d)] for d in delta[s])) for s in states}
        ids: dict[tuple, int] = {}
        block = {s: ids.setdefault(sig[s], len(ids)) for s in states}
        if len(ids) == count:
            return count
        count = len(ids)
