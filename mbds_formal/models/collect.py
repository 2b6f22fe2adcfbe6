"""Random-action transitions from the real particle worlds, as ``.npz`` data sets.

:func:`collect` runs uniform random actions in our PettingZoo env
(:mod:`mbds_formal.envs.spread_v0` or :mod:`mbds_formal.envs.adversary_v0`, mpe2's
physics with the optional brake) and records, for every agent and every step, what the
world model learns (:mod:`mbds_formal.models.world`):

- ``v``: the agent's velocity at step ``t`` (``(M, 2)`` float64), read from the world
  state, not from the observations;
- ``a``: its action at ``t`` (``(M,)`` int64; ``0..4``, or ``0..5`` with the brake);
- ``dx``: ``x_{t+1} - x_t`` (``(M, 2)`` float64); mpe2 moves the position with the old
  velocity, so this is ``v_t * dt`` up to rounding;
- ``v_next``: the velocity at ``t + 1`` (``(M, 2)`` float64);
- ``gap``: the distance from the agent's centre to the nearest other agent's at ``t``,
  minus the collision distance (``(M,)`` float64; negative when the two overlap). mpe2's
  contact forces act on a transition only when ``gap`` is near 0 or below, so training
  and calibration can be restricted to contact-free transitions (``min_gap`` in
  :func:`mbds_formal.models.train.train`);
- ``episode``: the episode each sample comes from (``(M,)`` int64, from 0), so that the
  training, validation and calibration splits never share an episode;
- ``meta``: a JSON object as a 0-d string array: ``format``, ``version``, ``task``,
  ``agents``, ``brake``, ``seed``, ``episode_steps``, ``count`` and ``physics`` (the
  :class:`~mbds_formal.envs.particles.ParticlePhysics` fields).

Every agent is sampled, the adversary of simple adversary included: in both scenarios
all agents share one size, mass, acceleration and speed limit
(:meth:`ParticlePhysics.from_world` refuses anything else), so they obey one per-agent
model. Landmarks do not move and are not sampled.

Files are written atomically (:func:`mbds_formal.fileio.atomic_write`) and read with
``np.load(allow_pickle=False)``; :func:`load_dataset` checks the keys, dtypes, shapes,
finiteness and the action range, and raises :class:`~mbds_formal.errors.ModelError`
naming the file and what is wrong.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mbds_formal.errors import MbdsError, ModelError
from mbds_formal.fileio import atomic_write

__all__ = [
    "TASKS",
    "DATA_FORMAT",
    "Dataset",
    "collect",
    "load_dataset",
    "make_env",
    "physics_from_dict",
    "nearest_gap",
    "ProgressBar",
]

TASKS = ("spread", "adversary")
"""The particle worlds a model can be learned for."""

DATA_FORMAT = "mbds-transitions"
"""The ``format`` field of a data set's ``meta`` (version 1)."""

_ARRAYS: dict[str, tuple[type, int]] = {
    "v": (np.float64, 2),
    "a": (np.int64, 1),
    "dx": (np.float64, 2),
    "v_next": (np.float64, 2),
    "gap": (np.float64, 1),
    "episode": (np.int64, 1),
}
"""Array name -> (dtype, ndim); 2-d arrays are ``(M, 2)``, 1-d ``(M,)``."""


# ---------------------------------------------------------------- progress


class ProgressBar:
    """A progress bar on stderr: tqdm's when tqdm is installed, else one line rewritten in
    place (a new line per update when stderr is not a terminal, at most ~20 of them).

    Args:
        total: the number of units.
        desc: what is counted ("transitions", "epochs").
        enabled: ``False`` draws nothing.
    """

    def __init__(self, total: int, desc: str, enabled: bool = True) -> None:
        self.total = max(int(total), 1)
        self.desc = desc
        self.enabled = enabled
        self.done = 0
        self.t0 = time.perf_counter()
        self._tqdm: Any = None
        self._last = -1
        self.tty = sys.stderr.isatty()
        if enabled:
            try:
                from tqdm import tqdm  # optional: not a dependency
            except ImportError:
                pass
            else:
                self._tqdm = tqdm(total=self.total, desc=desc, unit="", leave=True)

    def update(self, n: int, note: str = "") -> None:
        """``n`` more units done (``note``: shown after the count)."""
        self.done = min(self.total, self.done + int(n))
        if not self.enabled:
            return
        if self._tqdm is not None:
            self._tqdm.update(n)
            if note:
                self._tqdm.set_postfix_str(note)
            return
        step = self.done * 20 // self.total
        if not self.tty and step == self._last and self.done < self.total:
            return
        self._last = step
        el = time.perf_counter() - self.t0
        text = f"mbds: {self.desc}: {self.done}/{self.total} ({el:.0f}s) {note}".rstrip()
        if self.tty:
            sys.stderr.write("\r\033[K" + text[:160])
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()

    def close(self) -> None:
        """End the bar (a new line on a terminal)."""
        if not self.enabled:
            return
        if self._tqdm is not None:
            self._tqdm.close()
        elif self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


# ---------------------------------------------------------------- the data set


@dataclass(frozen=True)
class Dataset:
    """Transitions of single agents (module docstring for the arrays).

    Attributes:
        v, a, dx, v_next, gap, episode: the arrays, all of length ``M``.
        meta: the JSON-able description (task, agents, brake, seed, physics, ...).
    """

    v: np.ndarray
    a: np.ndarray
    dx: np.ndarray
    v_next: np.ndarray
    gap: np.ndarray
    episode: np.ndarray
    meta: dict[str, Any]

    def __len__(self) -> int:
        return int(self.a.shape[0])

    @property
    def n_actions(self) -> int:
        """6 with the brake, else 5."""
        return 6 if self.meta["brake"] else 5

    @property
    def targets(self) -> np.ndarray:
        """``(M, 4)``: ``[dx, dy, vx_next, vy_next]``, what the model predicts."""
        return np.concatenate([self.dx, self.v_next], axis=1)

    def sha256(self) -> str:
        """SHA-256 of the content: every array's C-order bytes (in the order v, a, dx,
        v_next, gap, episode) and then the ``meta`` JSON with sorted keys. It does not
        depend on the ``.npz`` container (whose zip entries carry timestamps)."""
        h = hashlib.sha256()
        for name in _ARRAYS:
            h.update(np.ascontiguousarray(getattr(self, name)).tobytes())
        h.update(json.dumps(self.meta, sort_keys=True).encode("utf-8"))
        return h.hexdigest()

    def subset(self, index: np.ndarray) -> Dataset:
        """The samples at ``index`` (same meta, ``count`` updated)."""
        arrays = {name: getattr(self, name)[index] for name in _ARRAYS}
        return Dataset(**arrays, meta={**self.meta, "count": int(len(arrays["a"]))})

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` atomically (no pickles: numeric arrays and a 0-d string).

        Raises:
            ModelError: ``path`` is a folder.
            OSError: the file cannot be written (naming ``path``).
        """
        out = Path(path)
        if out.is_dir():
            raise ModelError("is a folder: give a file name for the data set", file=str(out))
        buf = io.BytesIO()
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        np.savez(buf, **arrays, meta=np.str_(json.dumps(self.meta, sort_keys=True)))
        atomic_write(buf.getvalue(), out)


def physics_from_dict(data: Mapping[str, Any], file: str) -> Any:
    """A :class:`~mbds_formal.envs.particles.ParticlePhysics` from its JSON object.

    Raises:
        ModelError: (naming ``file``) missing, unknown or mistyped fields.
    """
    from mbds_formal.envs.particles import ParticlePhysics

    names = {f.name for f in dataclasses.fields(ParticlePhysics)}
    if not isinstance(data, Mapping) or set(data) != names:
        got = sorted(data) if isinstance(data, Mapping) else type(data).__name__
        raise ModelError(f"'physics' must have the fields {sorted(names)}, not {got}", file=file)
    try:
        kw: dict[str, Any] = {}
        for k in names:
            x = data[k]
            if k == "collide":
                if not isinstance(x, bool):
                    raise TypeError(f"{k} is not a boolean")
                kw[k] = x
            elif k == "n_colliders":
                if isinstance(x, bool) or not isinstance(x, int):
                    raise TypeError(f"{k} is not an integer")
                kw[k] = x
            elif k == "max_speed" and x is None:
                kw[k] = None
            else:
                if isinstance(x, bool) or not isinstance(x, (int, float)):
                    raise TypeError(f"{k} is not a number")
                kw[k] = float(x)
        return ParticlePhysics(**kw)
    except TypeError as e:
        raise ModelError(f"malformed 'physics': {e}", file=file) from None


def _meta(raw: Any, file: str) -> dict[str, Any]:
    if not isinstance(raw, np.ndarray) or raw.shape != () or raw.dtype.kind != "U":
        raise ModelError("'meta' must be a 0-d string array holding a JSON object", file=file)
    try:
        meta = json.loads(str(raw))
    except json.JSONDecodeError as e:
        raise ModelError(f"'meta' is not JSON ({e.msg})", file=file) from None
    if not isinstance(meta, dict) or meta.get("format") != DATA_FORMAT:
        raise ModelError(f"'meta' is not a {DATA_FORMAT} description (no such format)", file=file)
    if meta.get("version") != 1:
        raise ModelError(
            f"data set version {meta.get('version')!r}: this code reads 1 (collect again)",
            file=file,
        )
    need = {"task", "agents", "brake", "seed", "episode_steps", "count", "physics"}
    missing = sorted(need - set(meta))
    if missing:
        raise ModelError(f"'meta' lacks {', '.join(missing)}", file=file)
    if meta["task"] not in TASKS:
        raise ModelError(f"unknown task {meta['task']!r} in 'meta'", file=file)
    if not isinstance(meta["brake"], bool):
        raise ModelError("'meta' brake must be true or false", file=file)
    for k in ("agents", "seed", "episode_steps", "count"):
        if isinstance(meta[k], bool) or not isinstance(meta[k], int):
            raise ModelError(f"'meta' {k} must be an integer", file=file)
    physics_from_dict(meta["physics"], file)
    return meta


def load_dataset(path: str | Path) -> Dataset:
    """Read a data set written by :meth:`Dataset.save` (``allow_pickle=False``).

    Raises:
        ModelError: (naming the file) not an ``.npz``, missing or extra keys, wrong
            dtypes or shapes, arrays of different lengths, no samples, values that are
            not finite, actions outside ``0..n_actions - 1``, a malformed ``meta``.
    """
    file = str(path)
    p = Path(path)
    if p.is_dir():
        raise ModelError("is a folder, not a data set (.npz)", file=file)
    if not p.is_file():
        raise ModelError("no such file (collect one: mbds model collect ... -o FILE)", file=file)
    try:
        with np.load(p, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    except MbdsError:
        raise
    except Exception as e:  # noqa: BLE001 (numpy/zipfile raise many kinds on a bad file)
        raise ModelError(
            f"not a readable .npz data set ({type(e).__name__}: {e})", file=file
        ) from None
    want = {*_ARRAYS, "meta"}
    if set(raw) != want:
        missing, extra = sorted(want - set(raw)), sorted(set(raw) - want)
        what = "; ".join(
            s
            for s in (
                f"missing {', '.join(missing)}" if missing else "",
                f"unexpected {', '.join(extra)}" if extra else "",
            )
            if s
        )
        raise ModelError(f"wrong arrays in the data set: {what}", file=file)
    meta = _meta(raw["meta"], file)
    m = raw["a"].shape[0] if raw["a"].ndim >= 1 else -1
    for name, (dtype, ndim) in _ARRAYS.items():
        x = raw[name]
        if x.dtype != dtype:
            raise ModelError(
                f"array {name!r} has dtype {x.dtype}, expected {np.dtype(dtype)}", file=file
            )
        shape = (m, 2) if ndim == 2 else (m,)
        if x.shape != shape or m < 1:
            raise ModelError(
                f"array {name!r} has shape {x.shape}, expected {shape} with M >= 1 "
                "(every array one row per sample)",
                file=file,
            )
        if dtype is np.float64 and not np.all(np.isfinite(x)):
            bad = int(np.argmax(~np.isfinite(x).reshape(m, -1).all(axis=1)))
            raise ModelError(f"array {name!r} is not finite (row {bad})", file=file)
    n_act = 6 if meta["brake"] else 5
    a = raw["a"]
    if a.min() < 0 or a.max() >= n_act:
        bad = int(np.argmax((a < 0) | (a >= n_act)))
        raise ModelError(
            f"action {int(a[bad])} at row {bad} outside 0..{n_act - 1} "
            f"({'with' if meta['brake'] else 'without'} the brake)",
            file=file,
        )
    if raw["episode"].min() < 0:
        raise ModelError("negative episode numbers", file=file)
    if meta["count"] != m:
        raise ModelError(f"'meta' says {meta['count']} samples, the arrays hold {m}", file=file)
    return Dataset(**{k: raw[k] for k in _ARRAYS}, meta=meta)


# ---------------------------------------------------------------- collection


def make_env(task: str, agents: int, *, brake: bool, episode_steps: int = 25, **kw: Any) -> Any:
    """Our PettingZoo env for ``task`` (``spread`` or ``adversary``) with ``agents`` agents.

    Raises:
        ModelError: an unknown task.
        ExperimentError: a bad number of agents or keyword (from the env).
    """
    if task not in TASKS:
        raise ModelError(f"unknown env {task!r}: expected one of {', '.join(TASKS)}")
    from mbds_formal.envs import adversary_v0, spread_v0

    make = spread_v0.parallel_env if task == "spread" else adversary_v0.parallel_env
    # as the deep loop's envs: mpe2's spawn square rarely gives 8 or more agents a safe
    # start in 100 draws (the env's default), so allow as many redraws as training does
    kw.setdefault("max_resamples", 100_000)
    return make(N=agents, brake=brake, max_cycles=episode_steps, **kw)


def nearest_gap(pos: np.ndarray, min_distance: float) -> np.ndarray:
    """``(N,)``: each agent's distance to the nearest other agent minus ``min_distance``
    (``+inf`` for a lone agent)."""
    d = np.sqrt(np.sum(np.square(pos[:, None, :] - pos[None, :, :]), axis=-1))
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1) - min_distance


def rollouts(
    env: Any,
    transitions: int,
    rng: np.random.Generator,
    *,
    first_episode: int = 0,
    bar: ProgressBar | None = None,
) -> dict[str, np.ndarray]:
    """``transitions`` samples (module docstring) from uniform random actions in ``env``
    (already reset with its seed once), episode after episode; the last step's samples
    are cut to the exact count. Returns the arrays by name."""
    n = len(env.possible_agents)
    names = list(env.possible_agents)
    n_act = int(env.action_space(names[0]).n)
    steps = -(-int(transitions) // n)
    v = np.empty((steps, n, 2))
    dx = np.empty((steps, n, 2))
    v_next = np.empty((steps, n, 2))
    gap = np.empty((steps, n))
    acts = rng.integers(0, n_act, size=(steps, n), dtype=np.int64)
    episode = np.empty((steps, n), dtype=np.int64)
    ep = first_episode
    dmin = env.physics.min_distance
    every = max(1, steps // 200)
    for t in range(steps):
        if not env.agents:
            env.reset()
            ep += 1
        pos, vel = env.concrete_state()
        env.step(dict(zip(names, acts[t].tolist(), strict=True)))
        pos2, vel2 = env.concrete_state()
        v[t], dx[t], v_next[t] = vel, pos2 - pos, vel2
        gap[t] = nearest_gap(pos, dmin)
        episode[t] = ep
        if bar is not None and (t % every == every - 1 or t == steps - 1):
            done = (t + 1) * n - bar.done
            bar.update(min(done, int(transitions) - bar.done), f"episode {ep - first_episode + 1}")
    m = int(transitions)
    return {
        "v": v.reshape(-1, 2)[:m],
        "a": acts.reshape(-1)[:m],
        "dx": dx.reshape(-1, 2)[:m],
        "v_next": v_next.reshape(-1, 2)[:m],
        "gap": gap.reshape(-1)[:m],
        "episode": episode.reshape(-1)[:m],
    }


def collect(
    task: str,
    agents: int,
    transitions: int,
    *,
    brake: bool,
    seed: int,
    episode_steps: int = 25,
    progress: bool = False,
) -> Dataset:
    """``transitions`` single-agent samples from uniform random actions in the real env
    (module docstring): episodes of ``episode_steps`` steps from mpe2's start states
    (agents at rest, uniform in ``[-1, 1]^2``, redrawn until safe as
    :meth:`~mbds_formal.envs.particles.ParticleEnv.reset` does), one sample per agent
    per step. The env is reset with ``seed`` and the actions drawn from an independent
    stream of the same seed, so a seed gives the same data set.

    Raises:
        ModelError: an unknown task, ``transitions < 1`` or ``episode_steps < 1``.
        ExperimentError: ``agents < 2`` (from the env).
    """
    if isinstance(transitions, bool) or int(transitions) < 1:
        raise ModelError(f"the number of transitions must be >= 1, not {transitions}")
    if int(episode_steps) < 1:
        raise ModelError(f"episode_steps must be >= 1, not {episode_steps}")
    env = make_env(task, agents, brake=brake, episode_steps=int(episode_steps))
    seq = np.random.SeedSequence(int(seed))
    env_seed, act_seq = seq.generate_state(1)[0], seq.spawn(1)[0]
    env.reset(seed=int(env_seed))
    rng = np.random.default_rng(act_seq)
    bar = ProgressBar(int(transitions), "collect transitions", progress)
    try:
        arrays = rollouts(env, int(transitions), rng, bar=bar)
    finally:
        bar.close()
    meta = {
        "format": DATA_FORMAT,
        "version": 1,
        "task": task,
        "agents": int(agents),
        "brake": bool(brake),
        "seed": int(seed),
        "episode_steps": int(episode_steps),
        "count": int(transitions),
        "physics": dataclasses.asdict(env.physics),
    }
    return Dataset(**arrays, meta=meta)
