"""``mbds bench sweep``: one gridworld sweep on the local executor (``--jobs``) and on Ray,
side by side: wall time, the runs' own time, Ray's fixed cost, and whether the two
give the same numbers.

The sweep is small on purpose (12 runs by default: ISR, 4 agents, CQ with no, factored
and dynamic shields, 4 seeds, 100 episodes): what it measures is the executor's
overhead, which is fixed (starting Ray, its workers importing the package) plus a few
milliseconds per run; the experiments' own runs take minutes each, so the overhead
does not grow with them. The executors alternate (``--repeats`` times each), so that
the machine's load falls on both alike.
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["SweepRow", "bench_sweep", "sweep_table"]


@dataclass
class SweepRow:
    executor: str
    repeat: int
    wall: float
    run_seconds: float
    slots: int
    same: bool


def _strip(doc: Any) -> Any:
    """A gridworld run's record JSON without its timings (keys naming seconds or ms, and
    the episode rows' timing columns)."""
    from mbds_formal.marl.results import _EPISODE_FIELDS

    timing = [i for i, n in enumerate(_EPISODE_FIELDS) if "second" in n or "_ms" in n]
    if isinstance(doc, dict):
        out = {}
        for k, v in doc.items():
            if "second" in k or "_ms" in k:
                continue
            if k == "episodes" and isinstance(v, list):
                v = [[x for i, x in enumerate(row) if i not in timing] for row in v]
            out[k] = _strip(v)
        return out
    if isinstance(doc, list):
        return [_strip(v) for v in doc]
    return doc


def bench_sweep(
    *, seeds: int = 4, episodes: int = 100, jobs: int = 2, repeats: int = 2, progress: bool = True
) -> list[SweepRow]:
    """Run the sweep ``repeats`` times on each executor, alternating.

    Raises:
        ExperimentError: Ray missing (the ``ray`` extra), or a run failed.
    """
    from mbds_formal.errors import ExperimentError
    from mbds_formal.marl.executor import Executor
    from mbds_formal.marl.experiment import sweep
    from mbds_formal.marl.results import RunConfig, record_codec

    configs = [
        RunConfig(map="ISR", agents=4, method=m, seed=s, episodes=episodes, k=2)
        for m in ("cq", "cq+fs", "cq+ds")
        for s in range(seeds)
    ]
    codec = record_codec()
    rows: list[SweepRow] = []
    reference: str | None = None
    for rep in range(repeats):
        for kind in ("local", "ray"):
            ex = Executor(kind=kind, jobs=jobs if kind == "local" else 1)
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                report = sweep(configs, Path(d), executor=ex, progress=False)
                wall = time.perf_counter() - t0
            if report.failures:
                o = report.failures[0]
                raise ExperimentError(f"bench sweep: a run failed: {o.error_type}: {o.error}")
            doc = json.dumps(_strip([codec.result_to_json(r) for r in report.results]))
            reference = doc if reference is None else reference
            rows.append(
                SweepRow(
                    kind,
                    rep + 1,
                    wall,
                    sum(o.seconds for o in report.outcomes),
                    ex.slots(),
                    doc == reference,
                )
            )
            if progress:
                import sys

                print(f"mbds: bench sweep: {kind} #{rep + 1}: {wall:.1f} s", file=sys.stderr)
    return rows


def sweep_table(
    rows: list[SweepRow], *, seeds: int, episodes: int, jobs: int = 2, repeats: int = 2
) -> str:
    """The Markdown table, and the fixed cost of Ray over the local pool."""
    out = [
        f"Command: `mbds bench sweep --seeds {seeds} --episodes {episodes} --jobs {jobs} "
        f"--repeats {repeats}`. Sweep: ISR, 4 agents, cq / cq+fs / cq+ds, {seeds} seeds, "
        f"{episodes} episodes ({3 * seeds} runs), the executors alternating; Ray is a "
        "local Ray with this machine's cores, started and shut down by each sweep.",
        "",
        "| executor | repeat | wall s | runs' own s | slots | ideal s (own / slots) | overhead s "
        "| same results as the first |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ideal = r.run_seconds / max(1, r.slots)
        out.append(
            f"| {r.executor} | {r.repeat} | {r.wall:.1f} | {r.run_seconds:.1f} | {r.slots} "
            f"| {ideal:.1f} | {r.wall - ideal:.1f} | {'yes' if r.same else 'NO'} |"
        )
    local = [r.wall for r in rows if r.executor == "local"]
    ray = [r.wall for r in rows if r.executor == "ray"]
    if local and ray:
        diff = sum(ray) / len(ray) - sum(local) / len(local)
        out += [
            "",
            f"Ray minus the local pool, mean wall time: {diff:+.1f} s per sweep (a fixed cost: "
            "starting Ray and its workers; it does not grow with the runs' length).",
        ]
    return "\n".join(out) + "\n"
