"""``mbds check shield.json``: the independent closed-loop check of a shield file.

Every stored Mealy machine is explored from its start over every proposal
against the explicit gridworld successor function (no BDDs): an output that
collides, swaps or enters an obstacle, a missing input, or an edge to the wrong
state is a violation. For ``factored`` and ``dynamic`` files the scheme is then
rebuilt from the file's configuration and searched closed-loop from the start
(:func:`mbds_formal.shields.check.check_shielding`) for ``--depth`` steps
(default: 2 with at most 3 agents, 1 otherwise). Exit 1 with a counterexample
trace on a violation, 0 if there is none.
"""

from __future__ import annotations

import argparse

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("check", help="closed-loop check of a shield file", description=__doc__)
    p.add_argument("file", help="shield file (.json or .npz)")
    p.add_argument("--depth", type=int, help="closed-loop depth for factored/dynamic files")
    return p


def _cell(sf, c: int) -> str:
    r, col = divmod(c, sf.grid.cols)
    return f"({r},{col})"


def run(args: argparse.Namespace) -> int:
    from mbds_formal.envs.gridworld import GridworldAbstraction
    from mbds_formal.shields import files
    from mbds_formal.shields.check import check_shielding

    sf = files.load(args.file)
    for n, mm in enumerate(sf.machines):
        found = files.verify_machine(sf, mm)
        if found is not None:
            *steps, why = found
            print(f"VIOLATION in machine {n} (agents {list(mm.group)}): {why}")
            for t, cells, inp, out in steps:
                where = " ".join(_cell(sf, c) for c in cells)
                move = "" if inp is None else f"  proposed {list(inp)} -> executed {list(out)}"
                print(f"  t={t} {where}{move}")
            return 1
    total = sum(len(m.states) for m in sf.machines)
    print(f"{len(sf.machines)} machine(s), {total} states: every proposal is answered safely")
    if sf.scheme != "central":
        depth = args.depth if args.depth is not None else (2 if sf.agents <= 3 else 1)
        ab = GridworldAbstraction(sf.grid, sf.agents)
        trace = check_shielding(files.build_scheme(sf, ab), ab, [ab.abstract(sf.start)], depth)
        if trace is not None:
            print(f"VIOLATION of the {sf.scheme} scheme within {depth} steps:")
            for st in trace:
                where = " ".join(_cell(sf, int(s[0])) for s in st.state)
                move = "" if st.proposal is None else f"  proposed {list(st.proposal)}"
                move += "" if st.executed is None else f" -> executed {list(st.executed)}"
                print(f"  {where}{move}")
            return 1
        print(f"{sf.scheme} scheme: no violation within {depth} closed-loop steps")
    return 0
