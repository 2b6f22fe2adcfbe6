"""``mbds bench mpe``: shields on the particle worlds, side by side in one run.

Per scheme (dynamic shielding, the CBF filter, no shield) and per number of agents
``N``: the scheme's time per env step (abstracting the world and its ``step``, as
:func:`~mbds_formal.marl.particle_loop.particle_loop` counts it), the agent-steps run,
the collisions by the env's own physics (pairs nearer than the radius sum after a
step), the episodes in which dynamic shielding found no safe joint action (that step
runs the proposal and ends the episode: :func:`~mbds_formal.marl.particle_loop.particle_loop`)
and the CBF filter's ``stuck`` count.

Setup (stated in the table's heading): ``spread_v0`` with the brake, default
resolutions (position 0.05, velocity 0.25, clearance 0.01), dynamic shielding with
``k = 2`` and ``duration = 1`` (a receding horizon), ``CBFFilter.for_env`` with its
defaults. Start states: mpe2 spawns the agents uniformly in ``[-1, 1]^2``; from
``N = 12`` on they do not fit there (no safe start state in 100 draws), so the bench
spawns them in ``[-s, s]^2`` with ``s = max(1, 0.18 sqrt(N (N - 1)))`` (1 at N = 4, 2.1
at 12, 8.7 at 48): about two pairs too close to start with are then expected per draw
at every ``N``, and the env redraws (``max_resamples = 2000``, counted). The agents are
sparse, as the linear-time target assumes. The frame's ``extent`` is 16 world units,
so that no agent leaves it within an episode.

:func:`rollout_figure` draws one adversarial rollout with and without the shield
(``mbds bench mpe --figure FILE``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mbds_formal.envs.particles import growing_spawn
from mbds_formal.errors import ExperimentError

__all__ = ["MPE_SCHEMES", "make_env", "make_scheme", "run_mpe_bench", "main"]

MPE_SCHEMES = ("dynamic", "dynamic-plain", "cbf", "none")
"""``dynamic``: dynamic shielding with the brake fallback (``terminal=True``, the default of
``mbds simulate --env``); ``dynamic-plain``: the paper's plain k-step game (no terminal
condition), which can reach a state with no safe action; ``cbf``; ``none``."""
K = 2
DURATION = 1
EXTENT = 16.0


def spawn_scale(n: int) -> float:
    """``s = max(1, 0.18 sqrt(N (N - 1)))`` (module docstring;
    :func:`~mbds_formal.envs.particles.growing_spawn`)."""
    return growing_spawn(n)


def make_env(n: int, *, max_cycles: int = 25) -> Any:
    """``spread_v0`` with ``N = n``, the brake, extent 16 and the spawn square of
    :func:`spawn_scale` (redrawn up to 2000 times)."""
    from mbds_formal.envs import spread_v0

    return spread_v0.parallel_env(
        N=n,
        brake=True,
        max_cycles=max_cycles,
        extent=EXTENT,
        max_resamples=2000,
        spawn_scale=spawn_scale(n),
    )


def cbf_available() -> bool:
    """Whether :class:`~mbds_formal.shields.cbf.CBFFilter` with ``for_env`` exists."""
    try:
        from mbds_formal.shields.cbf import CBFFilter
    except ImportError:
        return False
    return callable(getattr(CBFFilter, "for_env", None))


def make_scheme(name: str, env: Any) -> Any:
    """The scheme called ``name`` (:data:`MPE_SCHEMES`) for ``env`` (``None``: none).

    Raises:
        ExperimentError: an unknown scheme, or the CBF filter is not available.
    """
    if name == "dynamic":
        from mbds_formal.shields.dynamic import DynamicShielding

        return DynamicShielding(env.abstraction, K, duration=DURATION, terminal=True)
    if name == "dynamic-plain":
        from mbds_formal.shields.dynamic import DynamicShielding

        return DynamicShielding(env.abstraction, K, duration=DURATION, terminal=False)
    if name == "cbf":
        if not cbf_available():
            raise ExperimentError("the CBF filter (shields/cbf.py, CBFFilter.for_env) is missing")
        from mbds_formal.shields.cbf import CBFFilter

        return CBFFilter.for_env(env)
    if name == "none":
        return None
    raise ExperimentError(f"unknown scheme {name!r}: expected one of {', '.join(MPE_SCHEMES)}")


@dataclass
class Row:
    scheme: str
    proposals: str
    n: int
    episodes: int = 0
    steps: int = 0
    agent_steps: int = 0
    collisions: int = 0
    no_safe_action: int = 0
    stuck: int = 0
    interventions: int = 0
    shield_seconds: float = 0.0
    wall_seconds: float = 0.0

    @property
    def ms_per_step(self) -> float:
        return 1000.0 * self.shield_seconds / self.steps if self.steps else float("nan")


def run_row(scheme: str, n: int, proposals: str, *, episodes: int, steps: int, seed: int) -> Row:
    """One (scheme, N, proposals) cell: ``episodes`` episodes of ``steps`` steps, seeds
    ``seed, seed + 1, ...``; one env and one scheme for all of them (its caches live on)."""
    from mbds_formal.marl.particle_loop import ParticleRun, make_particle_proposer, particle_loop

    env = make_env(n, max_cycles=steps)
    sh = make_scheme(scheme, env)
    proposer = make_particle_proposer(proposals)
    row = Row(scheme, proposals, n)
    t0 = time.perf_counter()
    errors = [0]

    def trace(rec: dict[str, Any]) -> None:
        if "error" in rec:
            errors[0] += 1

    for e in range(episodes):
        run = particle_loop(env, sh, proposer, steps=steps, seed=seed + e, trace=trace, run=None)
        assert isinstance(run, ParticleRun)
        row.episodes += 1
        row.steps += run.steps
        row.agent_steps += run.agent_steps
        row.collisions += run.collisions
        row.interventions += run.interventions
        row.shield_seconds += run.shield_seconds
        if scheme == "cbf":
            row.stuck = int(run.counters.get("stuck", 0))  # cumulative over the filter's life
    row.no_safe_action = errors[0]
    row.wall_seconds = time.perf_counter() - t0
    return row


def run_mpe_bench(
    agents: tuple[int, ...] = (4, 8, 12, 24, 48),
    *,
    schemes: tuple[str, ...] = MPE_SCHEMES,
    proposals: tuple[str, ...] = ("random", "adversarial"),
    episodes: int = 40,
    steps: int = 25,
    adversarial_episodes: int = 8,
    seed: int = 0,
    agent_steps: int = 0,
    on_row: Callable[[Row, int, int], None] | None = None,
) -> tuple[list[Row], list[str]]:
    """Every (proposals, N, scheme) row; returns the rows and notes (a skipped column).

    ``agent_steps``: a random-proposals row runs at least ``ceil(agent_steps / (N steps))``
    episodes (at least ``episodes``), so every row reaches that many agent-steps."""
    notes = []
    if "cbf" in schemes and not cbf_available():
        schemes = tuple(s for s in schemes if s != "cbf")
        notes.append("the CBF column is skipped: shields/cbf.py has no CBFFilter.for_env")
    cells = [(p, n, s) for p in proposals for n in agents for s in schemes]
    rows: list[Row] = []
    for p, n, s in cells:
        eps = episodes if p == "random" else adversarial_episodes
        if p == "random" and agent_steps:
            eps = max(eps, math.ceil(agent_steps / (n * steps)))
        row = run_row(s, n, p, episodes=eps, steps=steps, seed=seed)
        rows.append(row)
        if on_row is not None:
            on_row(row, len(rows), len(cells))
    return rows, notes


def format_markdown(rows: list[Row], notes: list[str], *, seconds: float) -> str:
    head = (
        f"`spread_v0`, brake on, resolutions 0.05 / 0.25, clearance 0.01; dynamic: k = {K}, "
        f"duration = {DURATION}, with the brake fallback (terminal condition); dynamic-plain: "
        "the same without it (the paper's plain k-step game); CBF: `CBFFilter.for_env` "
        "defaults; agents spawned in "
        "[-s, s]^2, s = max(1, 0.18 sqrt(N(N-1))) (sparse). Shield ms/step: the scheme's time "
        "per env step (abstraction and `step`). Collisions: pairs nearer than the radius sum "
        "after a step (env physics). No safe action: episodes in which dynamic shielding found "
        "no safe joint action (that step ran the proposal and ended the episode, so those "
        "rows have fewer agent-steps). Stuck: agent-steps where the CBF filter had no "
        f"admissible action. One run, {seconds / 60:.1f} minutes."
    )
    lines = [head, ""]
    for n in notes:
        lines += [f"Note: {n}.", ""]
    lines += [
        "| proposals | scheme | N | episodes | agent-steps | shield ms/step | "
        "ms per agent-step | collisions | no safe action | stuck | interventions |",
        "|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        ms = "—" if r.scheme == "none" else f"{r.ms_per_step:.3f}"
        per = "—" if r.scheme == "none" else f"{r.ms_per_step / r.n:.4f}"
        nsa = str(r.no_safe_action) if r.scheme.startswith("dynamic") else "—"
        stuck = str(r.stuck) if r.scheme == "cbf" else "—"
        lines.append(
            f"| {r.proposals} | {r.scheme} | {r.n} | {r.episodes} | {r.agent_steps} | {ms} | "
            f"{per} | {r.collisions} | {nsa} | {stuck} | {r.interventions} |"
        )
    return "\n".join(lines) + "\n"


def main(**kw: Any) -> str:
    """Run the bench and return its Markdown table."""
    t0 = time.perf_counter()
    rows, notes = run_mpe_bench(**kw)
    return format_markdown(rows, notes, seconds=time.perf_counter() - t0)


# ---------------------------------------------------------------- the figure


def _rollout(n: int, shielded: bool, steps: int, seed: int) -> dict[str, Any]:
    """Positions per step, collisions, and (shielded) merge/split events of one
    adversarial rollout on plain ``spread_v0`` (spawn in ``[-1, 1]^2``)."""
    from mbds_formal.envs import spread_v0
    from mbds_formal.marl.particle_loop import make_particle_proposer, particle_loop

    env = spread_v0.parallel_env(N=n, brake=True, max_cycles=steps)
    sh = make_scheme("dynamic", env) if shielded else None
    recs: list[dict[str, Any]] = []
    particle_loop(
        env, sh, make_particle_proposer("adversarial"), steps=steps, seed=seed, trace=recs.append
    )
    pos = np.array([[[r["state"][f"x{i}"], r["state"][f"y{i}"]] for i in range(n)] for r in recs])
    events: list[tuple[str, int, tuple[int, ...]]] = []
    prev: list[tuple[int, ...]] | None = None
    for t, r in enumerate(recs):
        groups = [tuple(g) for g in r.get("groups", [])]
        if prev is not None and groups:
            owner = {a: g for g in prev for a in g}
            for g in groups:
                sources = {owner[a] for a in g if a in owner}
                if len(sources) > 1:
                    events.append(("merge", t, g))
                elif sources and len(next(iter(sources))) > len(g):
                    events.append(("split", t, g))
        if groups:
            prev = groups
    collided = [t for t, r in enumerate(recs) if r.get("collisions")]
    return {"pos": pos, "events": events, "collided": collided, "radius": env.physics.radius}


def rollout_figure(path: str, *, n: int = 4, steps: int = 25, seed: int = 0) -> dict[str, int]:
    """Draw one adversarial rollout without and with dynamic shielding, side by side, to
    ``path`` (PNG): trajectories, start (circle) and end (agent disc), collisions (red
    crosses), and on the shielded side the merges (triangles) and splits (squares) of
    shield groups, at the positions of the group's agents. Returns the counts drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [_rollout(n, False, steps, seed), _rollout(n, True, steps, seed)]
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.4), sharex=True, sharey=True)
    colors = plt.get_cmap("tab10")
    out: dict[str, int] = {}
    for ax, run, title in zip(axes, runs, ("no shield", "dynamic shielding (k = 2)"), strict=True):
        pos = run["pos"]
        for i in range(n):
            c = colors(i % 10)
            ax.plot(pos[:, i, 0], pos[:, i, 1], "-", color=c, lw=1.2, label=f"agent {i}")
            ax.plot(pos[0, i, 0], pos[0, i, 1], "o", mfc="none", color=c)
            ax.add_patch(plt.Circle(tuple(pos[-1, i]), run["radius"], color=c, alpha=0.25))
        for t in run["collided"]:
            ax.plot(pos[t, :, 0], pos[t, :, 1], "x", color="red", ms=6)
        for kind, t, g in run["events"]:
            mk = "^" if kind == "merge" else "s"
            ax.plot(pos[t, list(g), 0], pos[t, list(g), 1], mk, color="black", mfc="none", ms=8)
        merges = sum(1 for e in run["events"] if e[0] == "merge")
        splits = sum(1 for e in run["events"] if e[0] == "split")
        key = "shielded" if run is runs[1] else "unshielded"
        out[f"{key}_collision_steps"] = len(run["collided"])
        out[f"{key}_merges"], out[f"{key}_splits"] = merges, splits
        ax.set_title(
            f"{title}: {len(run['collided'])} steps with collisions, "
            f"{merges} merges, {splits} splits",
            fontsize=9,
        )
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(
        f"spread_v0, N = {n}, adversarial proposals (every agent at full thrust toward its "
        f"nearest neighbour), seed {seed}, {steps} steps\n"
        "o start, disc end, x collision, triangle merge, square split",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return out
