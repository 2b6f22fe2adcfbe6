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

Particle worlds: ``mbds synth --env spread|adversary --agents N [--no-brake] [--model
MODEL] [--k 2] [--seed S] -o shield.json`` writes the dynamic shields of the start
state that ``--seed`` draws (``env.reset(seed=S)``, as ``mbds simulate --seed S``
starts) as explicit machines (:mod:`mbds_formal.shields.particle_files`): one per
group, the shield's answer to every joint proposal for ``--duration`` steps (default
1: the receding horizon the particle worlds run; the look-ahead ``k`` is inside each
answer). SPEC is left out or ``builtin``: the collision spec built into the particle
abstraction. ``--model`` (with ``--no-brake``) shields over the learned abstraction of
a calibrated world model (``mbds model train``) in place of the given one; the file
records the model's name and weights hash, and ``mbds check`` refuses another model.
``--terminal`` is the default there (``--no-terminal``: the plain k-step game).
"""

from __future__ import annotations

import argparse

from mbds_formal.commands.common import positive_int, refuse_particle_flags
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
    p.add_argument("spec", metavar="SPEC", nargs="?", help="spec file, or 'builtin'")
    p.add_argument("--map", help="ISR, MIT, Pentagon, SUNY or a .map file (default ISR)")
    p.add_argument("--env", metavar="ENV", help="a particle world: spread or adversary (mpe2)")
    p.add_argument("--agents", type=positive_int, default=4, help="number of agents")
    p.add_argument("--k", type=positive_int, help="look-ahead horizon (default 3; 2 with --env)")
    p.add_argument(
        "--scheme",
        choices=("central", "factored", "dynamic"),
        help="shielding scheme (default central; with --env: dynamic, the only one)",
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
    p.add_argument("--no-terminal", action="store_true", help="--env: the plain k-step game")
    p.add_argument("--no-brake", action="store_true", help="--env: mpe2's 5 actions, no brake")
    p.add_argument("--seed", type=int, default=0, help="--env: the start state's seed (default 0)")
    p.add_argument("--steps", type=positive_int, help="--env: episode length (default 25)")
    p.add_argument(
        "--position-resolution", type=float, metavar="H", help="--env: position cell side"
    )
    p.add_argument(
        "--velocity-resolution", type=float, metavar="H", help="--env: velocity cell side"
    )
    p.add_argument(
        "--model",
        metavar="MODEL",
        help="--env: shield over this calibrated world model's learned abstraction "
        "(needs --no-brake)",
    )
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

    if args.env is not None:
        return _run_particles(args)
    if args.k is None:
        args.k = 3
    refuse_particle_flags(args, steps=True)
    if args.spec is None:
        raise ShieldError("give SPEC (a spec file, or 'builtin'), or --env for a particle world")
    for flag, value, limit in (("--agents", args.agents, MAX_AGENTS), ("--k", args.k, MAX_K)):
        if limit.exceeded(value):
            raise ShieldError(limit.message(f"{flag} {value}"), hint=limit.hint)
    grid = load_map(args.map or "ISR")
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
        args.scheme or "central",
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
    print(f"wrote {args.output}: {args.scheme or 'central'} shield, k={args.k}, {sizes}")
    return 0


def _run_particles(args: argparse.Namespace) -> int:
    """``mbds synth --env ...`` (module docstring, "Particle worlds")."""
    from mbds_formal.commands.simulate import _particle_env
    from mbds_formal.shields import particle_files as pf

    if args.spec is not None and args.spec != "builtin":
        raise ShieldError(
            f"with --env the spec is the collision spec built into the particle abstraction "
            f"(specs/mpe/collision.ltl states it): leave out {args.spec!r} (or give 'builtin')"
        )
    for flag, given in (("--map", args.map is not None), ("--start", args.start is not None)):
        if given:
            raise ShieldError(f"{flag} is for the gridworld, not a particle world (--env)")
    if args.scheme not in (None, "dynamic"):
        raise ShieldError(
            f"--scheme {args.scheme}: particle-world shield files hold dynamic shields "
            "(mbds simulate --env runs the others); leave out --scheme"
        )
    if args.agents < 2:
        raise ShieldError(f"--agents must be >= 2 on a particle world, not {args.agents}")
    if args.terminal and args.no_terminal:
        raise ShieldError("--terminal and --no-terminal: give one of them")
    k = 2 if args.k is None else args.k
    duration = 1 if args.duration is None else args.duration
    if not 1 <= duration <= k:
        raise ShieldError(f"--duration must be in 1..k (k={k}), not {duration}")
    if args.model is not None:
        if not args.no_brake:
            raise ShieldError(
                "--model: the learned abstraction is of mpe2 without the brake (the paper's "
                "third experiment): add --no-brake"
            )
        if args.position_resolution is not None or args.velocity_resolution is not None:
            raise ShieldError(
                "--model: the learned abstraction's cells are the model's (set them at "
                "mbds model train): leave out --position-resolution / --velocity-resolution"
            )
    steps = 25 if args.steps is None else args.steps
    env = _particle_env(args, args.agents, steps)
    record: dict = {"kind": "given"}
    if args.model is not None:
        from pathlib import Path

        from mbds_formal.models.abstraction import attach_model
        from mbds_formal.models.files import load_model, weights_sha256

        attach_model(env, load_model(args.model))
        model = {"file": Path(args.model).name, "sha256": weights_sha256(args.model)}
        record = {"kind": "learned", "model": model}
    env.reset(seed=args.seed)
    pos, vel = env.concrete_state()
    ab = env.abstraction
    cells = ab.abstract((pos, vel))
    radius, machines = pf.synthesize(
        ab,
        cells,
        k,
        duration=duration,
        terminal=not args.no_terminal,
        radius=args.radius,
        max_states=args.max_states,
    )
    sf = pf.ParticleShieldFile(
        args.env,
        args.agents,
        not args.no_brake,
        steps,
        {**record, **pf.abstraction_record(ab)},
        k,
        duration,
        not args.no_terminal,
        radius,
        args.seed,
        [[float(x) for x in p] for p in pos],
        [[float(x) for x in v] for v in vel],
        tuple((int(c[0]), int(c[1]), int(c[2]), int(c[3])) for c in cells),
        len(ab.actions(0)),
        machines,
    )
    pf.save(sf, args.output)
    sizes = ", ".join(f"{list(m.group)}: {len(m.states)} state(s)" for m in machines)
    print(f"wrote {args.output}: {args.env} dynamic shields, k={k}, seed {args.seed}, {sizes}")
    return 0


def particle_abstraction(sf, model: str | None, file: str):  # noqa: ANN201
    """The abstraction a particle-world shield file's shields ran on, rebuilt (``mbds
    check``): the env from the file's name, agents, brake and episode length, at the
    recorded cells; for a learned abstraction the model ``model`` (default: the recorded
    file name beside the shield file), whose weights must have the recorded SHA-256.

    Raises:
        ShieldError: the model is missing or not the one recorded, or the rebuilt cells
            differ from the recorded ones (another version of mbds, or edited fields).
    """
    from pathlib import Path

    from mbds_formal.envs import adversary_v0, spread_v0
    from mbds_formal.shields.particle_files import abstraction_record

    rec = sf.abstraction
    make = spread_v0.parallel_env if sf.env == "spread" else adversary_v0.parallel_env
    kw = {"clearance": rec["clearance"], "extent": rec["extent"]}
    if not sf.learned:
        kw.update(
            position_resolution=rec["position_resolution"],
            velocity_resolution=rec["velocity_resolution"],
            rest_cells=rec["rest_cells"],
        )
    env = make(N=sf.agents, brake=sf.brake, max_cycles=sf.max_cycles, **kw)
    if sf.learned:
        from mbds_formal.models.abstraction import attach_model
        from mbds_formal.models.files import load_model, weights_sha256

        stored = rec["model"]
        path = Path(model) if model is not None else Path(file).parent / stored["file"]
        if not path.exists():
            raise ShieldError(
                f"the shields were synthesized over the learned abstraction of "
                f"{stored['file']}, which is not at {path}: give the model with --model",
                file=file,
            )
        digest = weights_sha256(path)
        if digest != stored["sha256"]:
            raise ShieldError(
                f"model {path} is not the one the shields were synthesized with (weights "
                f"SHA-256 {digest[:12]}..., the file records {stored['sha256'][:12]}...)",
                file=file,
            )
        attach_model(env, load_model(path))
    elif model is not None:
        raise ShieldError(
            "--model: this shield file was synthesized over the given abstraction, not a "
            "learned one: leave out --model",
            file=file,
        )
    ab = env.abstraction
    for key, value in abstraction_record(ab).items():
        if rec[key] != value:
            raise ShieldError(
                f"the rebuilt abstraction has {key} {value}, the file records {rec[key]}",
                file=file,
            )
    return ab
