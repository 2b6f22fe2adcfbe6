"""The shield benchmark: query time, recompute time versus k and group size, and scaling.

Three measurements, all seeded:

- **query**: seconds per shield query inside ``step`` in steady state (dynamic
  shielding, random proposals, the shields already built), per agent;
- **recompute**: the time to synthesize one group shield (the local k-step game
  of :mod:`mbds_formal.shields.dynamic`, cache off) and answer its first query,
  for ``k = 1..5`` and groups of ``1..max_group`` agents standing side by side;
- **specs**: dynamic shielding with each spec of ``specs/gridworld`` on ISR (4 agents,
  ``k = 3``, random proposals): the steady-state query time per agent and the time of
  every group shield synthesis (the product with the spec's automata), cache on;
- **scaling**: a generated map (default 30 x 30, 15 % random obstacles) with N
  agents walking randomly; seconds per step, peak memory, shield count,
  recomputations and interventions for dynamic, factored and centralized
  shielding. Each run is a child process killed after ``timeout`` seconds
  (reported as ``timeout``): the centralized shield's global game does not scale.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from mbds_formal.envs import gridworld_local  # noqa: F401  (imported before the children fork)
from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
from mbds_formal.envs.gridworld_maps import GridMap
from mbds_formal.envs.gridworld_v0 import N_ACTIONS
from mbds_formal.shields import schemes
from mbds_formal.shields.interface import Shielding, missing_capability, supports

__all__ = [
    "generated_map",
    "random_starts",
    "query_bench",
    "recompute_bench",
    "scaling_run",
    "spec_bench",
    "run_shield_bench",
    "format_markdown",
    "main",
]


def generated_map(size: int = 30, density: float = 0.15, seed: int = 0) -> GridMap:
    """A ``size`` x ``size`` map with random obstacles; the free cells are kept connected
    (cells not in the largest component become obstacles)."""
    rng = np.random.default_rng(seed)
    obs = {(r, c) for r in range(size) for c in range(size) if rng.random() < density}
    free = {(r, c) for r in range(size) for c in range(size)} - obs
    best: set = set()
    seen: set = set()
    for cell in sorted(free):
        if cell in seen:
            continue
        comp, todo = {cell}, [cell]
        while todo:
            r, c = todo.pop()
            for d in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if d in free and d not in comp:
                    comp.add(d)
                    todo.append(d)
        seen |= comp
        best = max(best, comp, key=len)
    obstacles = frozenset((r, c) for r in range(size) for c in range(size) if (r, c) not in best)
    return GridMap(f"random{size}", size, size, obstacles)


def random_starts(
    grid: GridMap, n: int, rng: np.random.Generator, *, region_size: int = 3, capacity: int = 2
) -> list[tuple[int, int]]:
    """``n`` distinct free cells, at most ``capacity`` per ``region_size`` region (so that
    factored shielding can start from them)."""
    cells = list(grid.free_cells)
    order = rng.permutation(len(cells))
    out: list[tuple[int, int]] = []
    count: dict[tuple[int, int], int] = {}
    for i in order:
        r, c = cells[int(i)]
        reg = (r // region_size, c // region_size)
        if count.get(reg, 0) < capacity:
            count[reg] = count.get(reg, 0) + 1
            out.append((r, c))
            if len(out) == n:
                return out
    raise ValueError(f"cannot place {n} agents on {grid.name}")


def _in_child(fn: Any, args: tuple, timeout: float) -> dict[str, Any] | str:
    """``fn(*args)`` in a forked child; its dict, or ``"timeout (>T s)"`` / ``"failed"``."""
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=lambda: q.put(fn(*args)))
    p.start()
    try:
        p.join(timeout)
    except BaseException:  # Ctrl-C: do not leave the child running
        p.terminate()
        p.join()
        raise
    if p.is_alive():
        p.terminate()
        p.join()
        return f"timeout (>{timeout:g} s)"
    if p.exitcode != 0 or q.empty():
        return f"failed (exit {p.exitcode})"
    return q.get()


def _counters(sh: Shielding) -> dict[str, int]:
    """The scheme's counters.

    Raises:
        ShieldError: the scheme does not declare the ``counters`` capability.
    """
    if not supports(sh, "counters"):
        raise missing_capability(sh, "counters", "the shield benchmark")
    return sh.counters()


def _built(sh: Shielding) -> int:
    """How many shields a scheme has built (synthesized or from its cache): every
    recompute, merge and split it counts."""
    c = _counters(sh)
    return c["recomputes"] + c.get("merges", 0) + c.get("splits", 0)


def _walk(sh: Shielding, ab: GridworldAbstraction, state, steps: int, rng: np.random.Generator):
    """Random proposals through the shield; (seconds per step, seconds of the steps that
    built no shield, state)."""
    times, quiet = [], []
    for _ in range(steps):
        proposal = tuple(int(a) for a in rng.integers(0, N_ACTIONS, ab.n_agents))
        before = _built(sh)
        t0 = time.perf_counter()
        out, _flags = sh.step(state, proposal)
        dt = time.perf_counter() - t0
        times.append(dt)
        if _built(sh) == before:
            quiet.append(dt)
        (state,) = ab.successors(state, out)
    return times, quiet, state


def query_bench(
    grid: GridMap, n: int = 8, k: int = 3, steps: int = 100, seed: int = 0
) -> dict[str, Any]:
    """Steady-state query time of dynamic shielding: the median over the steps in which
    no shield was built, per step and per agent."""
    rng = np.random.default_rng(seed)
    ab = GridworldAbstraction(grid, n)
    state = ab.state_of_cells(random_starts(grid, n, rng))
    sh = schemes.make("dynamic", ab, k)
    sh.reset(state)
    _times, quiet, _ = _walk(sh, ab, state, steps, rng)
    med = statistics.median(quiet) if quiet else float("nan")
    return {
        "agents": n,
        "k": k,
        "quiet steps": len(quiet),
        "µs/step": med * 1e6,
        "µs/agent": med * 1e6 / n,
    }


def recompute_bench(
    grid: GridMap,
    ks: Sequence[int] = (1, 2, 3, 4, 5),
    sizes: Sequence[int] = (1, 2, 3, 4),
    timeout: float = 30.0,
    on_row: Callable[[dict[str, Any]], object] | None = None,
) -> list[dict[str, Any]]:
    """One group shield built + its first query (cache off), agents side by side, two ways
    per row, each in a child process killed after ``timeout`` s:

    - ``scheme ms``: what the shielding schemes do (:meth:`GroupShieldFactory.build_free`
      first: the gridworld's closed-form tables for a group that carries no obligation,
      :class:`~mbds_formal.envs.gridworld_local.GridTables`; synthesis otherwise);
    - ``product game ms``: the group's k-step product game synthesized with BDDs
      (:meth:`GroupShieldFactory.build`, what a group carrying obligations with memory
      needs); after a timeout, larger groups at that ``k`` are skipped.

    ``on_row(row)`` is called as each row completes (progress only)."""
    from mbds_formal.shields.local import GroupShield, GroupShieldFactory

    ab = GridworldAbstraction(grid, max(sizes))
    # a row of free cells near the middle
    mid = grid.rows // 2
    row = []
    for r in list(range(mid, grid.rows)) + list(range(mid)):
        run = [c for c in range(grid.cols) if grid.is_free((r, c))]
        if len(run) >= max(sizes):
            row = [ab.cell_index((r, c)) for c in run[: max(sizes)]]
            break

    def one(k: int, m: int, game: bool) -> dict[str, Any]:
        f = GroupShieldFactory(ab, k, cache=False)
        state = tuple((c,) for c in row[:m])
        t0 = time.perf_counter()
        light = None if game else f.build_free(tuple(range(m)), state)
        gs = f.build(tuple(range(m)), state) if light is None else light
        gs.decide(0, state, (0,) * m)
        dt = time.perf_counter() - t0
        out: dict[str, Any] = {"ms": dt * 1e3}
        if isinstance(gs, GroupShield):
            out["region states"] = gs.shield.region_size()
        return out

    rows = []
    for k in ks:
        dead = False
        for m in sizes:
            row_out: dict[str, Any] = {"k": k, "group": m}
            fast = _in_child(one, (k, m, False), timeout)
            res = (
                "skipped (smaller group timed out)"
                if dead
                else _in_child(one, (k, m, True), timeout)
            )
            if isinstance(res, str):
                dead = True
                row_out["region states"] = ""
                row_out["product game ms"] = res
            else:
                row_out["region states"] = res["region states"]
                row_out["product game ms"] = res["ms"]
            row_out["scheme ms"] = fast if isinstance(fast, str) else fast["ms"]
            rows.append(row_out)
            if on_row is not None:
                on_row(row_out)
    return rows


SPEC_LIBRARY = Path(__file__).resolve().parents[2] / "specs" / "gridworld"
"""The spec library of the repository (``specs/gridworld``)."""


def spec_bench(
    spec_path: str | Path,
    map_name: str = "ISR",
    n: int = 4,
    k: int = 3,
    steps: int = 200,
    seed: int = 0,
    duration: int | None = None,
) -> dict[str, Any]:
    """Dynamic shielding with a spec file (``param N`` set to ``n``): the median step time
    over the steps that built no shield, per agent, and the time of every synthesis of a
    group shield (the product game with the carried automata) during the walk."""
    from mbds_formal.envs.gridworld_maps import load_map
    from mbds_formal.ltl.spec import load_spec
    from mbds_formal.shields.dynamic import DynamicShielding
    from mbds_formal.shields.obligations import compile_spec

    grid = load_map(map_name)
    rng = np.random.default_rng(seed)
    ab = GridworldAbstraction(grid, n)
    t0 = time.perf_counter()
    spec = compile_spec(load_spec(spec_path, params={"N": n}), ab)
    compile_s = time.perf_counter() - t0
    starts = list(grid.starts[:n]) if len(grid.starts) >= n else random_starts(grid, n, rng)
    state = ab.state_of_cells(starts)
    sh = DynamicShielding(ab, k, spec=spec, duration=duration)
    build = sh.factory.build
    synth: list[float] = []

    def timed(*args: Any, **kw: Any):  # noqa: ANN202 - the factory's own result
        before = sh.factory.synthesized
        t = time.perf_counter()
        out = build(*args, **kw)
        if sh.factory.synthesized > before:
            synth.append(time.perf_counter() - t)
        return out

    sh.factory.build = timed  # type: ignore[method-assign]
    sh.reset(state)
    _times, quiet, _ = _walk(sh, ab, state, steps, rng)
    med = statistics.median(quiet) if quiet else float("nan")
    return {
        "spec": Path(spec_path).stem,
        "agents": n,
        "k": k,
        "obligations": len(spec.obligations),
        "with memory": len(spec.monitors()),
        "compile s": compile_s,
        "quiet steps": len(quiet),
        "µs/agent": med * 1e6 / n,
        "syntheses": len(synth),
        "median synthesis ms": statistics.median(synth) * 1e3 if synth else float("nan"),
        "max synthesis s": max(synth) if synth else float("nan"),
        "merges": sh.merges,
    }


def _scaling_child(
    scheme: str, grid: GridMap, n: int, k: int, steps: int, seed: int, radius: int | None
) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    ab = GridworldAbstraction(grid, n)
    state = ab.state_of_cells(random_starts(grid, n, rng))
    t0 = time.perf_counter()
    sh = schemes.make(scheme, ab, k, radius=radius)
    sh.reset(state)
    setup = time.perf_counter() - t0
    times, quiet, _ = _walk(sh, ab, state, steps, rng)
    return {
        "setup s": setup,
        "s/step": statistics.mean(times),
        "max s/step": max(times),
        "quiet µs/agent": statistics.median(quiet) * 1e6 / n if quiet else float("nan"),
        # the group schemes' current shields (the central scheme has one)
        "shields": len(cast(Any, sh).shields) if scheme != "central" else 1,
        "built": _built(sh),
        "interventions": _counters(sh)["interventions"],
        "peak MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def scaling_run(
    scheme: str,
    grid: GridMap,
    n: int,
    *,
    k: int = 3,
    steps: int = 20,
    seed: int = 0,
    radius: int | None = None,
    timeout: float = 60.0,
) -> dict[str, Any]:
    """One scaling measurement in a child process (killed after ``timeout`` seconds)."""
    label = scheme if scheme != "dynamic" or radius is None else f"dynamic r={radius}"
    row: dict[str, Any] = {"scheme": label, "N": n}
    res = _in_child(_scaling_child, (scheme, grid, n, k, steps, seed, radius), timeout)
    if isinstance(res, str):
        row["s/step"] = res
    else:
        row.update(res)
    return row


def run_shield_bench(
    *,
    size: int = 30,
    agents: Sequence[int] = (4, 8, 16, 32, 64),
    k: int = 3,
    steps: int = 20,
    timeout: float = 60.0,
    ks: Sequence[int] = (1, 2, 3, 4, 5),
    group_sizes: Sequence[int] = (1, 2, 3, 4, 5, 6),
    schemes: Sequence[str] = ("dynamic", "factored", "central"),
    query_agents: Sequence[int] = (4, 16),
    seed: int = 0,
    specs: Sequence[str | Path] | None = None,
    on_row: Callable[[str, dict[str, Any], int], None] | None = None,
) -> dict[str, list[dict[str, Any]]]:
    """All four measurements: ``{"query", "specs", "recompute", "scaling"}`` tables
    (``specs``: spec files, default the library in ``specs/gridworld``).

    ``on_row(table, row, total)`` is called as each row completes, ``total`` being the
    number of rows of the whole run (progress only: the measurements are the same).
    """
    paths = sorted(SPEC_LIBRARY.glob("*.ltl")) if specs is None else list(specs)
    total = len(query_agents) + len(paths) + len(ks) * len(group_sizes)
    total += len(agents) * (len(schemes) + ("dynamic" in schemes))

    def report(table: str, row: dict[str, Any]) -> dict[str, Any]:
        if on_row is not None:
            on_row(table, row, total)
        return row

    grid = generated_map(size, seed=seed)
    out: dict[str, list[dict[str, Any]]] = {
        "query": [],
        "specs": [],
        "recompute": [],
        "scaling": [],
    }
    for n in query_agents:
        res = _in_child(query_bench, (grid, n, k, 100, seed), timeout)
        out["query"].append(
            report("query", {"agents": n, "µs/step": res} if isinstance(res, str) else res)
        )
    for path in paths:
        res = _in_child(spec_bench, (path, "ISR", 4, k, 200, seed), timeout * 4)
        out["specs"].append(
            report("specs", {"spec": Path(path).stem, "µs/agent": res})
            if isinstance(res, str)
            else report("specs", res)
        )
    out["recompute"] = recompute_bench(
        grid, ks, group_sizes, timeout / 2, on_row=lambda r: report("recompute", r)
    )
    for n in agents:
        for scheme in schemes:
            out["scaling"].append(
                report(
                    "scaling",
                    scaling_run(scheme, grid, n, k=k, steps=steps, seed=seed, timeout=timeout),
                )
            )
        if "dynamic" in schemes:
            out["scaling"].append(
                report(
                    "scaling",
                    scaling_run(
                        "dynamic", grid, n, k=k, steps=steps, seed=seed, radius=2, timeout=timeout
                    ),
                )
            )
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if v != v:
            return "–"
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def format_markdown(rows: list[dict[str, Any]]) -> str:
    """A Markdown table of rows (the union of their keys, in first-seen order)."""
    keys: list[str] = []
    for r in rows:
        for key in r:
            if key not in keys:
                keys.append(key)
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(key, "")) for key in keys) + " |")
    return "\n".join(lines) + "\n"


def main(**kw: Any) -> str:
    """Run :func:`run_shield_bench` (keyword arguments passed on); the Markdown report."""
    size = kw.get("size", 30)
    timeout = kw.get("timeout", 60.0)
    res = run_shield_bench(**kw)
    return (
        f"Map: `generated_map({size})` ({size} x {size}, 15 % obstacles, seed "
        f"{kw.get('seed', 0)}); random proposals; k = {kw.get('k', 3)}.\n\n"
        "### Query time (dynamic shielding, steady state)\n\n"
        + format_markdown(res["query"])
        + "\n### Spec files (dynamic shielding on ISR, 4 agents, published starts, random "
        "proposals, 200 steps, cache on)\n\n`µs/agent`: median step time over the steps "
        "that built no shield, per agent; `syntheses`: group shields synthesized (the product "
        "of the group's abstraction with the automata it carries).\n\n"
        + format_markdown(res["specs"])
        + "\n### Group shield synthesis + first query (cache off)\n\n"
        + format_markdown(res["recompute"])
        + f"\n### Scaling (per run: a child process, timeout {timeout:g} s)\n\n"
        "`built` counts every shield built (merges, splits, expiries, escapes; "
        "cache hits included); `quiet µs/agent` is the median step time over the steps "
        "that built no shield, per agent; `dynamic r=2` clusters at the minimal safe distance.\n\n"
        + format_markdown(res["scaling"])
    )
