"""``mbds experiment gridworld|mpe|mbds``: shielded learning on the gridworld maps
(CQ-learning), on the particle worlds (DDPG and MADDPG, the paper's Table 1), or with
learned world models (the paper's model-based experiment).

``gridworld``:

Runs every (map, method, seed), prints a progress bar on stderr and, on stdout,
the summary table and the comparisons (Welch's t-test over the seeds for each
shielded method against its unshielded learner and DS against FS and CS, with
the p-value), and writes ``episodes.csv``, ``results.json``, ``summary.md`` and
one figure per map (the paper's three panels) to ``-o/--output``. See
:mod:`mbds_formal.marl.experiment` for what is measured and
:mod:`mbds_formal.marl.results` for the files and the tests.

``--targets random`` assigns the map's published targets to the agents at random,
once per run, from the run's seed (the paper's random target assignment);
``fixed`` (the default) keeps the published assignment.

The paper's experiment (4 maps, 4 methods, 5 seeds, 300 episodes) takes about 45
minutes with ``--jobs 2``; the centralized shield (``cq+cs``) dominates it. The
ETA appears once each method has finished a run.

``mbds``: the paper's third experiment (:mod:`mbds_formal.marl.mbds_experiment`):
standard MPE without the brake; a world model per task is collected (``--transitions``
random-action transitions at ``--model-agents`` agents, default the largest N),
trained and calibrated at ``--delta`` (``--confidence``: training-conditionally) into
``OUTPUT/models/`` (or given with ``--model TASK=FILE``), and the
``+mbds`` methods shield over its learned abstraction, beside ``+safe`` and the
given-abstraction ``+ds``; measures each model's coverage on fresh rollouts at every N
(``--coverage-transitions``); reports the testing safety rate and reward (default agents
4,6,8, methods maddpg+mbds,ddpg+mbds,maddpg+safe,ddpg+safe,maddpg+ds), the claims and
``safety.png``. The run options are ``mpe``'s.

``mpe``: every (task, N, method, seed) of ``--task``, ``--agents`` (a list: 4,8,12),
``--methods`` and ``--seeds`` is trained for ``--episodes`` episodes and tested in
``--test-runs`` episodes (exploration off, the shield or filter on); writes
``results.json``, ``episodes.csv``, ``summary.md`` and one learning-curve figure per
task and N (not with ``--no-figures``), and prints the table beside the paper's and the claims'
verdicts. ``--budget short`` (the default) is a learner config for short budgets
(batch 256, warm-up 1024 transitions, one update per episode); ``--budget original``
is the original MADDPG code's (no update before episode 1024). See
:mod:`mbds_formal.marl.mpe_experiment`. Needs torch (the learn extra).
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import time
from pathlib import Path

from mbds_formal.commands.common import positive_float, positive_int
from mbds_formal.errors import ExperimentError
from mbds_formal.marl.executor import EXECUTORS, Executor, SweepReport, check_folder

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "experiment", help="run the shielded-learning experiment", description=__doc__
    )
    p.add_argument(
        "task",
        choices=("gridworld", "mpe", "mbds"),
        help="the experiment (gridworld, mpe: Table 1, mbds: model-based shielding)",
    )
    p.add_argument(
        "--map",
        default="ISR",
        help="gridworld: comma-separated maps: ISR,MIT,Pentagon,SUNY (any case) or .map files",
    )
    p.add_argument(
        "--agents",
        default=None,
        help="number of agents (gridworld, default 4); mpe: a comma-separated list "
        "(default 4,8,12)",
    )
    p.add_argument(
        "--methods",
        default=None,
        help="comma-separated methods (gridworld default cq,cq+fs,cq+ds,cq+cs; mpe default "
        "maddpg+ds,maddpg+safe,ddpg+ds,ddpg+safe,maddpg+cbf)",
    )
    p.add_argument("--seeds", type=positive_int, default=None, help="seeds 0..S-1 (default 5 / 3)")
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="joint-learning (gridworld, default 300) or training (mpe, default 100) episodes",
    )
    p.add_argument(
        "--solo-episodes", type=positive_int, default=600, help="gridworld: solo episodes per agent"
    )
    p.add_argument(
        "--max-steps", type=positive_int, default=100, help="gridworld: step limit per episode"
    )
    p.add_argument("--k", type=positive_int, default=None, help="shield look-ahead (default 3 / 2)")
    p.add_argument(
        "--penalty",
        type=float,
        default=None,
        help="shield penalty p (gridworld: the replaced proposal's reward, default -10; mpe: "
        "subtracted per replaced proposal or, for +safe, per collision, default 1)",
    )
    p.add_argument(
        "--targets",
        choices=("fixed", "random"),
        default="fixed",
        help="gridworld: fixed: the published targets; random: assigned at random per run (seeded)",
    )
    p.add_argument(
        "--task",
        dest="mpe_task",
        metavar="TASKS",
        default="spread,adversary",
        help="mpe: comma-separated tasks",
    )
    p.add_argument(
        "--test-runs", type=positive_int, default=10, help="mpe: testing runs per trained policy"
    )
    p.add_argument("--max-cycles", type=positive_int, default=25, help="mpe: steps per episode")
    p.add_argument("--no-brake", action="store_true", help="mpe: mpe2's 5 actions, no brake")
    p.add_argument(
        "--spawn",
        choices=("paper", "grow"),
        default="paper",
        help="mpe: start states in mpe2's [-1, 1]^2 (paper), or in a square that grows with N "
        "(grow: s = max(1, 0.18 sqrt(N (N - 1))); 24 agents do not fit mpe2's square)",
    )
    p.add_argument(
        "--budget",
        choices=("short", "original"),
        default="short",
        help="mpe: learner config preset (short: batch 256, warm-up 1024, an update per "
        "episode; original: the original MADDPG code's)",
    )
    p.add_argument("--batch-size", type=positive_int, default=None, help="mpe: override the batch")
    p.add_argument(
        "--warmup", type=positive_int, default=None, help="mpe: override the warm-up transitions"
    )
    p.add_argument(
        "--update-every", type=positive_int, default=None, help="mpe: override steps per update"
    )
    p.add_argument(
        "--transitions",
        type=positive_int,
        default=300_000,
        help="mbds: random-action transitions each task's world model is trained on",
    )
    p.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="TASK=FILE",
        help="mbds: use this world model for TASK (mbds model train) instead of making one",
    )
    p.add_argument(
        "--model-agents",
        type=positive_int,
        default=None,
        help="mbds: agents in the rollouts a world model is collected from (default: the "
        "largest N of --agents, the densest; a model collected at N = 4 is not covered at 8)",
    )
    p.add_argument(
        "--delta",
        type=float,
        default=0.01,
        help="mbds: the world models' calibration level (coverage 1 - delta per transition)",
    )
    p.add_argument(
        "--confidence",
        type=float,
        default=None,
        help="mbds: calibrate the world models training-conditionally at this confidence "
        "(default: marginally; docs/models.md)",
    )
    p.add_argument(
        "--coverage-transitions",
        type=int,
        default=100_000,
        help="mbds: fresh random-action transitions each world model's coverage is measured "
        "on, at every N of --agents (0: not measured)",
    )
    p.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="local",
        help="local: this machine's processes (--jobs); ray: one Ray task per run, on a local "
        "Ray with this machine's cores or on the cluster at --address (the ray extra)",
    )
    p.add_argument(
        "--address",
        default=None,
        metavar="auto|HOST:PORT",
        help="ray: a running Ray cluster (auto: the one `ray start` started, or RAY_ADDRESS)",
    )
    p.add_argument(
        "--cpus-per-run",
        type=positive_float,
        default=None,
        help="ray: the CPUs each run's task asks for (default 1)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the runs recorded in OUTPUT/runs and run only the missing ones",
    )
    p.add_argument(
        "--jobs", type=positive_int, default=1, help="local: worker processes (1: this process)"
    )
    p.add_argument("-o", "--output", default=None, help="output folder (default results/TASK)")
    p.add_argument("--out", dest="output", help=argparse.SUPPRESS)  # the old spelling
    p.add_argument("--no-figures", action="store_true", help="do not draw the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args: argparse.Namespace) -> int:
    if args.task in ("mpe", "mbds"):
        return _run_mpe(args)
    return _run_gridworld(args)


def _defaults(args: argparse.Namespace, **values: object) -> None:
    for k, v in values.items():
        if getattr(args, k) is None:
            setattr(args, k, v)


def _run_gridworld(args: argparse.Namespace) -> int:
    _defaults(
        args,
        agents="4",
        methods="cq,cq+fs,cq+ds,cq+cs",
        seeds=5,
        episodes=300,
        k=3,
        penalty=-10.0,
        output="results/gridworld",
    )
    try:
        args.agents = positive_int(str(args.agents))
    except argparse.ArgumentTypeError as e:
        raise ExperimentError(f"--agents: {e}") from None
    from mbds_formal.envs.gridworld_maps import BUILTIN_MAPS, load_map
    from mbds_formal.limits import MAX_AGENTS, MAX_K
    from mbds_formal.marl.experiment import RunConfig, assign_targets, parse_methods, sweep
    from mbds_formal.marl.results import (
        compare,
        comparison_table,
        record_codec,
        summarize,
        summary_table,
        write_results,
    )

    methods = parse_methods(args.methods)
    maps = [m.strip() for m in args.map.split(",") if m.strip()]
    if not maps:
        raise ExperimentError("no map given: use e.g. --map ISR,MIT,Pentagon,SUNY")
    for i, m in enumerate(maps):
        grid = load_map(m)  # a bad map name or file fails now, before any run starts
        if grid.name in BUILTIN_MAPS and m.lower() == grid.name.lower():
            maps[i] = grid.name  # `isr` is ISR in the results
        if args.targets == "random":
            assign_targets(grid, args.agents, 0)  # a map without enough targets fails now
    for flag, value, limit in (("--agents", args.agents, MAX_AGENTS), ("--k", args.k, MAX_K)):
        if limit.exceeded(value):
            raise ExperimentError(limit.message(f"{flag} {value}"), hint=limit.hint)
    out = Path(args.output)
    ex = _executor(args)
    check_folder(out)
    configs = [
        RunConfig(
            map=m,
            agents=args.agents,
            method=method,
            seed=seed,
            episodes=args.episodes,
            max_steps=args.max_steps,
            solo_episodes=args.solo_episodes,
            k=args.k,
            penalty=args.penalty,
            targets=args.targets,
        )
        for m in maps
        for method in methods
        for seed in range(args.seeds)
    ]
    report = sweep(configs, out, executor=ex, resume=args.resume, progress=not args.quiet)
    results = report.results
    files = write_results(
        results,
        out,
        figures=not args.no_figures,
        executor=report.executor,
        failed=report.failed_json(record_codec()),
    )
    sys.stdout.write(summary_table(summarize(results)))
    sys.stdout.write("\n" + comparison_table(compare(results)))
    return _finish(report, files)


def _executor(args: argparse.Namespace) -> Executor:
    """The executor the flags ask for (refusing flags of the other one)."""
    if args.executor == "ray" and args.jobs != 1:
        raise ExperimentError(
            f"--jobs {args.jobs} is the local executor's number of worker processes: with"
            " --executor ray every run is one Ray task of --cpus-per-run CPUs, as many at once"
            " as Ray has CPUs; leave --jobs out"
        )
    if args.executor == "local" and args.cpus_per_run is not None:
        raise ExperimentError("--cpus-per-run is for --executor ray; locally use --jobs")
    return Executor(
        kind=args.executor,
        jobs=args.jobs,
        address=args.address,
        cpus_per_run=1.0 if args.cpus_per_run is None else args.cpus_per_run,
    )


def _finish(report: SweepReport, files: list[Path]) -> int:
    """The sweep's summary on stderr; exit 1 when a run failed."""
    print(f"wrote {', '.join(str(f) for f in files)}", file=sys.stderr)
    print(report.summary(), file=sys.stderr)
    return 1 if report.failures else 0


def _run_mpe(args: argparse.Namespace) -> int:
    mbds = args.task == "mbds"
    _defaults(
        args,
        agents="4,6,8" if mbds else "4,8,12",
        methods="maddpg+mbds,ddpg+mbds,maddpg+safe,ddpg+safe,maddpg+ds"
        if mbds
        else "maddpg+ds,maddpg+safe,ddpg+ds,ddpg+safe,maddpg+cbf",
        seeds=3,
        episodes=100,
        k=2,
        penalty=1.0,
        output="results/mbds" if mbds else "results/mpe",
    )
    if not mbds:
        for flag, given in (
            ("--model", bool(args.model)),
            ("--transitions", args.transitions != 300_000),
            ("--model-agents", args.model_agents is not None),
            ("--delta", args.delta != 0.01),
            ("--confidence", args.confidence is not None),
            ("--coverage-transitions", args.coverage_transitions != 100_000),
        ):
            if given:
                raise ExperimentError(f"{flag} is for mbds experiment mbds (the world models)")
    elif args.spawn != "paper":
        raise ExperimentError(
            "--spawn is for mbds experiment mpe (the world models learn mpe2's own starts)"
        )
    elif not 0.0 < args.delta < 1.0:
        raise ExperimentError(f"--delta {args.delta}: the calibration level must be in (0, 1)")
    elif args.confidence is not None and not 0.0 < args.confidence < 1.0:
        raise ExperimentError(f"--confidence {args.confidence}: a probability in (0, 1)")
    elif args.coverage_transitions < 0:
        raise ExperimentError(
            f"--coverage-transitions {args.coverage_transitions}: a number >= 0 (0: none)"
        )
    from mbds_formal.marl.mbds_experiment import MBDS_METHODS
    from mbds_formal.marl.mpe_experiment import (
        MPE_METHODS,
        MPE_TASKS,
        MpeRunConfig,
        learner_config,
        mpe_summary,
        parse_agents,
        parse_list,
        write_mpe_results,
    )

    tasks = parse_list(args.mpe_task, "tasks", MPE_TASKS)
    methods = parse_list(args.methods, "methods", MBDS_METHODS if mbds else MPE_METHODS[:7])
    agents = parse_agents(str(args.agents))
    try:
        import torch  # noqa: F401
    except ImportError:
        raise ExperimentError(
            f"mbds experiment {args.task} needs torch: pip install 'mbds-formal[learn]'"
        ) from None
    given_models = _given_models(args.model, tasks) if mbds else {}
    lcfg = learner_config(
        args.budget,
        batch_size=args.batch_size,
        min_buffer=args.warmup,
        update_every=args.update_every,
    )
    from mbds_formal.envs.particles import growing_spawn
    from mbds_formal.limits import MAX_AGENTS

    for n in agents:
        if MAX_AGENTS.exceeded(n):
            raise ExperimentError(MAX_AGENTS.message(f"--agents {n}"), hint=MAX_AGENTS.hint)
    if not (args.penalty >= 0.0 and args.penalty < float("inf")):
        raise ExperimentError(f"--penalty {args.penalty}: p must be a finite number >= 0")
    from mbds_formal.marl.mpe_experiment import record_codec, sweep_mpe

    out = Path(args.output)
    ex = _executor(args)
    check_folder(out)
    models: dict[str, tuple[str, str]] = {}
    made: list[dict[str, object]] = []
    checks: list[dict[str, object]] = []
    if mbds and args.model_agents is None:
        args.model_agents = max(agents)
    if mbds and any(m.endswith("+mbds") for m in methods):
        models, made = _world_models(args, tasks, given_models, out)
        checks = _coverage_checks(args, models, agents)
    configs = [
        MpeRunConfig(
            task=task,
            agents=n,
            method=method,
            seed=seed,
            episodes=args.episodes,
            test_runs=args.test_runs,
            max_cycles=args.max_cycles,
            k=args.k,
            penalty=float(args.penalty),
            brake=not (args.no_brake or mbds),
            budget=args.budget,
            learner=lcfg,
            model=models[task][0] if method.endswith("+mbds") else "",
            model_sha256=models[task][1] if method.endswith("+mbds") else "",
            spawn_scale=growing_spawn(n) if args.spawn == "grow" else 1.0,
        )
        for task in tasks
        for n in agents
        for method in methods
        for seed in range(args.seeds)
    ]
    meta: dict[str, object] = {
        "command": "mbds " + shlex.join(_argv(args)),
        "machine": f"{platform.machine()}, {_cpus()} CPU(s) ({platform.platform()}), "
        f"Python {platform.python_version()}, torch {torch.__version__}",
        "jobs": args.jobs,
        "executor": ex.describe(),
    }
    if mbds:
        meta["experiment"] = "mbds"
        meta["models"] = made or [
            {"task": t, "file": f, "weights_sha256": h} for t, (f, h) in models.items()
        ]
        meta["coverage"] = checks
    if hasattr(os, "getloadavg"):
        meta["load_start"] = os.getloadavg()[0]
    t0 = time.perf_counter()
    report = sweep_mpe(configs, out, executor=ex, resume=args.resume, progress=not args.quiet)
    results = report.results
    meta["wall_seconds"] = time.perf_counter() - t0
    if hasattr(os, "getloadavg"):
        meta["load_end"] = os.getloadavg()[0]
    if report.resumed:
        meta["resumed"] = f"{report.resumed} of {len(configs)} runs from their records"
    if report.failures:
        meta["failed"] = report.failed_json(record_codec())
    if mbds:
        from dataclasses import asdict

        from mbds_formal.fileio import atomic_write
        from mbds_formal.marl.mbds_experiment import claims, mbds_summary, safety_figure

        files = write_mpe_results(
            results,
            out,
            figures=not args.no_figures,
            meta=meta,
            summary=mbds_summary,
            claims_json=[asdict(c) for c in claims(results)],
        )
        if not args.no_figures and results:
            atomic_write(safety_figure(results), out / "safety.png")
            files.append(out / "safety.png")
        sys.stdout.write(mbds_summary(results))
        return _finish(report, files)
    files = write_mpe_results(results, out, figures=not args.no_figures, meta=meta)
    sys.stdout.write(mpe_summary(results))
    return _finish(report, files)


def _given_models(items: list[str], tasks: list[str]) -> dict[str, str]:
    """``--model TASK=FILE`` items as ``{task: file}``."""
    out: dict[str, str] = {}
    for item in items:
        task, eq, file = item.partition("=")
        if not eq or not file or task not in tasks:
            raise ExperimentError(
                f"--model {item!r}: write TASK=FILE with TASK one of --task ({', '.join(tasks)})"
            )
        if task in out:
            raise ExperimentError(f"--model: two models for {task}")
        out[task] = file
    return out


def _world_models(
    args: argparse.Namespace, tasks: list[str], given: dict[str, str], out: Path
) -> tuple[dict[str, tuple[str, str]], list[dict[str, object]]]:
    """Each task's world model (file, weights SHA-256): the given one (checked against the
    task), the one a resumed sweep made before, or a new one (collected and trained into
    ``OUTPUT/models/``); and what was made."""
    from mbds_formal.envs.particles import ParticlePhysics
    from mbds_formal.marl.deep_loop import make_env
    from mbds_formal.marl.mbds_experiment import make_model
    from mbds_formal.models.files import check_compatible, load_model, weights_sha256

    models: dict[str, tuple[str, str]] = {}
    made: list[dict[str, object]] = []
    for task in tasks:
        file = given.get(task)
        path = out / "models" / f"{task}.pt"
        if file is None and args.resume and path.is_file():
            file = str(path)
        if file is None:
            info = make_model(
                task,
                out / "models",
                agents=args.model_agents,
                transitions=args.transitions,
                seed=0,
                delta=args.delta,
                confidence=args.confidence,
                progress=not args.quiet,
                log=lambda line: print(f"mbds: {line}", file=sys.stderr),
            )
            made.append(info)
            file = str(info["file"])
        env = make_env(task, 2, brake=False)
        physics: ParticlePhysics = env.physics
        check_compatible(load_model(file), task=task, brake=False, physics=physics)
        models[task] = (file, weights_sha256(file))
    return models, made


def _coverage_checks(
    args: argparse.Namespace, models: dict[str, tuple[str, str]], agents: list[int]
) -> list[dict[str, object]]:
    """Each world model's coverage on fresh rollouts at every N of the sweep
    (:func:`mbds_formal.models.check.coverage`), as JSON records for ``meta``."""
    from mbds_formal.models.check import coverage
    from mbds_formal.models.files import load_model

    out: list[dict[str, object]] = []
    if args.coverage_transitions == 0:
        return out
    for task, (file, _sha) in models.items():
        lm = load_model(file)
        for n in agents:
            c = coverage(lm, task, n, args.coverage_transitions, progress=not args.quiet)
            print(
                f"mbds: {task} model at N={n}: coverage {c.rate:.4f} of {c.n} contact-free "
                f"fresh transitions (violation rate {c.violation_rate:.4f}, delta {c.delta:g})",
                file=sys.stderr,
            )
            out.append(c.to_json())
    return out


def _argv(args: argparse.Namespace) -> list[str]:
    """The command line the namespace stands for (for ``results.json``'s ``meta``)."""
    out = ["experiment", args.task, "--task", args.mpe_task, "--agents", str(args.agents)]
    out += ["--methods", args.methods, "--seeds", str(args.seeds), "--episodes", str(args.episodes)]
    out += ["--test-runs", str(args.test_runs), "--max-cycles", str(args.max_cycles)]
    out += ["--k", str(args.k), "--penalty", f"{args.penalty:g}", "--budget", args.budget]
    for flag, v in (("--batch-size", args.batch_size), ("--warmup", args.warmup)):
        if v is not None:
            out += [flag, str(v)]
    if args.update_every is not None:
        out += ["--update-every", str(args.update_every)]
    if args.no_brake:
        out.append("--no-brake")
    if getattr(args, "spawn", "paper") != "paper":
        out += ["--spawn", args.spawn]
    if args.executor == "local":
        out += ["--jobs", str(args.jobs)]
    else:
        out += ["--executor", "ray"]
        if args.address is not None:
            out += ["--address", args.address]
        if args.cpus_per_run is not None:
            out += ["--cpus-per-run", f"{args.cpus_per_run:g}"]
    if args.task == "mbds":
        out += ["--transitions", str(args.transitions), "--model-agents", str(args.model_agents)]
        out += ["--delta", f"{args.delta:g}"]
        if args.confidence is not None:
            out += ["--confidence", f"{args.confidence:g}"]
        if args.coverage_transitions != 100_000:
            out += ["--coverage-transitions", str(args.coverage_transitions)]
        for m in args.model:
            out += ["--model", m]
    if args.resume:
        out.append("--resume")
    out += ["-o", str(args.output)]
    return out


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
