"""A brute-force evaluator of LTL on lasso words ``u v^omega``, from the definition.

Positions ``0 .. len(u)+len(v)-1``; the successor of the last position is
``len(u)``. Until-like operators are least fixpoints, release-like ones
greatest fixpoints, computed by iteration over the finite set of positions.
Used as an oracle for transformations that must preserve semantics.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

from mbds_formal.ltl.ast import AP, BinOp, Bounded, Const, Formula, Not, UnOp

Letter = frozenset[str]


def lassos(props: list[str], max_u: int, max_v: int) -> Iterator[tuple[list[Letter], list[Letter]]]:
    letters = [
        frozenset(p for p, bit in zip(props, bits, strict=True) if bit)
        for bits in itertools.product([False, True], repeat=len(props))
    ]
    for lu in range(max_u + 1):
        for lv in range(1, max_v + 1):
            for word in itertools.product(letters, repeat=lu + lv):
                yield list(word[:lu]), list(word[lu:])


def holds(f: Formula, u: list[Letter], v: list[Letter]) -> bool:
    word = u + v
    n = len(word)

    def succ(i: int) -> int:
        return i + 1 if i + 1 < n else len(u)

    def ev(g: Formula) -> list[bool]:
        if isinstance(g, Const):
            return [g.value] * n
        if isinstance(g, AP):
            return [g.name in word[i] for i in range(n)]
        if isinstance(g, Not):
            return [not x for x in ev(g.arg)]
        if isinstance(g, UnOp):
            a = ev(g.arg)
            if g.op in ("X", "X[!]"):  # equal on infinite words
                return [a[succ(i)] for i in range(n)]
            if g.op == "F":
                return fix(lambda s: [a[i] or s[succ(i)] for i in range(n)], False)
            return fix(lambda s: [a[i] and s[succ(i)] for i in range(n)], True)
        if isinstance(g, Bounded):
            a = ev(g.arg)
            out = []
            for i in range(n):
                j = i
                for _ in range(g.lo):
                    j = succ(j)
                vals = []
                for _ in range(g.hi - g.lo + 1):
                    vals.append(a[j])
                    j = succ(j)
                if g.op == "X":
                    out.append(vals[0])
                elif g.op == "F":
                    out.append(any(vals))
                else:
                    out.append(all(vals))
            return out
        assert isinstance(g, BinOp), g
        a, b = ev(g.lhs), ev(g.rhs)
        op = g.op
        if op == "&":
            return [x and y for x, y in zip(a, b, strict=True)]
        if op == "|":
            return [x or y for x, y in zip(a, b, strict=True)]
        if op == "->":
            return [(not x) or y for x, y in zip(a, b, strict=True)]
        if op == "<->":
            return [x == y for x, y in zip(a, b, strict=True)]
        if op == "xor":
            return [x != y for x, y in zip(a, b, strict=True)]
        if op == "U":  # mu s. b | (a & X s)
            return fix(lambda s: [b[i] or (a[i] and s[succ(i)]) for i in range(n)], False)
        if op == "W":  # nu s. b | (a & X s)
            return fix(lambda s: [b[i] or (a[i] and s[succ(i)]) for i in range(n)], True)
        if op == "R":  # nu s. b & (a | X s)
            return fix(lambda s: [b[i] and (a[i] or s[succ(i)]) for i in range(n)], True)
        if op == "M":  # mu s. b & (a | X s)
            return fix(lambda s: [b[i] and (a[i] or s[succ(i)]) for i in range(n)], False)
        raise AssertionError(op)

    def fix(step, start: bool) -> list[bool]:
        s = [start] * n
        while True:
            t = step(s)
            if t == s:
                return s
            s = t

    return ev(f)[0]
