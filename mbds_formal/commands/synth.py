"""``mbds synth SPEC --map ISR --agents 4 --k 3 [--scheme ...] -o FILE``: write a shield file.

SPEC is a spec file of invariants (``G`` of state or one-step formulas over the
gridworld's ``pos{i}`` variables) or ``builtin`` (no collision, no swap, no
obstacle). A spec file is used only by the ``central`` scheme and only when its
variables fit the map and agent count (``pos[N] : 0..rows*cols-1``); otherwise —
or for ``factored``/``dynamic`` — the built-in predicate is used, a note says so
on stderr, and the file records ``"spec": "builtin"``.
"""

from __future__ import annotations

import argparse
import sys

from mbds_formal.envs.gridmap import load_map
from mbds_formal.errors import ShieldError

__all__ = ["add_parser", "run"]


def _cell(text: str) -> tuple[int, int]:
    try:
        r, c = (int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad cell {text!r}: write row,col (e.g. 7,0)") from None
    return (r, c)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "synth", help="synthesize a shield and write its Mealy machine", description=__doc__
    )
    p.add_argument("spec", metavar="SPEC", help="spec file, or 'builtin'")
    p.add_argument("--map", default="ISR", help="ISR, MIT, Pentagon, SUNY or a .map file")
    p.add_argument("--agents", type=int, default=2, help="number of agents (default 2)")
    p.add_argument("--k", type=int, default=3, help="look-ahead horizon (default 3)")
    p.add_argument("--scheme", choices=("central", "factored", "dynamic"), default="central")
    p.add_argument("--start", type=_cell, nargs="+", metavar="R,C", help="start cells")
    p.add_argument("--terminal", action="store_true", help="end the horizon in the invariant")
    p.add_argument("--radius", type=int, help="dynamic: clustering distance (default 2k)")
    p.add_argument("--max-states", type=int, default=20_000, help="refuse larger machines")
    p.add_argument("-o", "--output", required=True, help="shield file (.json, or .npz)")
    return p


def _spec_for(path: str, grid, agents: int, scheme: str):
    """(parsed spec or None, the name recorded in the file)."""
    if path == "builtin":
        return None, "builtin"
    from mbds_formal.envs.gridworld import GridworldAbstraction
    from mbds_formal.ltl.spec import load_spec

    spec = load_spec(path)
    if scheme != "central":
        print(f"mbds: note: the {scheme} scheme uses the built-in predicate", file=sys.stderr)
        return None, "builtin"
    ab = GridworldAbstraction(grid, agents)
    want = {n: d for i in range(agents) for n, d in ab.state_variables(i)}
    names = {n for n in spec.variables if n.startswith("pos")}
    if names != set(want) or any(spec.variables[n].domain != want[n] for n in names):
        print(
            f"mbds: note: {path} is written for other agents or another map size; "
            "using the built-in collision/obstacle predicate",
            file=sys.stderr,
        )
        return None, "builtin"
    return spec, path


def run(args: argparse.Namespace) -> int:
    from mbds_formal.shields import files

    grid = load_map(args.map)
    start = args.start or list(grid.starts[: args.agents])
    if len(start) != args.agents:
        raise ShieldError(
            f"{args.agents} agents but {len(start)} start cells: give --start r,c for each agent"
        )
    for cell in start:
        if not grid.is_free(cell):
            raise ShieldError(f"start cell {cell} is not a free cell of {grid.name}")
    spec, name = _spec_for(args.spec, grid, args.agents, args.scheme)
    sf = files.synthesize(
        grid,
        args.agents,
        args.k,
        args.scheme,
        start,
        terminal=args.terminal,
        spec=spec,
        spec_name=name,
        radius=args.radius,
        max_states=args.max_states,
    )
    files.save(sf, args.output)
    sizes = ", ".join(f"{list(m.group)}: {len(m.states)} states" for m in sf.machines)
    print(f"wrote {args.output}: {args.scheme} shield, k={args.k}, {sizes}")
    return 0
