"""``mbds bench ltl|gr1``: benchmarks run side by side with their peers.

``ltl``: our LTL→safety-automaton translation against ltlf2dfa+MONA on the
specs in ``specs/`` and generated families. ``gr1``: our GR(1) engine against
omega 0.4.0 (and slugs when a ``slugs`` binary is on PATH) on a folder of
``.slugsin`` instances. Each prints a Markdown table; ``--write FILE`` also
replaces that benchmark's section in FILE (e.g. ``docs/benchmarks.md``).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from mbds_formal.commands.common import write_output
from mbds_formal.errors import MbdsError

__all__ = ["add_parser", "run", "replace_section"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "bench",
        help="benchmarks side by side with peer tools",
        description=__doc__.split("\n\n")[0],
    )
    bsub = p.add_subparsers(dest="bench", metavar="WHAT", required=True, parser_class=type(p))
    pl = bsub.add_parser("ltl", help="LTL translation vs ltlf2dfa+MONA")
    pl.add_argument("--specs", default="specs", help="folder of spec files (default: specs)")
    pl.add_argument("--no-mona", action="store_true", help="skip the ltlf2dfa+MONA column")
    pl.add_argument("--max-n", type=int, default=12, help="largest N of the collision family")
    pl.add_argument(
        "--write", metavar="FILE", help="replace the LTL section of FILE with the table"
    )
    pg = bsub.add_parser("gr1", help="GR(1) engine vs omega (and slugs)")
    pg.add_argument("dir", help="folder of .slugsin instances")
    pg.add_argument("--only", help="regular expression the instance names must match")
    pg.add_argument("--timeout", type=float, default=120.0, help="seconds per instance and tool")
    pg.add_argument("--no-omega", action="store_true")
    pg.add_argument(
        "--write", metavar="FILE", help="replace the GR(1) section of FILE with the table"
    )
    ps = bsub.add_parser("shields", help="k-step shields: query, recompute, scaling per scheme")
    ps.add_argument("--size", type=int, default=30, help="side of the generated map")
    ps.add_argument(
        "--agents", default="4,8,16,32,64", help="comma-separated agent counts of the scaling run"
    )
    ps.add_argument("--k", type=int, default=3, help="look-ahead of the scaling run")
    ps.add_argument("--steps", type=int, default=20, help="steps per scaling run")
    ps.add_argument("--timeout", type=float, default=60.0, help="seconds per run")
    ps.add_argument("--seed", type=int, default=0)
    ps.add_argument("--write", metavar="FILE", help="replace the shields section of FILE")
    return p


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise MbdsError(f"--agents {text!r}: give comma-separated integers, e.g. 4,8,16") from None


def replace_section(path: str, title: str, body: str) -> None:
    """Replace (or append) the ``## title`` section of a Markdown file."""
    p = Path(path)
    text = p.read_text(encoding="utf-8") if p.exists() else "# Benchmarks\n"
    section = f"## {title}\n\n{body.rstrip()}\n"
    pattern = re.compile(rf"^## {re.escape(title)}\n.*?(?=^## |\Z)", re.S | re.M)
    if pattern.search(text):
        text = pattern.sub(lambda _m: section + "\n", text).rstrip() + "\n"
    else:
        text = text.rstrip() + "\n\n" + section
    write_output(text, path)


def run(args: argparse.Namespace) -> int:
    if args.bench == "ltl":
        from mbds_formal.bench import ltl as bl

        table = bl.main(specs=args.specs, mona=not args.no_mona, max_n=args.max_n)
        title = "LTL to safety automata"
    elif args.bench == "gr1":
        from mbds_formal.bench import gr1 as bg

        if not Path(args.dir).is_dir():
            raise MbdsError(f"{args.dir}: not a folder of .slugsin files")
        table = bg.main(args.dir, only=args.only, timeout=args.timeout, omega=not args.no_omega)
        title = "GR(1) games"
    elif args.bench == "shields":
        from mbds_formal.bench import shields as bs

        table = bs.main(
            size=args.size,
            agents=_ints(args.agents),
            k=args.k,
            steps=args.steps,
            timeout=args.timeout,
            seed=args.seed,
        )
        title = "Shields"
    else:  # pragma: no cover - argparse enforces the choice
        raise MbdsError(f"unknown benchmark {args.bench!r}")
    print(table)
    if args.write:
        replace_section(args.write, title, table)
    return 0
