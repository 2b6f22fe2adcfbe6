"""``mbds demo``: the toolkit end to end on the ISR gridworld with 4 agents, in about a minute.

1. writes the safety spec of the map (no collision, no obstacle) as a spec file
   and compiles each guarantee instance to a minimal safety automaton;
2. builds the dynamic shields at the published starts, carrying those automata, and
   checks the closed loop against every joint proposal for one step, judged by the
   explicit automata (:func:`mbds_formal.shields.check_shielding`);
3. trains CQ-learning with dynamic shielding (CQ+DS) and without (CQ), with the
   same seed and budget, and prints collisions during learning, steps to the
   goals and shield interventions;
4. saves the learning curves (max reward, collisions, min steps) as a PNG.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from mbds_formal.commands.common import nonnegative_int, positive_int

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "demo", help="spec -> shields -> shielded CQ-learning on ISR", description=__doc__
    )
    p.add_argument("--map", default="ISR", help="map")
    p.add_argument("--episodes", type=positive_int, default=150, help="joint-learning episodes")
    p.add_argument(
        "--solo-episodes", type=positive_int, default=600, help="solo episodes per agent"
    )
    p.add_argument("--k", type=positive_int, default=3, help="shield look-ahead")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="seed")
    p.add_argument("-o", "--output", default="mbds-demo", help="output folder")
    p.add_argument("--out", dest="output", help=argparse.SUPPRESS)  # the old spelling
    return p


def _say(text: str) -> None:
    print(text, flush=True)


def run(args: argparse.Namespace) -> int:
    from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
    from mbds_formal.envs.gridworld_maps import load_map, map_spec_text
    from mbds_formal.errors import ExperimentError
    from mbds_formal.ltl.spec import parse_spec
    from mbds_formal.marl.experiment import RunConfig, run_one
    from mbds_formal.marl.results import write_results
    from mbds_formal.shields import DynamicShielding, check_shielding
    from mbds_formal.shields.obligations import compile_spec

    if args.episodes < 1 or args.solo_episodes < 1 or args.k < 1:
        raise ExperimentError("--episodes, --solo-episodes and --k must be >= 1")
    t_all = time.perf_counter()
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise ExperimentError(f"{out} exists and is not a folder: choose another --out")
    grid = load_map(args.map)
    n = min(4, len(grid.starts)) or 4
    out.mkdir(parents=True, exist_ok=True)

    # 1. the spec
    spec_path = out / f"{grid.name}.ltl"
    text = map_spec_text(grid, n)
    spec_path.write_text(text, encoding="utf-8")
    spec = parse_spec(text, file=str(spec_path))
    _say(f"[1/4] spec {spec_path}: {n} agents on {grid.name} ({len(grid.free_cells)} free cells)")
    ab = GridworldAbstraction(grid, n)
    t = time.perf_counter()
    compiled = compile_spec(spec, ab)  # one minimal safety automaton per guarantee instance
    for name in dict.fromkeys(o.guarantee for o in compiled.obligations):
        mine = [o for o in compiled.obligations if o.guarantee == name]
        sizes = sorted({o.automaton.num_states for o in mine})
        implied = sum(o.implied for o in mine)
        _say(
            f"      {name}: {len(mine)} instance(s), minimal safety automata with "
            f"{'/'.join(map(str, sizes))} state(s); {implied} implied by the gridworld's "
            "own predicate"
        )
    _say(f"      compiled in {time.perf_counter() - t:.2f} s")

    # 2. shields at the start, carrying those automata, checked independently
    start = ab.state_of_cells(grid.starts[:n])
    t = time.perf_counter()
    shielding = DynamicShielding(ab, args.k, spec=compiled)
    shielding.reset(start)
    groups = [list(g) for g, _ in shielding.shield_set()]
    trace = check_shielding(shielding, ab, [start], depth=1, spec=compiled)
    _say(
        f"[2/4] dynamic shields (k={args.k}) at the start: groups {groups}; "
        f"closed loop over all {5**n} joint proposals: "
        f"{'VIOLATION ' + str(trace) if trace else 'safe'} ({time.perf_counter() - t:.2f} s)"
    )
    if trace:
        return 1

    # 3. learning, shielded and not
    _say(
        f"[3/4] CQ-learning, {args.solo_episodes} solo + {args.episodes} joint episodes, "
        f"seed {args.seed}"
    )
    results = []
    for method in ("cq", "cq+ds"):
        t = time.perf_counter()
        cfg = RunConfig(
            map=args.map,
            agents=n,
            method=method,
            seed=args.seed,
            episodes=args.episodes,
            solo_episodes=args.solo_episodes,
            k=args.k,
        )
        r = run_one(cfg)
        results.append(r)
        best = r.best_steps if r.best_steps is not None else "never"
        _say(
            f"      {method.upper():6} collisions during learning {r.collisions:5d}   "
            f"fewest steps to all goals {best!s:>5}   greedy run: {r.eval_steps} steps, "
            f"{'all arrived' if r.eval_arrived else 'not all arrived'}, "
            f"{r.eval_collisions} collisions   interventions {r.interventions}   "
            f"({time.perf_counter() - t:.1f} s)"
        )

    # 4. figure
    files = write_results(results, out)
    fig = [f for f in files if f.suffix == ".png"]
    _say(f"[4/4] wrote {', '.join(str(f) for f in [spec_path, *files])}")
    shielded = results[1]
    if shielded.collisions:
        print("mbds: error: the shielded run collided; please report this", file=sys.stderr)
        return 1
    _say(f"done in {time.perf_counter() - t_all:.0f} s; figure: {fig[0] if fig else '-'}")
    return 0
