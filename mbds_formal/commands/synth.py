"""``mbds synth SPEC --map ISR --agents 4 --k 3 [--scheme ...] -o FILE``: write a shield file.

SPEC is a spec file or ``builtin``. Every scheme keeps the gridworld's own safety
(no collision, no swap, no obstacle: the environment's collision rule) and
carries every guarantee of the spec, each ``forall`` instance as its own safety
automaton over the agents' ``pos{i}`` variables (``specs/gridworld/``; ``builtin``
is ``specs/gridworld/collision.ltl``). The spec's parameter ``N`` is set to
``--agents``; its variables must then be ``pos0 .. pos{N-1}`` with the domain
``0..rows*cols-1`` of the map, else a ``file:line:col`` error names what does not
fit. Factored shielding refuses obligations over several agents (positioned).
The file stores the spec's text, so that ``mbds check`` rebuilds its automata.
"""

from __future__ import annotations

import argparse

from mbds_formal.commands.common import positive_int
from mbds_formal.envs.gridworld_maps import load_map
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
    p.add_argument("--agents", type=positive_int, default=4, help="number of agents")
    p.add_argument("--k", type=positive_int, default=3, help="look-ahead horizon")
    p.add_argument(
        "--scheme",
        choices=("central", "factored", "dynamic"),
        default="central",
        help="shielding scheme (default central)",
    )
    p.add_argument("--start", type=_cell, nargs="+", metavar="R,C", help="start cells")
    p.add_argument("--terminal", action="store_true", help="end the horizon in the invariant")
    p.add_argument("--radius", type=positive_int, help="dynamic: clustering distance (default 2k)")
    p.add_argument(
        "--duration",
        type=positive_int,
        help="steps a shield is used before it is recomputed (default k; 1: every step)",
    )
    p.add_argument("--max-states", type=positive_int, default=20_000, help="refuse larger machines")
    p.add_argument("-o", "--output", required=True, help="shield file (.json, or .npz)")
    return p


def _spec_for(path: str, agents: int):
    """(parsed spec or None, the name recorded in the file, its text)."""
    if path == "builtin":
        return None, "builtin", None
    from pathlib import Path

    from mbds_formal.ltl.spec import parse_spec

    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ShieldError(f"cannot read spec file: {e}", file=path) from None
    return parse_spec(text, path, params={"N": agents}), path, text


def run(args: argparse.Namespace) -> int:
    from mbds_formal.limits import MAX_AGENTS, MAX_K
    from mbds_formal.shields import files, schemes

    for flag, value, limit in (("--agents", args.agents, MAX_AGENTS), ("--k", args.k, MAX_K)):
        if limit.exceeded(value):
            raise ShieldError(limit.message(f"{flag} {value}"), hint=limit.hint)
    grid = load_map(args.map)
    start = args.start or list(grid.starts[: args.agents])
    if len(start) != args.agents:
        raise ShieldError(
            f"{args.agents} agents but {len(start)} start cells: give --start r,c for each agent"
        )
    for cell in start:
        if not grid.is_free(cell):
            raise ShieldError(f"start cell {cell} is not a free cell of {grid.name}")
    spec, name, text = _spec_for(args.spec, args.agents)
    sf = schemes.synthesize(
        grid,
        args.agents,
        args.k,
        args.scheme,
        start,
        terminal=args.terminal,
        spec=spec,
        spec_name=name,
        spec_text=text,
        radius=args.radius,
        duration=args.duration,
        max_states=args.max_states,
    )
    files.save(sf, args.output)
    sizes = ", ".join(f"{list(m.group)}: {len(m.states)} states" for m in sf.machines)
    print(f"wrote {args.output}: {args.scheme} shield, k={args.k}, {sizes}")
    return 0
