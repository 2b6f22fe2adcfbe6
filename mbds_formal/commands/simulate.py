"""``mbds simulate SPEC_OR_SHIELD ... --trace out.jsonl``: a shield (or none) in closed loop.

SPEC_OR_SHIELD is a spec file (its parameter ``N`` set to ``--agents``), ``builtin``
(no collision, no obstacle: the abstraction's built-in predicate for the shield, and
the map's collision + obstacle spec for the monitor), or a shield file (``.json`` or
``.npz``, from ``mbds synth``), whose map, agents, k, scheme, configuration, start
cells and spec (the text it stores) are used; ``--map``/``--agents``/``--k``/
``--scheme``/``--terminal`` may then be left out, and must agree with the file when
given (``--duration`` overrides the file's). The scheme is rebuilt from the file
(``schemes.from_file``, as ``mbds check`` does), so the run can be longer than the
stored horizon.

The run is on the gridworld abstraction (no collision resolution), from the map's
published starts or, if it has fewer, distinct free cells drawn from ``--seed``.
Each step the proposals (``random``, ``greedy``: to the goals, ``adversarial``:
toward the spec's triggering cells or the other agents; see
:mod:`mbds_formal.marl.closed_loop`) go through the shield, and the runtime
monitor (:mod:`mbds_formal.marl.monitor`) steps the spec's explicit automata on
the result. The trace has one JSON object per line::

    {"t": 0, "state": {"pos0": 63, "pos1": 57}, "proposed": [], "executed": [],
     "replaced": [], "violations": []}
    {"t": 1, "state": {...}, "proposed": [4, 1], "executed": [4, 0],
     "replaced": [false, true], "violations": []}

``state`` is the state after the step, in the spec's variable names. If the shield
has no safe action, the proposal is executed, the line carries ``"error"``, and the
run stops there. Exit 0 when the monitor saw no violation, 1 otherwise (the first
violation is printed as ``file:line:col: t=T: name violated``), 2 on bad input
(nothing written). The trace is written atomically (``-``: standard output).
"""

from __future__ import annotations

import argparse
import errno
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mbds_formal.fileio import atomic_open

__all__ = ["add_parser", "run", "make_scheme"]

SCHEMES = ("central", "factored", "dynamic")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from mbds_formal.marl.closed_loop import PROPOSALS

    p = sub.add_parser(
        "simulate",
        help="run a shield (or none) in closed loop and write the monitored trace",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("spec", metavar="SPEC_OR_SHIELD", help="spec file, 'builtin', or shield file")
    p.add_argument("--map", help="ISR, MIT, Pentagon, SUNY or a .map file (default ISR)")
    p.add_argument("--agents", type=int, help="number of agents (default 4)")
    p.add_argument("--scheme", choices=SCHEMES, help="shielding scheme (default central)")
    p.add_argument("--k", type=int, help="look-ahead horizon (default 3)")
    p.add_argument("--duration", type=int, help="steps a shield is used (default k)")
    p.add_argument("--terminal", action="store_true", help="end the horizon in the invariant")
    p.add_argument("--steps", type=int, default=100, help="steps to run (default 100)")
    p.add_argument("--proposals", choices=PROPOSALS, default="random", help="default random")
    p.add_argument("--seed", type=int, default=0, help="seed of proposals and placements")
    p.add_argument("--trace", required=True, metavar="FILE", help="trace (.jsonl; - for stdout)")
    p.add_argument("--no-shield", action="store_true", help="run the proposals unshielded")
    return p


@dataclass
class _Setup:
    grid: Any
    agents: int
    k: int
    scheme: str
    terminal: bool
    shield_spec: Any  # a parsed spec for the shield, or None: the built-in predicate
    monitor_spec: Any
    start: list[tuple[int, int]] | None = None
    shield_file: Any = None  # the ShieldFile the scheme is rebuilt from, if any


def _builtin_spec(grid, agents: int):
    from mbds_formal.envs.gridworld_maps import map_spec_text
    from mbds_formal.ltl.spec import parse_spec

    return parse_spec(map_spec_text(grid, agents), file=f"<builtin {grid.name}>")


def _spec_text(path: str, relative_to: Path | None = None) -> str:
    from mbds_formal.errors import SpecError

    p = Path(path)
    if not p.exists() and relative_to is not None and (relative_to / p).exists():
        p = relative_to / p
    if not p.exists():
        raise SpecError(
            "no such spec file (give a spec file, 'builtin', or a shield file .json/.npz)",
            file=str(path),
        )
    try:
        return p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise SpecError(f"cannot read spec file: {e}", file=str(path)) from None


def _from_shield_file(args: argparse.Namespace) -> _Setup:
    from mbds_formal.envs.gridworld_maps import load_map
    from mbds_formal.errors import ShieldError
    from mbds_formal.ltl.spec import parse_spec
    from mbds_formal.shields import files

    sf = files.load(args.spec)
    given_map = None if args.map is None else load_map(args.map).name
    for name, given, have in (
        ("map", given_map, sf.grid.name),
        ("agents", args.agents, sf.agents),
        ("k", args.k, sf.k),
    ):
        if given is not None and given != have:
            raise ShieldError(
                f"--{name} {given} disagrees with the shield file's {name} {have} "
                f"(leave --{name} out)",
                file=args.spec,
            )
    if args.scheme is not None and args.scheme != sf.scheme:
        raise ShieldError(
            f"--scheme {args.scheme} disagrees with the shield file's scheme {sf.scheme}",
            file=args.spec,
        )
    if args.terminal and not sf.terminal:
        raise ShieldError(
            "--terminal, but the shield file was synthesized without it", file=args.spec
        )
    if args.duration is not None:
        sf.config = {**sf.config, "duration": args.duration}
    if sf.spec != "builtin" and sf.spec_text is None:  # written before files stored the text
        sf.spec_text = _spec_text(sf.spec, Path(args.spec).parent)
    if sf.spec_text is None:
        shield_spec, monitor_spec = None, _builtin_spec(sf.grid, sf.agents)
    else:
        shield_spec = monitor_spec = parse_spec(sf.spec_text, sf.spec, params={"N": sf.agents})
    return _Setup(
        sf.grid,
        sf.agents,
        sf.k,
        sf.scheme,
        sf.terminal,
        shield_spec,
        monitor_spec,
        start=list(sf.start),
        shield_file=sf,
    )


def _setup(args: argparse.Namespace) -> _Setup:
    from mbds_formal.envs.gridworld_maps import load_map
    from mbds_formal.ltl.spec import parse_spec

    if Path(args.spec).suffix in (".json", ".npz"):
        return _from_shield_file(args)
    grid = load_map(args.map or "ISR")
    agents = 4 if args.agents is None else args.agents
    k = 3 if args.k is None else args.k
    if args.spec == "builtin":
        shield_spec, monitor_spec = None, _builtin_spec(grid, agents)
    else:
        text = _spec_text(args.spec)
        shield_spec = monitor_spec = parse_spec(text, args.spec, params={"N": agents})
    return _Setup(
        grid, agents, k, args.scheme or "central", args.terminal, shield_spec, monitor_spec
    )


def make_scheme(
    scheme: str,
    abstraction,
    k: int,
    *,
    spec=None,
    duration: int | None = None,
    terminal: bool = False,
):
    """A shielding scheme (``central``, ``factored``, ``dynamic``, default parameters).

    Args:
        scheme: the scheme's name.
        abstraction: the abstraction.
        k: the look-ahead.
        spec: a compiled or parsed spec (``None``: the built-in predicate only).
        duration: steps a shield is used before it is recomputed (``None``: ``k``).
        terminal: end the horizon in the controlled invariant.

    Raises:
        ShieldError: an unknown scheme, or a spec the scheme refuses (positioned).
    """
    from mbds_formal.shields import schemes

    return schemes.make(scheme, abstraction, k, spec=spec, duration=duration, terminal=terminal)


def _starts(grid, agents: int, rng) -> list[tuple[int, int]]:
    if len(grid.starts) >= agents:
        return list(grid.starts[:agents])
    free = grid.free_cells
    picks = rng.choice(len(free), size=agents, replace=False)
    return [free[int(i)] for i in picks]


def _goals(grid, agents: int, starts, rng) -> list[tuple[int, int]]:
    if len(grid.goals) >= agents:
        return list(grid.goals[:agents])
    free = grid.free_cells
    for _ in range(1000):
        picks = [free[int(i)] for i in rng.choice(len(free), size=agents, replace=False)]
        if all(g != s for g, s in zip(picks, starts, strict=True)):
            return picks
    return [free[int(i)] for i in rng.choice(len(free), size=agents, replace=False)]


def _write_lines(records, out: str, on_line) -> None:
    """Stream JSON lines to ``out`` (atomically: a temporary sibling renamed at the end)."""

    def dump(fh: IO[str]) -> None:
        for rec in records:
            fh.write(json.dumps(rec, separators=(", ", ": ")) + "\n")
            on_line(rec)

    if out == "-":
        dump(sys.stdout)
        sys.stdout.flush()
        return
    with atomic_open(out) as fh:
        dump(fh)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
    from mbds_formal.errors import ShieldError
    from mbds_formal.marl.closed_loop import closed_loop, make_proposer
    from mbds_formal.marl.monitor import RuntimeMonitor
    from mbds_formal.shields.obligations import compile_spec

    if args.steps < 0:
        raise ShieldError(f"--steps must be >= 0, not {args.steps}")
    folder = Path(args.trace).parent
    if args.trace != "-" and not folder.is_dir():
        raise FileNotFoundError(errno.ENOENT, "no such folder for the trace", str(folder))
    if args.agents is not None and args.agents < 1:
        raise ShieldError(f"--agents must be >= 1, not {args.agents}")
    if args.k is not None and args.k < 1:
        raise ShieldError(f"--k must be >= 1, not {args.k}")
    s = _setup(args)
    ab = GridworldAbstraction(s.grid, s.agents)
    rng = np.random.default_rng(args.seed)
    start = s.start or _starts(s.grid, s.agents, rng)
    state = ab.abstract(start)
    # the "implied" marks (a BDD analysis) matter only to a shield that carries the spec
    shares = s.shield_spec is not None and s.shield_file is None and not args.no_shield
    monitored = compile_spec(s.monitor_spec, ab, builtin=shares)
    monitor = RuntimeMonitor(monitored, ab)
    shielding = None
    if args.no_shield:
        pass
    elif s.shield_file is not None:  # as mbds check rebuilds it (the spec compiled anew)
        from mbds_formal.shields import schemes

        shielding = schemes.from_file(s.shield_file, ab)
    else:
        shielding = make_scheme(
            s.scheme,
            ab,
            s.k,
            spec=None if s.shield_spec is None else monitored,
            duration=args.duration,
            terminal=s.terminal,
        )
    propose = make_proposer(
        args.proposals, ab, spec=monitored, goals=_goals(s.grid, s.agents, start, rng)
    )
    errors: list[tuple[int, str]] = []
    last = [0]

    def seen(rec: dict) -> None:
        last[0] = rec["t"]
        if "error" in rec:
            errors.append((rec["t"], rec["error"]))

    # an error before the first line (a start with no safe action) leaves no file: exit 2
    _write_lines(
        closed_loop(ab, state, args.steps, propose, rng, monitor, shielding), args.trace, seen
    )
    say = sys.stderr if args.trace == "-" else sys.stdout
    for t, msg in errors:
        print(f"mbds: note: t={t}: the shield has no safe action ({msg}); stopped", file=sys.stderr)
    what = "unshielded" if shielding is None else f"{s.scheme} shield, k={s.k}"
    if monitor.first is not None:
        print(
            f"{monitor.first.describe()} (first of {monitor.total} violation(s) in "
            f"{last[0]} steps, {what})",
            file=say,
        )
        return 1
    dest = "" if args.trace == "-" else f"; trace {args.trace}"
    print(
        f"no violation in {last[0]} steps ({what}, {len(monitor.obligations)} obligation(s)){dest}",
        file=say,
    )
    return 0
