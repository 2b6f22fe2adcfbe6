"""``mbds bench gr1 DIR``: our GR(1) engine against omega 0.4.0 (and slugs) on .slugsin files.

Every (instance, tool) pair runs in its own subprocess, one at a time, under a
timeout, so that the BDD managers do not share memory and a blow-up of one tool
cannot stall the run. Measured: the verdict, seconds to compute the winning
set (parsing excluded; omega's ``solve_streett_game`` + ``is_realizable``),
seconds to build the symbolic strategy (our :func:`extract_strategy`: per goal
the rank sets and targets of the kept ``Y``/``X`` layers, the per-goal relation
BDD built only on request; omega's ``make_streett_transducer``), and CUDD's
peak live node count.

The omega adapter reads the file with our reader into omega's own BDD manager
(the variable names are the slugs names) and fills in a
``omega.symbolic.temporal.Automaton`` with slugs' semantics: Mealy
(``moore=False``), ``qinit = '\\A \\E'``, and ``plus_one=False`` (the
environment's action as a plain assumption, as slugs does).
"""

from __future__ import annotations

import json
import re
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mbds_formal.games.arena import GR1Game

__all__ = [
    "run_gr1_bench",
    "format_gr1_markdown",
    "format_gr1_row",
    "format_gr1_footer",
    "GR1_HEADER",
    "main",
    "omega_automaton",
]

TOOLS = ("ours", "omega", "slugs")


def _natural(p: Path) -> tuple:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.stem))


def run_gr1_bench(
    dir: str | Path,
    *,
    omega: bool = True,
    slugs: bool = True,
    timeout: float = 120.0,
    only: str | None = None,
    strategy: bool = True,
    repeat: int = 1,
    cluster_nodes: int | None = None,
    reorder_method: str | None = None,
    first_reorder: int | None = None,
    on_row: Callable[[dict, int, int], None] | None = None,
) -> list[dict]:
    """Solve every ``*.slugsin`` in ``dir`` with each tool; one row per instance.

    Row keys: ``instance``; per tool ``T`` in ``ours, omega, slugs``:
    ``T_verdict`` (``realizable``, ``unrealizable``, ``timeout``, ``error``,
    ``absent``, ``skipped``), ``T_win_s``, ``T_strategy_s``, ``T_peak_nodes``.
    With ``repeat`` > 1 each of ours and omega runs that many times, one after
    the other in fresh processes (ours, omega, ours, omega, ...), so that a slow
    spell of the machine hits both: ``T_win_s`` and ``T_strategy_s`` are the
    medians, ``T_win_s_runs`` the single runs, ``T_peak_nodes`` the largest.
    A run that times out or fails makes the tool's cell that run's outcome.
    ``cluster_nodes`` sets our relations' clustering budget
    (:attr:`~mbds_formal.games.arena.GR1Game.cluster_nodes`; ``None``: the default),
    to measure its effect; omega's monolithic relations are not clustered.
    ``reorder_method`` (a name of :data:`mbds_formal.bench.cudd_ctl.METHODS`) and
    ``first_reorder`` (live nodes) set CUDD's dynamic reordering method and the
    threshold of its first reordering after the file is read, for ours
    (``None``: as shipped, group sifting at CUDD's own threshold: 4004 nodes, or
    the one CUDD set after a reordering while parsing); omega keeps dd.cudd's
    defaults.
    ``on_row(row, done, total)`` is called as each row completes (for progress).
    """
    files = sorted(Path(dir).glob("*.slugsin"), key=_natural)
    if only:
        rx = re.compile(only)
        files = [f for f in files if rx.search(f.stem)]
    slugs_bin = shutil.which("slugs") if slugs else None
    knobs = _Knobs(cluster_nodes, reorder_method, first_reorder)
    rows = []
    for f in files:
        row: dict = {"instance": f.stem}
        tools = ["ours", "omega"] if omega else ["ours"]
        runs: dict[str, list[dict]] = {t: [] for t in tools}
        for _ in range(repeat):
            for t in tools:
                runs[t].append(_run_worker(t, f, timeout, strategy, knobs))
        for t in tools:
            row.update(_prefix(t, _combine(runs[t])))
        if not omega:
            row["omega_verdict"] = "skipped"
        if slugs_bin:
            row.update(_prefix("slugs", _run_slugs(slugs_bin, f, timeout)))
        else:
            row["slugs_verdict"] = "absent" if slugs else "skipped"
        rows.append(row)
        if on_row is not None:
            on_row(row, len(rows), len(files))
    return rows


def _combine(runs: list[dict]) -> dict:
    """Repeated runs of one tool on one instance as one result (medians)."""
    if len(runs) == 1:
        return runs[0]
    for r in runs:
        if r.get("win_s") is None:
            return r
    verdicts = {r["verdict"] for r in runs}
    if len(verdicts) > 1:
        return {"verdict": "error", "error": f"verdicts differ between runs: {sorted(verdicts)}"}
    strat = [r.get("strategy_s") for r in runs]
    if any(isinstance(x, str) for x in strat):
        strat_s: float | str | None = next(x for x in strat if isinstance(x, str))
    elif any(x is None for x in strat):
        strat_s = None
    else:
        strat_s = statistics.median(float(x) for x in strat if x is not None)
    peaks = [r["peak_nodes"] for r in runs if r.get("peak_nodes") is not None]
    return {
        "verdict": runs[0]["verdict"],
        "win_s": statistics.median(r["win_s"] for r in runs),
        "win_s_runs": [r["win_s"] for r in runs],
        "strategy_s": strat_s,
        "peak_nodes": max(peaks) if peaks else None,
    }


def _prefix(tool: str, d: dict) -> dict:
    return {f"{tool}_{k}": v for k, v in d.items()}


@dataclass(frozen=True)
class _Knobs:
    """Settings of ours that differ from the solver as shipped (``None``: as shipped)."""

    cluster_nodes: int | None = None
    reorder_method: str | None = None
    first_reorder: int | None = None

    def argv(self) -> list[str]:
        out: list[str] = []
        for flag, v in (
            ("--cluster-nodes", self.cluster_nodes),
            ("--reorder-method", self.reorder_method),
            ("--first-reorder", self.first_reorder),
        ):
            if v is not None:
                out += [flag, str(v)]
        return out

    @classmethod
    def from_argv(cls, argv: list[str]) -> _Knobs:
        def opt(flag: str) -> str | None:
            return argv[argv.index(flag) + 1] if flag in argv else None

        nodes, method, first = (
            opt("--cluster-nodes"),
            opt("--reorder-method"),
            opt("--first-reorder"),
        )
        return cls(
            None if nodes is None else int(nodes),
            method,
            None if first is None else int(first),
        )


def _run_worker(
    tool: str, path: Path, timeout: float, strategy: bool, knobs: _Knobs | None = None
) -> dict:
    cmd = [sys.executable, "-m", "mbds_formal.bench.gr1", tool, str(path)]
    if not strategy:
        cmd.append("--no-strategy")
    if knobs is not None and tool == "ours":
        cmd += knobs.argv()
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired as e:
        # the worker prints the winning-set figures before it builds the strategy
        partial = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        done = [ln for ln in partial.splitlines() if ln.startswith("{")]
        if done:
            row = json.loads(done[-1])
            row["strategy_s"] = "timeout"
            return row
        return {"verdict": "timeout", "win_s": None}
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        err = (out.stderr.strip().splitlines() or ["?"])[-1]
        return {"verdict": "error", "error": err[:200]}
    return json.loads(lines[-1])


def _run_slugs(binary: str, path: Path, timeout: float) -> dict:
    t0 = time.perf_counter()
    try:
        out = subprocess.run(
            [binary, str(path)], capture_output=True, text=True, timeout=timeout, check=False
        )
    except subprocess.TimeoutExpired:
        return {"verdict": "timeout"}
    secs = time.perf_counter() - t0
    text = out.stdout + out.stderr
    if "Specification is realizable" in text:
        return {"verdict": "realizable", "win_s": secs}
    if "Specification is unrealizable" in text:
        return {"verdict": "unrealizable", "win_s": secs}
    return {"verdict": "error"}


# ---------------------------------------------------------------- workers


def _partial(verdict: str, win_s: float, peak: int | None) -> None:
    print(json.dumps({"verdict": verdict, "win_s": win_s, "peak_nodes": peak}), flush=True)


def _worker_ours(
    path: str,
    strategy: bool,
    cluster_nodes: int | None = None,
    reorder_method: str | None = None,
    first_reorder: int | None = None,
) -> dict:
    from mbds_formal.games.gr1 import solve_gr1
    from mbds_formal.games.slugs import read_slugsin
    from mbds_formal.games.strategy import extract_strategy
    from mbds_formal.symbolic.backend import peak_nodes

    game = read_slugsin(path, "cudd")
    if cluster_nodes is not None:
        game.cluster_nodes = cluster_nodes
    if reorder_method is not None or first_reorder is not None:
        from mbds_formal.bench.cudd_ctl import set_reordering

        set_reordering(game.bdd, method=reorder_method, first=first_reorder)
    t0 = time.perf_counter()
    res = solve_gr1(game, early_unrealizable=False)
    win_s = time.perf_counter() - t0
    verdict = "realizable" if res.realizable else "unrealizable"
    _partial(verdict, win_s, peak_nodes(game.bdd))
    strat_s = None
    if strategy and res.realizable:
        t1 = time.perf_counter()
        extract_strategy(res)
        strat_s = time.perf_counter() - t1
    return {
        "verdict": "realizable" if res.realizable else "unrealizable",
        "win_s": win_s,
        "strategy_s": strat_s,
        "peak_nodes": peak_nodes(game.bdd),
        "clusters": [len(game.env_rel.parts), len(game.sys_rel.parts)],
        "reorderings": _reorderings(game.bdd),
    }


def _reorderings(bdd: Any) -> int | None:
    """CUDD's count of dynamic reorderings, where the layout is known (else ``None``)."""
    from mbds_formal.bench.cudd_ctl import CuddControlError, reorderings

    try:
        return reorderings(bdd)
    except CuddControlError:
        return None


def omega_automaton(text: str, *, filename: str = "<slugsin>") -> tuple[Any, GR1Game]:
    """``.slugsin`` text as an ``omega.symbolic.temporal.Automaton`` with slugs' semantics.

    The text is read with our reader into omega's own BDD manager (the variable
    names are the slugs names), so the returned game and the automaton share
    one manager and their BDDs compare directly. Liveness lines must be state
    predicates (omega's goals do not mention primed variables).

    Raises:
        FormatError: the text is not valid ``.slugsin``.
        ImportError: omega is not installed (``pip install 'mbds-formal[bench]'``).
    """
    from omega.symbolic import temporal as trl

    from mbds_formal.games.slugs import parse_slugsin
    from mbds_formal.symbolic.context import SymbolicContext

    names = []
    section = None
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("["):
            section = line
        elif line and not line.startswith("#") and section in ("[INPUT]", "[OUTPUT]"):
            names.append((line, section))
    aut = trl.Automaton()
    aut.declare_variables(**{n: "bool" for n, _ in names})
    aut.varlist["env"] = [n for n, s in names if s == "[INPUT]"]
    aut.varlist["sys"] = [n for n, s in names if s == "[OUTPUT]"]
    ctx = SymbolicContext(bdd=aut.bdd)
    game = parse_slugsin(text, ctx=ctx, filename=filename)
    bdd = aut.bdd
    env_action, sys_action = bdd.true, bdd.true
    for u in game.env_trans:
        env_action &= u
    for u in game.sys_trans:
        sys_action &= u
    aut.init["env"] = game.env_init
    aut.init["sys"] = game.sys_init
    aut.action["env"] = env_action
    aut.action["sys"] = sys_action
    aut.win["<>[]"] = [~u for u in game.assumptions]
    aut.win["[]<>"] = list(game.goals)
    aut.qinit = r"\A \E"
    aut.moore = False
    aut.plus_one = False
    return aut, game


def _worker_omega(path: str, strategy: bool) -> dict:
    import io
    from contextlib import redirect_stdout

    from omega.games import gr1 as ogr1

    from mbds_formal.symbolic.backend import peak_nodes

    aut, _ = omega_automaton(Path(path).read_text(encoding="utf-8"), filename=path)
    bdd = aut.bdd
    t0 = time.perf_counter()
    with redirect_stdout(io.StringIO()):
        z, yij, xijk = ogr1.solve_streett_game(aut)
        ok = ogr1.is_realizable(z, aut)
    win_s = time.perf_counter() - t0
    _partial("realizable" if ok else "unrealizable", win_s, peak_nodes(bdd))
    strat_s = None
    if strategy and ok:
        t1 = time.perf_counter()
        with redirect_stdout(io.StringIO()):
            ogr1.make_streett_transducer(z, yij, xijk, aut)
        strat_s = time.perf_counter() - t1
    return {
        "verdict": "realizable" if ok else "unrealizable",
        "win_s": win_s,
        "strategy_s": strat_s,
        "peak_nodes": peak_nodes(bdd),
    }


# ---------------------------------------------------------------- table


def _num(x: float | int | str | None, digits: int = 2) -> str:
    if x is None:
        return "–"
    if isinstance(x, str):
        return x
    if isinstance(x, int):
        return str(x)
    return f"{x:.{digits}f}"


GR1_HEADER = (
    "| instance | ours | omega | slugs | ours win s | omega win s | speed-up | slugs win s "
    "| ours strategy s | omega strategy s | ours peak nodes | omega peak nodes |\n"
    "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"
)
"""The first two lines of the Markdown table."""


def _win_cell(r: dict, tool: str) -> str:
    """The winning-set seconds; after repeated runs the median and the range."""
    w, runs = r.get(f"{tool}_win_s"), r.get(f"{tool}_win_s_runs")
    if runs and len(runs) > 1:
        return f"{_num(w)} ({_num(min(runs))}–{_num(max(runs))})"
    return _num(w)


def format_gr1_row(r: dict) -> str:
    """One row of the Markdown table (repeated runs: medians, ranges in brackets)."""
    ow, mw = r.get("ours_win_s"), r.get("omega_win_s")
    speed = f"{mw / ow:.1f}x" if ow and mw else "–"
    return (
        f"| {r['instance']} | {r.get('ours_verdict', '–')} | {r.get('omega_verdict', '–')} "
        f"| {r.get('slugs_verdict', '–')} | {_win_cell(r, 'ours')} | {_win_cell(r, 'omega')} "
        f"| {speed} "
        f"| {_num(r.get('slugs_win_s'))} | {_num(r.get('ours_strategy_s'))} "
        f"| {_num(r.get('omega_strategy_s'))} | {_num(r.get('ours_peak_nodes'))} "
        f"| {_num(r.get('omega_peak_nodes'))} |"
    )


def format_gr1_footer(rows: list[dict]) -> str:
    """The line under the table: whether the verdicts agree with omega's."""
    agree = all(
        r.get("ours_verdict") == r.get("omega_verdict")
        for r in rows
        if r.get("omega_verdict") in ("realizable", "unrealizable")
    )
    return (
        "Verdicts agree with omega on every instance both finished."
        if agree
        else "**Verdicts disagree with omega on some instance.**"
    )


def format_gr1_markdown(rows: list[dict]) -> str:
    """The rows as a Markdown table (plus the speed-up of our winning set over omega's)."""
    out = [GR1_HEADER, *(format_gr1_row(r) for r in rows), "", format_gr1_footer(rows)]
    return "\n".join(out) + "\n"


def main(
    dir: str | Path,
    *,
    only: str | None = None,
    timeout: float = 120.0,
    omega: bool = True,
    slugs: bool = True,
    repeat: int = 1,
) -> str:
    """Run the benchmark and return the Markdown table (what ``mbds bench gr1`` prints)."""
    return format_gr1_markdown(
        run_gr1_bench(dir, omega=omega, slugs=slugs, timeout=timeout, only=only, repeat=repeat)
    )


if __name__ == "__main__":  # the per-instance worker: python -m mbds_formal.bench.gr1 TOOL FILE
    tool, file = sys.argv[1], sys.argv[2]
    strat = "--no-strategy" not in sys.argv
    if tool == "ours":
        k = _Knobs.from_argv(sys.argv)
        print(
            json.dumps(
                _worker_ours(file, strat, k.cluster_nodes, k.reorder_method, k.first_reorder)
            )
        )
    else:
        print(json.dumps(_worker_omega(file, strat)))
