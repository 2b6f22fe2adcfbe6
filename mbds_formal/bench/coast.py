"""``mbds bench coast``: the coasting fallback without the brake, before and after the two
changes that made it usable, side by side in one run.

Dynamic shielding with the terminal condition (``k = 2``, ``duration = 1``,
``terminal=True``) on ``spread_v0`` *without* the brake (mpe2's standard task), from
mpe2's own starts in ``[-1, 1]^2``, 25 steps per episode, proposals random or
adversarial (:mod:`mbds_formal.marl.particle_loop`). Three configurations:

- ``uniform, safe starts``: one velocity cell ``(0, h_v]`` (``rest_cells=1``) and starts
  that are only safe (the code before 2026-12-23);
- ``halving, safe starts``: six cells halving toward rest in ``(0, h_v]``, starts safe;
- ``halving, savable starts``: the default now
  (:meth:`~mbds_formal.envs.particle_abstraction.ParticleAbstraction.savable` starts).

and, for the default, the plain k-step game (no terminal condition). With a world model
(``--model FILE``, :mod:`mbds_formal.models`), the same fallback over the *learned*
abstraction (``+mbds``'s shield), from the same savable starts. Per row: the
episodes in which some group found no safe joint action and *coasted* (the fallback;
the plain game instead stops the episode there), the group decisions that coasted,
the replaced proposals, the collisions by mpe2's physics, the start redraws and the
shield's time per env step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["CONFIGS", "CoastRow", "run_coast_bench", "format_markdown"]

CONFIGS = (
    ("uniform, safe starts", 1, False),
    ("halving, safe starts", 6, False),
    ("halving, savable starts", 6, True),
)
"""``(name, rest_cells, savable starts)``."""
K = 2
STEPS = 25


@dataclass
class CoastRow:
    config: str
    scheme: str
    proposals: str
    n: int
    episodes: int = 0
    episodes_coasting: int = 0
    coasted: int = 0
    stopped: int = 0
    interventions: int = 0
    collisions: int = 0
    redraws: int = 0
    steps: int = 0
    seconds: float = 0.0

    @property
    def ms_per_step(self) -> float:
        return 1000.0 * self.seconds / max(self.steps, 1)


def _env(n: int, rest_cells: int, savable: bool, model: Any = None) -> Any:
    from mbds_formal.envs import spread_v0

    env = spread_v0.parallel_env(N=n, brake=False, max_cycles=STEPS, rest_cells=rest_cells)
    if not savable:  # the starts of the code before: safe only
        start = env.start_abstraction
        start.savable = start.is_safe  # type: ignore[method-assign]
    if model is not None:
        from mbds_formal.models.abstraction import attach_model

        attach_model(env, model)
    return env


def run_coast_bench(
    agents: tuple[int, ...] = (4, 6, 8),
    *,
    episodes: int = 10,
    proposals: tuple[str, ...] = ("random", "adversarial"),
    seed: int = 0,
    on_row: Any = None,
    model: Any = None,
    model_name: str = "model",
) -> list[CoastRow]:
    """Run every configuration, proposal kind and ``N`` (module docstring), episodes with
    seeds ``seed .. seed + episodes - 1``; with ``model`` (a loaded world model) also the
    learned abstraction's rows."""
    from mbds_formal.marl.particle_loop import ParticleRun, make_particle_proposer, particle_loop
    from mbds_formal.shields.dynamic import DynamicShielding

    rows: list[CoastRow] = []
    plan: list[tuple[tuple[str, int, bool], str, Any]] = [(c, "fallback", None) for c in CONFIGS]
    plan.append((CONFIGS[-1], "plain game", None))
    if model is not None:
        plan.append(((f"learned ({model_name}), savable starts", 6, True), "fallback", model))
    total = len(plan) * len(proposals) * len(agents)
    for (name, rest, savable), scheme, lm in plan:
        for prop in proposals:
            for n in agents:
                env = _env(n, rest, savable, lm)
                row = CoastRow(config=name, scheme=scheme, proposals=prop, n=n)
                run = ParticleRun()
                for s in range(seed, seed + episodes):
                    sh = DynamicShielding(
                        env.abstraction, K, duration=1, terminal=scheme == "fallback"
                    )
                    before = env.resamples
                    proposer = make_particle_proposer(prop)
                    particle_loop(env, sh, proposer, steps=STEPS, seed=s, run=run)
                    row.redraws += env.resamples - before
                    row.coasted += sh.fallbacks
                    row.episodes_coasting += sh.fallbacks > 0
                    if run.error is not None:
                        row.stopped += 1
                        run.error = None
                    row.episodes += 1
                row.interventions = run.interventions
                row.collisions = run.collisions
                row.steps = run.steps
                row.seconds = run.shield_seconds
                rows.append(row)
                if on_row is not None:
                    on_row(row, len(rows), total)
    return rows


def format_markdown(rows: list[CoastRow], *, episodes: int, seconds: float, model: str = "") -> str:
    """The table (``model``: the ``--model`` argument as given, for the command line)."""
    model = f" --model {model}" if model else ""
    lines = [
        f"`mbds bench coast --episodes {episodes}{model}` ({seconds:.0f} s): dynamic shielding, "
        f"k = {K}, duration 1, on `spread_v0` without the brake, mpe2's starts, {STEPS} "
        "steps per episode, seeds 0.. (module docstring of `mbds_formal.bench.coast`). "
        "*Coasting episodes*: episodes in which some group had no safe joint action and "
        "coasted (the fallback); *stopped*: the plain game's episodes that reached a state "
        "with no safe joint action (the run ends there). Collisions by mpe2's physics.",
        "",
        "| velocity cells, starts | scheme | proposals | N | episodes coasting | group "
        "decisions coasted | episodes stopped | replaced proposals | collisions | start "
        "redraws | ms per step |",
        "|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.config} | {r.scheme} | {r.proposals} | {r.n} | {r.episodes_coasting} of "
            f"{r.episodes} | {r.coasted} | {r.stopped} of {r.episodes} | {r.interventions} "
            f"| {r.collisions} | {r.redraws} | {r.ms_per_step:.2f} |"
        )
    return "\n".join(lines) + "\n"
