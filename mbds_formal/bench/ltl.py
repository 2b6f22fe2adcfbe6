"""The LTL benchmark: our translation against ltlf2dfa + MONA, formula by formula.

For each formula: our minimal automaton's states and edges and the median
compile time of a few runs of :func:`~mbds_formal.automata.translate`; and
ltlf2dfa + MONA on the weak LTLf reading of the formula (``X`` as ``WX``, see
``tests/automata/test_mona.py`` for the exact correspondence), timed as a user
sees it: parse the LTLf text, run MONA, build the DOT (ltlf2dfa's ``to_dfa``).
MONA's state count is reported without its dummy initial state (its reject
sink included), which is comparable to ours (sink included).

Note: ltlf2dfa writes ``automa.mona`` inside its own package directory, so
two benchmark runs must not share one installation at the same time.
"""

from __future__ import annotations

import re
import shutil
import statistics
import time
from collections.abc import Sequence
from typing import Any

from mbds_formal.automata import translate
from mbds_formal.automata.progression import unfold_safety
from mbds_formal.errors import BackendError
from mbds_formal.ltl.ast import (
    AP,
    BinOp,
    Bounded,
    Cmp,
    Const,
    Formula,
    Not,
    UnOp,
    Var,
    atoms,
    conjoin,
)

__all__ = ["run_ltl_bench", "generated_family", "format_markdown", "to_ltlf_text"]


def to_ltlf_text(f: Formula) -> str:
    """ltlf2dfa syntax for the weak LTLf reading of a safety formula.

    Atoms are renamed ``p0, p1, ...`` (ltlf2dfa accepts only lower-case
    identifiers); ``X`` becomes weak next ``WX``, ``ψ W χ`` becomes ``χ R (χ | ψ)``.
    """
    g, _ = unfold_safety(f)
    names = {a: f"p{i}" for i, a in enumerate(atoms(f))}

    def pr(h: Formula) -> str:
        if isinstance(h, Const):
            return "true" if h.value else "false"
        if isinstance(h, AP | Cmp):
            return names[h]
        if isinstance(h, Not):
            return f"!{pr(h.arg)}"
        if isinstance(h, UnOp):
            if h.op == "X":
                return f"WX({pr(h.arg)})"
            assert h.op == "G", h
            return f"G({pr(h.arg)})"
        assert isinstance(h, BinOp), h
        lhs, rhs = pr(h.lhs), pr(h.rhs)
        if h.op == "W":
            return f"({rhs} R ({rhs} | {lhs}))"
        assert h.op in ("&", "|", "R"), h
        return f"({lhs} {h.op} {rhs})"

    return pr(g)


def _mona_run(parser: Any, text: str) -> tuple[int, float]:
    """(MONA states without the dummy initial state, seconds of the whole ltlf2dfa call)."""
    from ltlf2dfa.ltlf2dfa import output2dot, to_dfa

    t0 = time.perf_counter()
    formula = parser(text)
    out = to_dfa(formula, mona_dfa_out=True)
    output2dot(out)  # what to_dfa() does for a user asking for the DOT
    dt = time.perf_counter() - t0
    m = re.search(r"Automaton has (\d+) state", out or "")
    if m is None:
        raise RuntimeError(f"MONA gave no automaton for {text!r}")
    n = int(m.group(1))
    return (n - 1 if n > 1 else 1), dt


def mona_missing() -> str | None:
    """What is missing for the ltlf2dfa + MONA column (``None``: both are there)."""
    if shutil.which("mona") is None:
        return "the mona binary is not on PATH (Debian: apt-get install mona)"
    try:
        import ltlf2dfa  # noqa: F401
    except ImportError as e:
        return f"ltlf2dfa does not import ({e}; pip install ltlf2dfa)"
    return None


def run_ltl_bench(
    formulas: Sequence[tuple[str, Formula]],
    *,
    mona: bool = True,
    repeats: int = 5,
    mona_repeats: int = 3,
    slow: float = 2.0,
) -> list[dict[str, Any]]:
    """Measure every formula.

    Args:
        formulas: ``(name, formula)`` pairs (safety formulas).
        mona: also run ltlf2dfa + MONA (``False``: the MONA columns are ``None``).
        repeats: runs of our translation (the median is reported).
        mona_repeats: runs of ltlf2dfa + MONA (one run only when it takes more than ``slow`` s).

    Raises:
        BackendError: ``mona`` and ltlf2dfa or the mona binary is missing (named).

    Returns:
        One dict per formula: ``name, atoms, states, edges, ms, mona_states,
        mona_ms, speedup, same_size``.
    """
    if mona:
        why = mona_missing()
        if why is not None:
            raise BackendError(
                f"the ltlf2dfa + MONA column cannot run: {why}; install it, or leave the "
                "column out (mona=False, mbds bench ltl --no-mona)"
            )
    use_mona = mona
    parser = None
    if use_mona:
        from ltlf2dfa.parser.ltlf import LTLfParser

        parser = LTLfParser()
    rows: list[dict[str, Any]] = []
    if formulas:  # warm up: imports and the shared BDD manager are one-time costs
        translate(formulas[0][1])
    for name, f in formulas:
        times = []
        aut = None
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            aut = translate(f)
            times.append(time.perf_counter() - t0)
        assert aut is not None
        ms = statistics.median(times) * 1e3
        row: dict[str, Any] = {
            "name": name,
            "atoms": len(aut.atoms),
            "states": aut.num_states,
            "edges": aut.num_edges,
            "ms": ms,
            "mona_states": None,
            "mona_ms": None,
            "speedup": None,
            "same_size": None,
        }
        if use_mona:
            text = to_ltlf_text(f)
            states, dt = _mona_run(parser, text)
            mtimes = [dt]
            if dt < slow:
                for _ in range(max(0, mona_repeats - 1)):
                    mtimes.append(_mona_run(parser, text)[1])
            mona_ms = statistics.median(mtimes) * 1e3
            row.update(
                mona_states=states,
                mona_ms=mona_ms,
                speedup=mona_ms / ms if ms > 0 else None,
                same_size=states == aut.num_states,
            )
        rows.append(row)
    return rows


def collision_spec(n: int) -> Formula:
    """``G(&_{i<j} pos_i != pos_j)`` for ``n`` agents (``n(n-1)/2`` atoms)."""
    return UnOp(
        "G",
        conjoin(
            [Cmp("!=", Var(f"pos{i}"), Var(f"pos{j}")) for i in range(n) for j in range(i + 1, n)]
        ),
    )


def generated_family(
    *, max_x: int = 8, max_gx: int = 6, max_k: int = 10, agents: Sequence[int] = range(2, 13)
) -> list[tuple[str, Formula]]:
    """Nested ``X``, ``G(a -> X^n b)``, ``G(req -> F[0..k] ack)``, N-agent collision specs."""
    a, b = AP("a"), AP("b")
    out: list[tuple[str, Formula]] = []
    for n in range(1, max_x + 1):
        g: Formula = a
        for _ in range(n):
            g = UnOp("X", g)
        out.append((f"X^{n} a", g))
    for n in range(1, max_gx + 1):
        out.append((f"G(a -> X[{n}] b)", UnOp("G", BinOp("->", a, Bounded("X", n, n, b)))))
    for k in range(1, max_k + 1):
        out.append(
            (
                f"G(req -> F[0..{k}] ack)",
                UnOp("G", BinOp("->", AP("req"), Bounded("F", 0, k, AP("ack")))),
            )
        )
    for n in agents:
        out.append((f"collision N={n}", collision_spec(n)))
    return out


def format_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as a Markdown table."""

    def num(x: Any, fmt: str) -> str:
        return "–" if x is None else format(x, fmt)

    lines = [
        "| formula | atoms | states | edges | ms | MONA states | ltlf2dfa+MONA ms "
        "| speed-up | same size |",
        "|---|---:|---:|---:|---:|---:|---:|---:|:---:|",
    ]
    for r in rows:
        same = "–" if r["same_size"] is None else ("yes" if r["same_size"] else "no")
        name = r["name"].replace("|", "\\|")
        lines.append(
            f"| `{name}` | {r['atoms']} | {r['states']} | {r['edges']} | {num(r['ms'], '.2f')} | "
            f"{num(r['mona_states'], 'd')} | {num(r['mona_ms'], '.1f')} | "
            f"{num(r['speedup'], '.0f')}x | {same} |"
        )
    return "\n".join(lines) + "\n"


def spec_formulas(folder: str) -> list[tuple[str, Formula]]:
    """Every guarantee of every spec file in ``folder`` (atoms read as opaque propositions)."""
    from pathlib import Path

    from mbds_formal.ltl.spec import load_spec

    out: list[tuple[str, Formula]] = []
    for path in sorted(Path(folder).glob("*.ltl")):
        for g in load_spec(path).guarantees():
            out.append((f"{path.name}:{g.name}", g.formula))
    return out


def summary(rows: Sequence[dict[str, Any]]) -> str:
    """One line: do the sizes agree, and the smallest and median speed-ups."""
    compared = [r for r in rows if r["speedup"] is not None]
    if not compared:
        return "ltlf2dfa+MONA not available: no comparison.\n"
    same = sum(1 for r in compared if r["same_size"])
    speed = sorted(r["speedup"] for r in compared)
    return (
        f"{len(compared)} formulas compared: equal minimal sizes on {same}/{len(compared)}; "
        f"speed-up min {speed[0]:.0f}x, median {statistics.median(speed):.0f}x, "
        f"max {speed[-1]:.0f}x.\n"
    )


def main(*, specs: str = "specs", mona: bool = True, max_n: int = 12) -> str:
    """Run the benchmark over ``specs`` and the generated family; the Markdown report."""
    formulas = spec_formulas(specs) + generated_family(agents=range(2, max_n + 1))
    rows = run_ltl_bench(formulas, mona=mona)
    return ABOUT + "\n" + format_markdown(rows) + "\n" + summary(rows)


ABOUT = """Command: `mbds bench ltl --write docs/benchmarks.md`.

Our translation (formula progression over BDD states, then pruning and
minimisation) against ltlf2dfa + MONA on the weak LTLf reading of each formula
(`X` as `WX`; the correspondence is documented in `tests/automata/test_mona.py`),
over the guarantees of `specs/` and the generated families. Atoms are opaque
propositions on both sides. "ms" is our median of 5 runs; ltlf2dfa+MONA is
timed as a user sees it (parse, MONA, DOT; median of 3). MONA's states exclude
its dummy initial state and include its reject sink, like ours. Target: equal
minimal sizes, at least 5x faster per formula.
"""
