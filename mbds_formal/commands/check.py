"""``mbds check shield.json``: the independent closed-loop check of a shield file.

1. Every stored Mealy machine is explored from its start over every proposal
   against the explicit gridworld successor function and the explicit automata of
   the file's spec (no BDDs): an output that collides, swaps or enters an obstacle,
   an obligation whose automaton reaches its sink, a missing input, or an edge to
   the wrong state is a violation.
2. The scheme is then rebuilt from the file's configuration and its whole
   reachable closed loop (abstraction state x automaton states x shield state) is
   explored from the start against every joint proposal
   (:func:`mbds_formal.shields.check.explore_closed_loop`); the verdict comes from
   the explicit automata and the gridworld, never from the shield's game.
   ``--depth`` bounds the search for large instances (the output says so), and
   ``--max-states`` stops a search that grows too large.

Exit 1 with a counterexample trace on a violation, 0 if there is none.

A particle-world shield file (``mbds synth --env``;
:mod:`mbds_formal.shields.particle_files`) is checked by
:func:`~mbds_formal.shields.particle_files.verify`: every machine explored from its
start over every proposal against the abstraction's explicit successors and collision
predicate, rebuilt from the file (a learned abstraction from its model: ``--model``,
default the recorded file name beside the shield file, with the recorded weights
hash), and the terminal condition's definition: every output keeps every successor
collision-free and every certified pair certified, which is what lets the shield
recomputed there answer again (``docs/particles.md``). The closed loop past a
machine's duration is not explored (the plane is unbounded): that argument stands in
for it.
"""

from __future__ import annotations

import argparse

from mbds_formal.commands.common import positive_int
from mbds_formal.errors import FormatError

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "check",
        help="exhaustive closed-loop check of a shield file",
        description=__doc__,
    )
    p.add_argument("file", help="shield file (.json or .npz)")
    p.add_argument(
        "--depth",
        type=positive_int,
        help="explore at most this many closed-loop steps (default: the whole closed loop)",
    )
    p.add_argument(
        "--model",
        metavar="MODEL",
        help="a particle shield file's world model (default: the file it records, beside it)",
    )
    p.add_argument(
        "--max-states",
        type=positive_int,
        default=1_000_000,
        help="give up past this many closed-loop states (default 1000000)",
    )
    return p


def _cell(sf, c: int) -> str:
    r, col = divmod(c, sf.grid.cols)
    return f"({r},{col})"


def run(args: argparse.Namespace) -> int:
    import time

    from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
    from mbds_formal.shields import files, mealy, schemes
    from mbds_formal.shields.check import explore_closed_loop

    if _is_particle_file(args.file):
        return _check_particles(args)
    if args.model is not None:
        raise FormatError(
            "--model is for particle-world shield files (mbds synth --env)", file=args.file
        )
    sf = files.load(args.file)
    if not sf.machines:
        raise FormatError("the shield file has no machines: nothing to check", file=args.file)
    covered = sorted({a for mm in sf.machines for a in mm.group})
    if covered != list(range(sf.agents)):
        missing = sorted(set(range(sf.agents)) - set(covered))
        raise FormatError(
            f"the machines cover agents {covered}, not every agent of 0..{sf.agents - 1} "
            f"(missing {missing})",
            file=args.file,
        )
    for n, mm in enumerate(sf.machines):
        found = mealy.verify_machine(sf, mm)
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
    ab = GridworldAbstraction(sf.grid, sf.agents)
    spec = sf.compiled(ab)
    t0 = time.perf_counter()
    report = explore_closed_loop(
        schemes.from_file(sf, ab),
        ab,
        [ab.abstract(sf.start)],
        spec=spec,
        depth=args.depth,
        max_nodes=args.max_states,
    )
    dt = time.perf_counter() - t0
    judged = "the gridworld" + ("" if spec is None else f" and {len(spec.obligations)} automata")
    if report.trace is not None:
        print(f"VIOLATION of the {sf.scheme} scheme ({report.violation}), judged by {judged}:")
        for st in report.trace:
            where = " ".join(_cell(sf, int(s[0])) for s in st.state)
            move = "" if st.proposal is None else f"  proposed {list(st.proposal)}"
            move += "" if st.executed is None else f" -> executed {list(st.executed)}"
            print(f"  {where}{move}")
        print(f"({report.explored} closed-loop states explored, {dt:.1f} s)")
        return 1
    scope = (
        "the whole reachable closed loop"
        if report.complete
        else f"the closed loop within {args.depth} steps (not exhaustive: --depth)"
    )
    print(
        f"{sf.scheme} scheme: no violation in {scope}: {report.explored} closed-loop states, "
        f"{report.steps} shield steps, judged by {judged} ({dt:.1f} s)"
    )
    return 0


def _is_particle_file(path: str) -> bool:
    import json
    from pathlib import Path

    from mbds_formal.shields.particle_files import is_particle_file

    p = Path(path)
    if p.suffix == ".npz":
        return False
    try:
        return is_particle_file(json.loads(p.read_text(encoding="utf-8")))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False  # the gridworld loader says what is wrong


def _check_particles(args: argparse.Namespace) -> int:
    from mbds_formal.commands.synth import particle_abstraction
    from mbds_formal.shields import particle_files as pf

    if args.depth is not None:
        raise FormatError(
            "--depth bounds the gridworld's closed-loop search; a particle shield file's "
            "machines are checked whole: leave out --depth",
            file=args.file,
        )
    sf = pf.load(args.file)
    covered = sorted(a for mm in sf.machines for a in mm.group)
    if covered != list(range(sf.agents)):
        raise FormatError(
            f"the machines cover agents {covered}, not every agent of 0..{sf.agents - 1} once",
            file=args.file,
        )
    ab = particle_abstraction(sf, args.model, args.file)
    for n, mm in enumerate(sf.machines):
        found = pf.verify(sf, mm, ab)
        if found is not None:
            *steps, why = found
            print(f"VIOLATION in machine {n} (agents {list(mm.group)}): {why}")
            for t, cells, inp, out in steps:
                move = "" if inp is None else f"  proposed {list(inp)} -> executed {list(out)}"
                print(f"  t={t} {[list(c) for c in cells]}{move}")
            return 1
    states = sum(len(m.states) for m in sf.machines)
    edges = sum(len(m.edges) for m in sf.machines)
    kind = "learned" if sf.learned else "given"
    terms = ", and every certified pair stays certified" if sf.terminal else ""
    print(
        f"{len(sf.machines)} machine(s), {states} state(s), {edges} edge(s): every proposal "
        f"is answered with no collision in any successor{terms} (judged by the {kind} "
        "abstraction's successors and collision predicate)"
    )
    return 0
