"""``mbds model collect|train|check``: learned world models of the particle worlds.

``collect`` runs uniform random actions in simple spread or simple adversary (mpe2
physics, with the brake unless ``--no-brake``) and writes the single-agent transitions
(velocity, action, displacement, next velocity) to an ``.npz``. ``train`` fits the MLP
world model (32, 64, 32 by default) with early stopping and calibrates it by split
conformal prediction at the level 1 - delta; it writes ``model.pt`` and its JSON
sidecar ``model.pt.json``. ``check`` measures the model's joint coverage on fresh
rollouts (a seed the training data did not use) against the stated level, with a 95%
Clopper-Pearson interval: PASS (exit 0) unless the interval's upper end is below
1 - delta (exit 1, coverage significantly short). Bad input exits 2 with one line.
See docs/models.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mbds_formal.commands.common import nonnegative_int, positive_float, positive_int
from mbds_formal.errors import ModelError

__all__ = ["add_parser", "run"]

_TASKS = ("spread", "adversary")


def _open_unit(text: str, what: str) -> float:
    """``text`` as a number strictly between 0 and 1 (argparse's error names ``what``)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < v < 1.0:
        raise argparse.ArgumentTypeError(f"{text} is not in (0, 1): {what}")
    return v


def _unit_interval(text: str) -> float:
    return _open_unit(text, "delta is the miscoverage level (e.g. 0.01 for 99%)")


def _confidence(text: str) -> float:
    return _open_unit(text, "the confidence is a probability (e.g. 0.95)")


def _hidden(text: str) -> tuple[int, ...]:
    try:
        widths = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give comma-separated layer widths, e.g. 32,64,32"
        ) from None
    if not widths or any(w < 1 for w in widths):
        raise argparse.ArgumentTypeError(f"{text!r}: every width must be >= 1")
    return widths


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text} is not finite")
    return v


def _env_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", required=True, choices=_TASKS, help="the particle world")
    p.add_argument("--agents", required=True, type=positive_int, help="N, the number of agents")
    p.add_argument(
        "--no-brake", action="store_true", help="mpe2's five actions (the paper's standard task)"
    )
    p.add_argument(
        "--episode-steps", type=positive_int, default=25, help="steps per episode (max_cycles)"
    )


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "model",
        help="learned world models: collect, train (calibrated), check coverage",
        description=__doc__,
    )
    msub = p.add_subparsers(
        dest="model_command", metavar="WHAT", required=True, parser_class=type(p)
    )
    pc = msub.add_parser(
        "collect",
        help="random-action transitions from the real env, as .npz",
        description="Uniform random actions in the particle world; one sample per agent "
        "and step (velocity, action, displacement, next velocity, gap to the nearest "
        "agent, episode).",
    )
    _env_args(pc)
    pc.add_argument("--transitions", type=positive_int, default=300_000, help="samples to collect")
    pc.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the env and actions")
    pc.add_argument("-o", "--output", required=True, metavar="FILE", help="the .npz to write")
    pc.add_argument("--quiet", action="store_true", help="no progress bar")

    pt = msub.add_parser(
        "train",
        help="train and calibrate a world model",
        description="Train the MLP world model on a data set (episodes split 70/15/15 into "
        "training, validation and calibration), with early stopping, then calibrate it by "
        "split conformal prediction at the level 1 - delta.",
    )
    pt.add_argument("data", help="a data set written by mbds model collect")
    pt.add_argument("-o", "--output", required=True, metavar="FILE", help="model file (.pt)")
    pt.add_argument("--delta", type=_unit_interval, default=0.01, help="miscoverage level")
    pt.add_argument(
        "--confidence",
        type=_confidence,
        default=None,
        help="calibrate training-conditionally: with this probability over the calibration "
        "draw, the model's own coverage is at least 1 - delta (default: marginal, the "
        "coverage averaged over calibration draws)",
    )
    pt.add_argument("--hidden", type=_hidden, default=(32, 64, 32), help="hidden widths")
    pt.add_argument("--epochs", type=positive_int, default=40, help="epochs at most")
    pt.add_argument("--patience", type=positive_int, default=5, help="early-stopping patience")
    pt.add_argument("--batch-size", type=positive_int, default=256, help="minibatch size")
    pt.add_argument("--lr", type=positive_float, default=1e-3, help="Adam's learning rate")
    pt.add_argument("--seed", type=nonnegative_int, default=0, help="seed of split and training")
    pt.add_argument("--threads", type=positive_int, default=None, help="torch threads")
    pt.add_argument(
        "--min-gap",
        type=_finite,
        default=None,
        help="train and calibrate on contact-free transitions only: those whose agent "
        "starts at least this far beyond the collision distance from every other agent",
    )
    pt.add_argument("--position-resolution", type=positive_float, default=0.05)
    pt.add_argument("--velocity-resolution", type=positive_float, default=0.25)
    pt.add_argument("--quiet", action="store_true", help="no progress bar")

    pk = msub.add_parser(
        "check",
        help="empirical coverage on fresh rollouts vs the stated level",
        description="Roll out uniform random actions with a fresh seed and measure how "
        "often every predicted dimension is within the calibrated radius. Exit 0 PASS, "
        "1 FAIL (the 95% Clopper-Pearson upper bound is below 1 - delta), 2 bad input.",
    )
    pk.add_argument("model", help="a model file written by mbds model train")
    _env_args(pk)
    pk.add_argument("--transitions", type=positive_int, default=20_000, help="fresh samples")
    pk.add_argument(
        "--seed",
        type=nonnegative_int,
        default=None,
        help="seed of the fresh rollouts (default: the training data's seed + 1)",
    )
    pk.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _output(path: str) -> Path:
    out = Path(path)
    if out.is_dir():
        raise ModelError("is a folder: give a file name to write", file=str(out))
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise ModelError("cannot write here: the folder does not exist", file=str(out))
    return out


def _collect(args: argparse.Namespace) -> int:
    import time

    from mbds_formal.models.collect import collect

    out = _output(args.output)
    t0 = time.perf_counter()
    data = collect(
        args.env,
        args.agents,
        args.transitions,
        brake=not args.no_brake,
        seed=args.seed,
        episode_steps=args.episode_steps,
        progress=not args.quiet,
    )
    data.save(out)
    episodes = int(np.unique(data.episode).size)
    print(
        f"{out}: {len(data)} transitions of {args.env} (N = {args.agents}, "
        f"{'no brake' if args.no_brake else 'brake'}) in {episodes} episodes, "
        f"seed {args.seed}, {time.perf_counter() - t0:.1f} s"
    )
    return 0


def _train(args: argparse.Namespace) -> int:
    from mbds_formal.models.collect import load_dataset
    from mbds_formal.models.files import import_torch, sidecar_path
    from mbds_formal.models.train import train
    from mbds_formal.models.world import OUTPUTS, ModelConfig

    out = _output(args.output)
    _output(str(sidecar_path(out)))
    import_torch()
    config = ModelConfig(
        hidden=args.hidden,
        learning_rate=args.lr,
        batch_size=args.batch_size,
        max_epochs=args.epochs,
        patience=args.patience,
        seed=args.seed,
        threads=args.threads,
    )
    data = load_dataset(args.data)
    lm, log = train(
        data,
        config,
        delta=args.delta,
        confidence=args.confidence,
        min_gap=args.min_gap,
        resolution={
            "position_resolution": args.position_resolution,
            "velocity_resolution": args.velocity_resolution,
        },
        progress=not args.quiet,
    )
    lm.save(out)
    cal = lm.calibration
    rmse = ", ".join(f"{n} {x:.3g}" for n, x in zip(OUTPUTS, log.validation_rmse, strict=True))
    radius = ", ".join(f"{n} {x:.3g}" for n, x in zip(OUTPUTS, cal.radius, strict=True))
    print(
        f"{out}: MLP {'x'.join(map(str, config.hidden))} on {log.sizes['train']} transitions, "
        f"best epoch {log.best_epoch} of {len(log.epochs)} ({log.seconds:.1f} s)"
    )
    print(f"validation RMSE: {rmse}")
    print(
        f"calibration: delta {cal.delta:g}"
        f"{'' if cal.confidence is None else f' at confidence {cal.confidence:g}'}"
        f" on {cal.n_calibration} transitions"
        f"{'' if cal.min_gap is None else f' with gap >= {cal.min_gap:g}'}; radius: {radius}"
    )
    return 0


def _check(args: argparse.Namespace) -> int:
    from mbds_formal.models.check import coverage
    from mbds_formal.models.files import load_model

    lm = load_model(args.model)
    brake = not args.no_brake
    cal = lm.calibration
    c = coverage(
        lm,
        args.env,
        args.agents,
        args.transitions,
        seed=args.seed,
        brake=brake,
        episode_steps=args.episode_steps,
        progress=not args.quiet,
    )
    population = "all transitions"
    if cal.min_gap is not None:
        population = f"transitions with gap >= {cal.min_gap:g} ({c.n} of {c.transitions})"
        print(f"coverage of all {c.transitions} transitions: {c.covered_all / c.transitions:.4f}")
    level = cal.level
    print(
        f"{args.model}: {lm.meta.get('task')} {'with' if brake else 'without'} the brake, "
        f"trained on N = {lm.meta.get('agents')}; checked on N = {args.agents}, seed {c.seed}"
    )
    print(f"population: {population}")
    print(
        f"coverage: {c.rate:.4f} ({c.k}/{c.n}) vs stated {level:.4f} (delta {cal.delta:g}); "
        f"95% Clopper-Pearson interval [{c.ci_low:.4f}, {c.ci_high:.4f}]"
    )
    print(f"per-transition violation rate: {c.violation_rate:.4f} (delta {cal.delta:g})")
    if not c.passed:
        print(f"FAIL: coverage is significantly below {level:.4f} (upper bound {c.ci_high:.4f})")
        return 1
    print(f"PASS: coverage is not significantly below {level:.4f} (upper bound {c.ci_high:.4f})")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.model_command == "collect":
        return _collect(args)
    if args.model_command == "train":
        return _train(args)
    return _check(args)
