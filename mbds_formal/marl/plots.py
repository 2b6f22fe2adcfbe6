"""Figures of the gridworld experiment: the paper's three panels, as PNG bytes.

1. *max reward*: the best episode return so far (the paper's "max reward agents
   obtained during learning");
2. *collisions*: collisions accumulated during learning;
3. *min steps*: the fewest steps so far of an episode in which every agent
   reached its goal (blank until the first such episode).

Each line is the mean over seeds with a band of one standard deviation over the
seeds; the y axes are labelled, the title names the map, the methods and the
number of seeds, and a caption under the panels says which curves are running
bests and which cumulative. Matplotlib runs with the non-interactive Agg backend.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Protocol

import numpy as np

__all__ = ["curves", "learning_figure", "learning_plot"]


class _Episode(Protocol):
    """What a figure reads of an episode (:class:`mbds_formal.marl.results.EpisodeRecord`)."""

    @property
    def ret(self) -> float: ...
    @property
    def collisions(self) -> int: ...
    @property
    def steps(self) -> int: ...
    @property
    def arrived(self) -> bool: ...


class _Config(Protocol):
    @property
    def method(self) -> str: ...


class PlottedRun(Protocol):
    """What a figure reads of a run (:class:`mbds_formal.marl.results.RunResult`): its
    method and its episodes. A protocol, so that this module imports nothing of the
    experiment and :mod:`mbds_formal.marl.results` may import it to draw the figures."""

    @property
    def config(self) -> _Config: ...
    @property
    def episodes(self) -> Sequence[_Episode]: ...


_COLORS = {
    "cq": "tab:gray",
    "cq+fs": "tab:orange",
    "cq+ds": "tab:blue",
    "cq+cs": "tab:green",
    "iql": "tab:brown",
    "iql+fs": "tab:pink",
    "iql+ds": "tab:cyan",
    "iql+cs": "tab:olive",
}


def curves(run: PlottedRun) -> dict[str, np.ndarray]:
    """The three per-episode curves of one run (``max_return``, ``collisions``, ``min_steps``)."""
    ret = np.array([e.ret for e in run.episodes], dtype=float)
    col = np.array([e.collisions for e in run.episodes], dtype=float)
    steps = np.array([e.steps if e.arrived else np.inf for e in run.episodes], dtype=float)
    best = np.minimum.accumulate(steps) if steps.size else steps
    best[np.isinf(best)] = np.nan
    return {
        "max_return": np.maximum.accumulate(ret) if ret.size else ret,
        "collisions": np.cumsum(col),
        "min_steps": best,
    }


def learning_figure(results: Sequence[PlottedRun], title: str) -> bytes:
    """The three panels for the runs of one map (grouped by method), as PNG bytes."""
    import matplotlib.pyplot as plt

    fig = learning_plot(results, title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def learning_plot(results: Sequence[PlottedRun], title: str):  # noqa: ANN201 - a Figure
    """The Matplotlib figure of :func:`learning_figure` (close it with ``plt.close``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods: dict[str, list[PlottedRun]] = {}
    for r in results:
        methods.setdefault(r.config.method, []).append(r)
    panels = (  # (curve, panel title, y label)
        ("max_return", "max reward (running best)", "best episode return so far"),
        ("collisions", "collisions during learning (cumulative)", "collisions so far"),
        ("min_steps", "min steps to goals (running best)", "fewest steps so far"),
    )
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    for method, rs in methods.items():
        cs = [curves(r) for r in rs]
        n = min(len(c["collisions"]) for c in cs)
        if n == 0:
            continue
        x = np.arange(1, n + 1)
        for ax, (key, _, _) in zip(axes, panels, strict=True):
            ys = np.vstack([c[key][:n] for c in cs])
            with np.errstate(invalid="ignore"):
                valid = ~np.isnan(ys)
                cnt = valid.sum(axis=0)
                mean = np.where(cnt > 0, np.nansum(ys, axis=0) / np.maximum(cnt, 1), np.nan)
                dev = np.sqrt(
                    np.where(
                        cnt > 0,
                        np.nansum((ys - mean) ** 2, axis=0) / np.maximum(cnt, 1),
                        np.nan,
                    )
                )
            color = _COLORS.get(method)
            style = "--" if method.endswith("+cs") else "-"  # CS often coincides with DS
            ax.plot(x, mean, style, label=method.upper(), color=color, lw=1.5)
            ax.fill_between(x, mean - dev, mean + dev, color=color, alpha=0.15, lw=0)
    for ax, (_, name, ylabel) in zip(axes, panels, strict=True):
        ax.set_title(name)
        ax.set_xlabel("episode of joint learning")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    seeds = sorted({len(rs) for rs in methods.values()})
    if len(seeds) == 1:
        per = f"{seeds[0]} seed{'s' if seeds[0] != 1 else ''}"
    else:  # methods with different numbers of seeds (or no runs at all)
        per = ", ".join(f"{m.upper()} {len(rs)}" for m, rs in methods.items()) + " seeds"
    fig.suptitle(f"{title}: {', '.join(m.upper() for m in methods)}; {per} per method")
    fig.text(
        0.5,
        0.01,
        "Lines: mean over seeds; bands: ±1 standard deviation over seeds.\nMax reward and "
        "min steps are the best up to each episode (min steps is blank until every agent "
        "arrived in one episode); collisions are summed from the first episode.",
        ha="center",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return fig
