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

Particle worlds: ``mbds simulate --env spread|adversary --agents N --scheme
dynamic|central|cbf|none --k K --steps T --proposals random|adversarial --seed S
--trace out.jsonl [--no-brake]`` runs mpe2's simple spread or simple adversary with
the brake (:mod:`mbds_formal.envs.spread_v0`, :mod:`mbds_formal.envs.adversary_v0`;
``--no-brake``: the standard task), through
:func:`mbds_formal.marl.particle_loop.particle_loop`. SPEC_OR_SHIELD is left out
(or ``builtin``): the spec is the collision spec, which the shields carry as the
abstraction's built-in collision predicate (``specs/mpe/collision.ltl`` states
exactly it; compiling that file at the default frame is slow, so it is not done per
run). Schemes: ``dynamic`` (default; ``DynamicShielding(abstraction, k,
duration)``, ``k`` default 2, ``duration`` default 1: a receding horizon, with
the brake fallback below), ``central`` (one game over all agents on the
abstraction's whole frame: measured feasible for 2 agents only, refused beyond),
``cbf`` (the decentralized CBF filter, :class:`mbds_formal.shields.cbf.CBFFilter`),
``none`` (unshielded, as ``--no-shield``); ``factored`` is refused (it needs a
bounded map partitioned in advance). ``--terminal`` is the default on a particle
world: every dynamic group shield ends its horizon in the *fallback*. With the brake
that is the brake fallback (every pair of agents can still brake to rest without colliding,
:class:`~mbds_formal.envs.particle_abstraction.PairwiseTables`), so it never steers
into a state with no safe action; with ``--no-brake`` the coasting fallback (every pair
coasting from there does not collide within the run; a group with no joint action
that keeps it coasts, ``docs/particles.md``). ``--no-terminal`` runs the plain k-step
game of the paper, which can reach a state with no safe action. ``--steps`` defaults
to 25 (the episode length, mpe2's ``max_cycles``);
``--position-resolution``/``--velocity-resolution`` set the abstraction's cells.
``--model MODEL --no-brake`` shields over the *learned* abstraction of a calibrated
world model (``mbds model train``; :mod:`mbds_formal.models.abstraction`) in place
of the given one, with the model's cells; the env's physics still moves the world
and counts the collisions (model-based dynamic shielding).
Proposals: ``random`` (uniform, the brake included) or ``adversarial`` (every agent
at full thrust toward its nearest neighbour). The trace has one JSON object per
line, as above, with ``collisions`` (the pairs nearer than the sum of the radii
after the step, by the env's physics) in place of ``violations``, ``groups`` (the
dynamic shield's groups) where there are groups, and ``state`` in world units::

    {"t": 0, "state": {"x0": -0.41, "y0": 0.77, "vx0": 0.0, "vy0": 0.0, "x1": ...},
     "proposed": [], "executed": [], "replaced": [], "collisions": []}

Collisions are judged by the physics (``env.collisions()``), not by a monitor on
the cells. A scheme with no safe action: the proposal runs, the line carries
``"error"``, the run stops there. A one-line summary goes to stderr (collisions,
interventions, stuck steps of the CBF filter, ms per step in the scheme, which
includes abstracting the world for a shield). Exit 1 when any pair came closer than
the sum of the radii, 0 otherwise, 2 on bad input (unknown env, ``--agents`` < 2,
an impossible resolution, ``--k`` < 1, ``--scheme factored``; nothing written).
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
PARTICLE_ONLY = ("cbf", "none")
"""``--scheme`` values beyond the registry: ``cbf`` (the particle worlds only) and ``none``."""
PARTICLE_ENVS = ("spread", "adversary")
CENTRAL_MAX_AGENTS = 2
"""The most agents ``--scheme central`` takes on a particle world (measured: see
:func:`_particle_scheme`)."""


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from mbds_formal.marl.closed_loop import PROPOSALS

    p = sub.add_parser(
        "simulate",
        help="run a shield (or none) in closed loop and write the monitored trace",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "spec",
        metavar="SPEC_OR_SHIELD",
        nargs="?",
        help="spec file, 'builtin', or shield file (optional with --env: the collision spec)",
    )
    p.add_argument("--env", metavar="ENV", help="a particle world: spread or adversary (mpe2)")
    p.add_argument("--map", help="ISR, MIT, Pentagon, SUNY or a .map file (default ISR)")
    p.add_argument("--agents", type=int, help="number of agents (default 4)")
    p.add_argument(
        "--scheme",
        choices=SCHEMES + PARTICLE_ONLY,
        help="shielding scheme (default central; dynamic with --env); cbf: the CBF filter "
        "(--env only); none: unshielded",
    )
    p.add_argument("--k", type=int, help="look-ahead horizon (default 3; 2 with --env)")
    p.add_argument("--duration", type=int, help="steps a shield is used (default k; 1 with --env)")
    p.add_argument(
        "--terminal",
        action="store_true",
        help="end the horizon in the invariant (with --env: the default, the brake fallback, "
        "or without the brake the coasting fallback)",
    )
    p.add_argument(
        "--no-terminal",
        action="store_true",
        help="--env: the plain k-step game, no fallback (it can reach a state with no safe action)",
    )
    p.add_argument("--steps", type=int, help="steps to run (default 100; 25 with --env)")
    p.add_argument("--proposals", choices=PROPOSALS, default="random", help="default random")
    p.add_argument("--seed", type=int, default=0, help="seed of proposals and placements")
    p.add_argument("--trace", required=True, metavar="FILE", help="trace (.jsonl; - for stdout)")
    p.add_argument("--no-shield", action="store_true", help="run the proposals unshielded")
    p.add_argument("--no-brake", action="store_true", help="--env: mpe2's 5 actions, no brake")
    p.add_argument(
        "--position-resolution",
        type=float,
        metavar="H",
        help="--env: position cell side of the abstraction (world units, default 0.05)",
    )
    p.add_argument(
        "--velocity-resolution",
        type=float,
        metavar="H",
        help="--env: velocity cell width of the abstraction (world units/s, default 0.25)",
    )
    p.add_argument(
        "--model",
        metavar="MODEL",
        help="--env: shield over the learned abstraction of this calibrated world model "
        "(mbds model train) instead of the given one; needs --no-brake",
    )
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

    from mbds_formal.commands.common import refuse_particle_flags
    from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
    from mbds_formal.errors import ShieldError
    from mbds_formal.marl.closed_loop import closed_loop, make_proposer
    from mbds_formal.marl.monitor import RuntimeMonitor
    from mbds_formal.shields.obligations import compile_spec

    if args.env is not None:
        return _run_particles(args)
    if args.spec is None:
        raise ShieldError(
            "give SPEC_OR_SHIELD (a spec file, 'builtin', or a shield file), or --env "
            f"{'|'.join(PARTICLE_ENVS)} for a particle world"
        )
    refuse_particle_flags(args)
    if args.scheme == "cbf":
        raise ShieldError(
            "--scheme cbf (the CBF filter) runs on the particle worlds only: add "
            "--env spread|adversary"
        )
    if args.scheme == "none":
        args.scheme, args.no_shield = None, True
    if args.steps is None:
        args.steps = 100
    if args.steps < 0:
        raise ShieldError(f"--steps must be >= 0, not {args.steps}")
    _check_trace_folder(args.trace)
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


# ---------------------------------------------------------------- particle worlds


def _check_trace_folder(trace: str) -> None:
    folder = Path(trace).parent
    if trace != "-" and not folder.is_dir():
        raise FileNotFoundError(errno.ENOENT, "no such folder for the trace", str(folder))


def _particle_env(args: argparse.Namespace, agents: int, steps: int):
    """The env ``--env`` names, with the brake unless ``--no-brake``, at the resolutions
    given, its episode ``steps`` long.

    Raises:
        ExperimentError: an unknown env.
        ShieldError: an impossible resolution (the abstraction's message).
    """
    from mbds_formal.errors import ExperimentError, ShieldError

    if args.env not in PARTICLE_ENVS:
        raise ExperimentError(
            f"unknown env {args.env!r}: expected one of {', '.join(PARTICLE_ENVS)}"
        )
    from mbds_formal.envs import adversary_v0, spread_v0

    parallel_env = spread_v0.parallel_env if args.env == "spread" else adversary_v0.parallel_env
    kw: dict[str, Any] = {}
    if args.position_resolution is not None:
        kw["position_resolution"] = args.position_resolution
    if args.velocity_resolution is not None:
        kw["velocity_resolution"] = args.velocity_resolution
    try:
        return parallel_env(N=agents, brake=not args.no_brake, max_cycles=max(1, steps), **kw)
    except ShieldError as e:  # the abstraction's cells: name the flags that set them
        if not kw:
            raise
        flags = " / ".join("--" + name.replace("_", "-") for name in kw)
        raise ShieldError(f"{flags}: {e}") from None


def _particle_scheme(scheme: str, env, k: int, duration: int, terminal: bool = False):
    """The scheme ``--scheme`` names on a particle env (``None``: unshielded).

    ``terminal``: the dynamic shields end their horizon in the brake fallback
    (:class:`~mbds_formal.envs.particle_abstraction.PairwiseTables`); ``central`` runs
    the plain k-step game on the global frame either way.

    ``central`` is :class:`~mbds_formal.shields.centralized.CentralizedShielding` on the
    abstraction's global frame (``±extent``, 320 x 320 position cells per agent at the
    default resolution). Measured on this project's 2-core machine (k = 2, duration 1,
    spread): N = 2 builds in about 8 s and then takes about 0.36 s per step; N = 3 and
    N = 4 did not finish building in 240 s (and grew past 2.8 GB). So it runs up to
    :data:`CENTRAL_MAX_AGENTS` agents and is refused beyond, with that reason.

    Raises:
        ShieldError: ``factored`` (it needs a bounded, pre-partitioned map), ``central``
            beyond :data:`CENTRAL_MAX_AGENTS`, or the scheme's own errors.
    """
    from mbds_formal.errors import ShieldError

    n = len(env.possible_agents)
    if scheme == "none":
        return None
    if scheme == "cbf":
        from mbds_formal.shields.cbf import CBFFilter

        return CBFFilter.for_env(env)
    if scheme == "dynamic":
        from mbds_formal.shields.dynamic import DynamicShielding

        return DynamicShielding(env.abstraction, k, duration=duration, terminal=terminal)
    if scheme == "central":
        if n > CENTRAL_MAX_AGENTS:
            raise ShieldError(
                f"--scheme central on a particle world: the one game over all {n} agents on "
                f"the unbounded plane's whole frame is infeasible beyond "
                f"{CENTRAL_MAX_AGENTS} agents (N=3 does not build in 4 minutes); use "
                "--scheme dynamic (local games) or --scheme cbf"
            )
        from mbds_formal.shields.centralized import CentralizedShielding

        return CentralizedShielding(env.abstraction, k, duration=duration)
    if scheme == "factored":
        raise ShieldError(
            "--scheme factored cannot run on a particle world: factored shielding needs a "
            "bounded map partitioned into regions in advance, and the particle plane is "
            "unbounded; use --scheme dynamic"
        )
    raise ShieldError(f"unknown scheme {scheme!r}")  # argparse's choices keep this out


def _run_particles(args: argparse.Namespace) -> int:
    """``mbds simulate --env ...`` (module docstring, "Particle worlds")."""
    from mbds_formal.errors import ShieldError
    from mbds_formal.marl.particle_loop import make_particle_proposer, particle_loop

    if args.spec is not None and args.spec != "builtin":
        raise ShieldError(
            f"with --env the spec is the collision spec built into the particle abstraction "
            f"(specs/mpe/collision.ltl states it): leave out {args.spec!r} (or give 'builtin')"
        )
    if args.map is not None:
        raise ShieldError("--map is for the gridworld, not a particle world (--env)")
    if args.terminal and args.no_terminal:
        raise ShieldError("--terminal and --no-terminal: give one of them")
    terminal = not args.no_terminal
    if args.no_shield and args.scheme not in (None, "none"):
        raise ShieldError(f"--no-shield and --scheme {args.scheme}: give one of them")
    scheme = "none" if args.no_shield else (args.scheme or "dynamic")
    agents = 4 if args.agents is None else args.agents
    if agents < 2:
        raise ShieldError(f"--agents must be >= 2 on a particle world, not {agents}")
    k = 2 if args.k is None else args.k
    if k < 1:
        raise ShieldError(f"--k must be >= 1, not {k}")
    duration = 1 if args.duration is None else args.duration
    if not 1 <= duration <= k:
        raise ShieldError(f"--duration must be in 1..k (k={k}), not {duration}")
    steps = 25 if args.steps is None else args.steps
    if steps < 0:
        raise ShieldError(f"--steps must be >= 0, not {steps}")
    if args.model is not None:
        if not args.no_brake:
            raise ShieldError(
                "--model: the learned abstraction is of mpe2 without the brake (the paper's "
                "third experiment): add --no-brake"
            )
        if scheme in ("cbf", "none"):
            raise ShieldError(
                f"--model is the abstraction a shield runs on; --scheme {scheme} uses none: "
                "leave out --model, or use --scheme dynamic or central"
            )
        if args.position_resolution is not None or args.velocity_resolution is not None:
            raise ShieldError(
                "--model: the learned abstraction's cells are the model's (set them at "
                "mbds model train): leave out --position-resolution / --velocity-resolution"
            )
    _check_trace_folder(args.trace)
    propose = make_particle_proposer(args.proposals)
    env = _particle_env(args, agents, steps)
    if args.model is not None:
        from mbds_formal.models.abstraction import attach_model
        from mbds_formal.models.files import load_model

        attach_model(env, load_model(args.model))
    shielding = _particle_scheme(scheme, env, k, duration, terminal)

    records: list[dict] = []
    result = particle_loop(
        env, shielding, propose, steps=steps, seed=args.seed, trace=records.append
    )
    if not records:  # the scheme failed at the start: no safe action there
        raise ShieldError(f"no run: {result.error}")
    _write_lines(records, args.trace, lambda rec: None)

    if result.error is not None:
        print(f"mbds: note: {result.error}; the proposal ran, and the run stopped", file=sys.stderr)
    fallback = ""
    if terminal and scheme == "dynamic":
        fallback = ", coasting fallback" if args.no_brake else ", brake fallback"
        n_fell = int(getattr(shielding, "fallbacks", 0))
        if n_fell:
            fallback += f" ({n_fell} group decisions coasted or braked: no safe joint action)"
    what = {"none": "unshielded", "cbf": "CBF filter"}.get(scheme, f"{scheme} shield, k={k}")
    what += fallback
    if args.model is not None:
        what += f", learned abstraction {args.model}"
        escapes = int(getattr(env.abstraction, "escapes", 0))
        if escapes:
            what += f" ({escapes} velocities outside its cells)"
    brake = "" if not args.no_brake else ", no brake"
    parts = [f"{result.collisions} collision(s) in {result.steps} steps"]
    if result.first_collision is not None:
        t, (i, j) = result.first_collision
        parts[0] += f" (first t={t}: agents {i} and {j})"
    if shielding is not None:
        ms = 1000.0 * result.shield_seconds / max(1, result.steps)
        parts.append(f"{result.interventions} intervention(s)")
        if "stuck" in result.counters:
            parts.append(f"{result.counters['stuck']} stuck")
        parts.append(
            f"{ms:.3f} ms per step in the {'filter' if scheme == 'cbf' else 'shield'} "
            f"(reset {1000.0 * result.reset_seconds:.1f} ms)"
        )
    dest = "" if args.trace == "-" else f"; trace {args.trace}"
    print(
        f"{args.env} N={agents}{brake}, {what}, {args.proposals} proposals: "
        f"{', '.join(parts)}{dest}",
        file=sys.stderr,
    )
    return 1 if result.collisions else 0
