"""``mbds compile``: LTL safety formulas and spec files to minimal safety automata.

Spot-like flags: ``-f FORMULA`` (repeatable), ``-F FILE`` (a spec file,
repeatable; positional files too), ``-A FILE`` (an automaton in HOA, e.g.
made by Spot or Owl, or our JSON: read, minimised, written again),
``-H/--hoa`` (default), ``-d/--dot``, ``--json``, ``-o OUT``, ``--stats``
(states, edges and time per formula).
Each guarantee of a spec file is compiled on its own (as Spot compiles each
line of ``-F``); ``--conj`` compiles the conjunction of a file's guarantees
into one automaton, which is what a shield monitors.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

from mbds_formal.automata.dfa import SafetyAutomaton
from mbds_formal.commands.common import write_output
from mbds_formal.errors import SpecError
from mbds_formal.ltl.ast import Formula, conjoin

__all__ = ["add_parser", "run", "Job", "collect_jobs"]


@dataclass
class Job:
    """One formula to compile: where it came from, its name, its AST and domains."""

    origin: str
    name: str
    formula: Formula
    domains: dict


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "compile",
        help="compile LTL safety formulas / spec files to minimal safety automata",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("files", nargs="*", metavar="SPEC", help="spec files (like -F)")
    p.add_argument("-f", "--formula", action="append", default=[], help="a formula (repeatable)")
    p.add_argument("-F", "--file", action="append", default=[], help="a spec file (repeatable)")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument(
        "-H", "--hoa", dest="fmt", action="store_const", const="hoa", help="HOA v1 (default)"
    )
    fmt.add_argument(
        "-d", "--dot", dest="fmt", action="store_const", const="dot", help="Graphviz DOT"
    )
    fmt.add_argument(
        "--json", dest="fmt", action="store_const", const="json", help="JSON (schema v1)"
    )
    p.add_argument("-o", "--output", metavar="OUT", help="write to OUT instead of stdout")
    p.add_argument(
        "--stats", action="store_true", help="print states/edges/time per formula instead"
    )
    p.add_argument(
        "--conj",
        action="store_true",
        help="one automaton per file: the conjunction of its guarantees",
    )
    p.add_argument(
        "--backend", choices=["builtin", "spot"], default="builtin", help="LTL translator"
    )
    p.add_argument(
        "-A",
        "--automaton",
        action="append",
        default=[],
        metavar="FILE",
        help="an automaton to read (HOA, e.g. from Spot or Owl, or our JSON), minimise and "
        "write in the chosen format (repeatable)",
    )
    return p


def collect_jobs(args: argparse.Namespace) -> list[Job]:
    """The formulas named on the command line, in order."""
    from mbds_formal.ltl.parser import parse_formula
    from mbds_formal.ltl.spec import load_spec

    jobs: list[Job] = []
    for i, text in enumerate(args.formula):
        jobs.append(Job("-f", f"f{i}", parse_formula(text, file="<formula>"), {}))
    for path in [*args.file, *args.files]:
        spec = load_spec(path)
        guarantees = spec.guarantees()
        if not guarantees:
            raise SpecError("no guarantee to compile; add a 'guarantee' line", file=path)
        domains = spec.domains()
        if args.conj:
            jobs.append(Job(path, "conj", conjoin([g.formula for g in guarantees]), domains))
        else:
            for k, g in enumerate(guarantees):
                jobs.append(Job(path, g.name or f"g{k}", g.formula, domains))
    if not jobs and not args.automaton:
        raise SpecError("nothing to compile: give -f FORMULA, -F FILE or -A AUTOMATON")
    return jobs


def read_automaton(path: str) -> SafetyAutomaton:
    """An automaton file (HOA v1, or our JSON when it starts with ``{``), minimised."""
    from mbds_formal.automata import from_json, minimize, read_hoa
    from mbds_formal.fileio import read_text

    text = read_text(path, "an automaton file (HOA or JSON)")
    if text.lstrip().startswith("{"):
        return minimize(from_json(text, file=path))
    return minimize(read_hoa(text, file=path))


def run(args: argparse.Namespace) -> int:
    from mbds_formal.automata import to_dot, to_hoa, to_json, translate
    from mbds_formal.ltl.ast import atoms
    from mbds_formal.symbolic.care import care_set

    jobs = collect_jobs(args)
    fmt = args.fmt or "hoa"
    pieces: list[str] = []
    rows: list[tuple[str, str, int, int, float]] = []
    results: list[tuple[str, str, SafetyAutomaton, float]] = []
    for job in jobs:
        t0 = time.perf_counter()
        care = care_set(atoms(job.formula), job.domains) if job.domains else None
        aut = translate(job.formula, backend=args.backend, care=care)
        results.append((job.origin, job.name, aut, time.perf_counter() - t0))
    for path in args.automaton:
        t0 = time.perf_counter()
        aut = read_automaton(path)
        results.append((path, aut.name or "aut", aut, time.perf_counter() - t0))
    for origin, jname, aut, dt in results:
        rows.append((origin, jname, aut.num_states, aut.num_edges, dt))
        if args.stats:
            continue
        name = f"{origin}:{jname}" if origin != "-f" else None
        if fmt == "hoa":
            pieces.append(to_hoa(aut, name=name))
        elif fmt == "dot":
            pieces.append(to_dot(aut, name=name))
        else:
            pieces.append(to_json(aut) + "\n")
    if args.stats:
        width = max(len(f"{o}:{n}") for o, n, *_ in rows)
        lines = [f"{'formula':<{width}}  states  edges  seconds"]
        for o, n, s, e, dt in rows:
            lines.append(f"{o + ':' + n:<{width}}  {s:>6}  {e:>5}  {dt:>7.4f}")
        text = "\n".join(lines) + "\n"
    elif fmt == "json" and len(pieces) > 1:
        text = "[\n" + ",\n".join(p.rstrip() for p in pieces) + "\n]\n"
    else:
        text = "".join(pieces)
    write_output(text, args.output)
    return 0
