"""MONA through ltlf2dfa, as an independent oracle (used by test_mona.py and the benchmark).

:func:`to_ltlf` maps a safety formula in NNF to an ltlf2dfa LTLf formula with
*weak* operators only: ``X -> WX``, ``G``, ``R``, ``ψ W χ -> χ R (χ | ψ)``,
bounded operators expanded with ``WX``. :func:`mona_dfa` runs ``mona`` on the
program ltlf2dfa generates, in a private temporary directory (ltlf2dfa's own
``to_dfa`` writes one fixed file inside its package, which races between
concurrent runs), and parses MONA's DFA.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass

from mbds_formal.ltl.ast import AP, BinOp, Bounded, Const, Formula, Not, UnOp


def mona_available() -> bool:
    return shutil.which("mona") is not None


def to_ltlf(f: Formula):  # type: ignore[no-untyped-def]
    """The weak LTLf reading of an NNF safety formula (ltlf2dfa objects)."""
    from ltlf2dfa.ltlf import (
        LTLfAlways,
        LTLfAnd,
        LTLfAtomic,
        LTLfFalse,
        LTLfNot,
        LTLfOr,
        LTLfRelease,
        LTLfTrue,
        LTLfWeakNext,
    )

    def wx(g, n: int):  # type: ignore[no-untyped-def]
        for _ in range(n):
            g = LTLfWeakNext(g)
        return g

    def conv(g: Formula):  # type: ignore[no-untyped-def]
        if isinstance(g, Const):
            return LTLfTrue() if g.value else LTLfFalse()
        if isinstance(g, AP):
            return LTLfAtomic(g.name)
        if isinstance(g, Not):
            assert isinstance(g.arg, AP), g
            return LTLfNot(LTLfAtomic(g.arg.name))
        if isinstance(g, UnOp):
            assert g.op in ("X", "X[!]", "G"), g
            if g.op == "G":
                return LTLfAlways(conv(g.arg))
            return LTLfWeakNext(conv(g.arg))  # X[!] is X on infinite words
        if isinstance(g, Bounded):
            a = conv(g.arg)
            if g.op == "X":
                return wx(a, g.lo)
            chain = a
            for _ in range(g.hi - g.lo):
                chain = (LTLfOr if g.op == "F" else LTLfAnd)([a, LTLfWeakNext(chain)])
            return wx(chain, g.lo)
        assert isinstance(g, BinOp), g
        lhs, rhs = conv(g.lhs), conv(g.rhs)
        if g.op == "&":
            return LTLfAnd([lhs, rhs])
        if g.op == "|":
            return LTLfOr([lhs, rhs])
        if g.op == "R":
            return LTLfRelease([lhs, rhs])
        assert g.op == "W", g
        return LTLfRelease([rhs, LTLfOr([rhs, lhs])])

    return conv(f)


@dataclass
class MonaDFA:
    """MONA's minimal DFA: ``delta[q][letter]`` with letter bit ``j`` = value of ``props[j]``."""

    num_states: int
    initial: int
    accepting: set[int]
    delta: list[list[int]]


_STATE = re.compile(r"State (\d+): ([01X]*) -> state (\d+)")


def parse_mona(out: str, props: list[str]) -> MonaDFA:
    """Parse ``mona -q -u -w`` output; ``props``: the lower-case AP names in letter-bit order."""
    m = re.search(r"DFA for formula with free variables:[ \t]*(.*)\n", out)
    free = m.group(1).split() if m else []
    col = {name: i for i, name in enumerate(free)}
    n = int(re.search(r"Automaton has (\d+) state", out).group(1))  # type: ignore[union-attr]
    init = int(re.search(r"Initial state: (\d+)", out).group(1))  # type: ignore[union-attr]
    acc_line = re.search(r"Accepting states:(.*)\n", out)
    accepting = {int(x) for x in acc_line.group(1).split()} if acc_line else set()
    k = len(props)
    delta = [[-1] * (2**k) for _ in range(n)]
    for src, guard, dst in _STATE.findall(out):
        for letter in range(2**k):
            ok = True
            for j, p in enumerate(props):
                c = col.get(p.upper())
                if c is None:
                    continue
                bit = "1" if (letter >> j) & 1 else "0"
                if guard[c] != "X" and guard[c] != bit:
                    ok = False
                    break
            if ok:
                delta[int(src)][letter] = int(dst)
    assert all(d >= 0 for row in delta for d in row), out
    return MonaDFA(n, init, accepting, delta)


def mona_dfa(f: Formula, props: list[str]) -> MonaDFA:
    """MONA's minimal DFA of the weak LTLf reading of ``f``."""
    from ltlf2dfa.base import MonaProgram

    program = MonaProgram(to_ltlf(f)).mona_program()
    with tempfile.TemporaryDirectory(prefix="mbds-mona-") as tmp:
        path = os.path.join(tmp, "f.mona")
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(program)
        out = subprocess.run(
            ["mona", "-q", "-u", "-w", path],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        ).stdout
    return parse_mona(out, props)
