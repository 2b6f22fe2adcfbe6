"""Gridworld maps: the project's own map format, and the four benchmark maps.

A map file (``*.map``) is line oriented::

    # comment
    name ISR
    start 7,0 6,3 7,4 6,1      # optional: published starts of agents 0..n-1
    goal 6,3 7,0 6,1 9,3       # optional: their goals
    grid
    #.#.#.#.#                  # one row per line: '#' obstacle, '.' free
    .........

Coordinates are ``(row, col)``, row 0 at the top. The benchmark maps of Melo &
Veloso (2009) — ``ISR``, ``MIT``, ``Pentagon``, ``SUNY`` — ship in this
format inside the package (:func:`load_map` takes a name or a path).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TypeAlias

from mbds_formal.errors import FormatError

__all__ = ["Cell", "GridMap", "load_map", "parse_map", "map_spec_text", "BUILTIN_MAPS"]

Cell: TypeAlias = tuple[int, int]
"""A ``(row, col)`` cell."""

BUILTIN_MAPS = ("ISR", "MIT", "Pentagon", "SUNY")


@dataclass(frozen=True)
class GridMap:
    """A rectangular grid of free and obstacle cells, with optional published starts/goals."""

    name: str
    rows: int
    cols: int
    obstacles: frozenset[Cell]
    starts: tuple[Cell, ...] = ()
    goals: tuple[Cell, ...] = ()
    free_cells: tuple[Cell, ...] = field(init=False)

    def __post_init__(self) -> None:
        free = tuple(
            (r, c)
            for r in range(self.rows)
            for c in range(self.cols)
            if (r, c) not in self.obstacles
        )
        object.__setattr__(self, "free_cells", free)

    def is_free(self, cell: Cell) -> bool:
        """True when ``cell`` is on the map and not an obstacle."""
        r, c = cell
        return 0 <= r < self.rows and 0 <= c < self.cols and cell not in self.obstacles

    def to_text(self) -> str:
        """The map in the project's ``.map`` format (``parse_map`` reads it back)."""
        lines = [f"name {self.name}"]
        if self.starts:
            lines.append("start " + " ".join(f"{r},{c}" for r, c in self.starts))
        if self.goals:
            lines.append("goal " + " ".join(f"{r},{c}" for r, c in self.goals))
        lines.append("grid")
        for r in range(self.rows):
            lines.append(
                "".join("#" if (r, c) in self.obstacles else "." for c in range(self.cols))
            )
        return "\n".join(lines) + "\n"


def _cells(words: list[str], file: str, lineno: int, line: str) -> tuple[Cell, ...]:
    out = []
    for w in words:
        col = line.find(w) + 1
        try:
            r, c = (int(x) for x in w.split(","))
        except ValueError:
            raise FormatError(
                f"bad cell {w!r}: write row,col (e.g. 7,0)",
                file=file,
                line=lineno,
                column=col,
                source=line,
            ) from None
        out.append((r, c))
    return tuple(out)


def parse_map(text: str, file: str = "<map>") -> GridMap:
    """Parse a map in the ``.map`` format.

    Raises:
        FormatError: with ``file:line:col`` for any malformed line, a ragged grid,
            or a start/goal outside the free cells.
    """
    name = Path(file).stem
    starts: tuple[Cell, ...] = ()
    goals: tuple[Cell, ...] = ()
    grid: list[str] = []
    grid_line0 = 0
    in_grid = False
    positions: dict[str, tuple[int, str]] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].rstrip() if not in_grid else raw.rstrip()
        if not line.strip():
            continue
        if in_grid:
            bad = next((i for i, ch in enumerate(line) if ch not in "#."), None)
            if bad is not None:
                raise FormatError(
                    f"unexpected {line[bad]!r} in grid: use '#' for obstacles and '.' for free",
                    file=file,
                    line=lineno,
                    column=bad + 1,
                    source=raw,
                )
            if grid and len(line) != len(grid[0]):
                raise FormatError(
                    f"ragged grid: row has {len(line)} cells, the first row {len(grid[0])}",
                    file=file,
                    line=lineno,
                    column=len(line) + 1,
                    source=raw,
                )
            grid.append(line)
            continue
        key, _, rest = line.strip().partition(" ")
        if key == "name":
            name = rest.strip()
        elif key in ("start", "goal"):
            cells = _cells(rest.split(), file, lineno, raw)
            positions[key] = (lineno, raw)
            if key == "start":
                starts = cells
            else:
                goals = cells
        elif key == "grid":
            in_grid = True
            grid_line0 = lineno
        else:
            raise FormatError(
                f"unknown key {key!r}: expected name, start, goal or grid",
                file=file,
                line=lineno,
                column=raw.find(key) + 1,
                source=raw,
            )
    if not grid:
        raise FormatError(
            "no grid: add a 'grid' line followed by rows of '#' and '.'",
            file=file,
            line=grid_line0 or None,
        )
    obstacles = frozenset(
        (r, c) for r, row in enumerate(grid) for c, ch in enumerate(row) if ch == "#"
    )
    m = GridMap(name, len(grid), len(grid[0]), obstacles, starts, goals)
    for key, cells in (("start", starts), ("goal", goals)):
        for cell in cells:
            if not m.is_free(cell):
                lineno, raw = positions[key]
                raise FormatError(
                    f"{key} cell {cell} is not a free cell of the map",
                    file=file,
                    line=lineno,
                    column=raw.find(f"{cell[0]},{cell[1]}") + 1,
                    source=raw,
                )
    if starts and goals and len(starts) != len(goals):
        lineno, raw = positions["goal"]
        raise FormatError(
            f"{len(starts)} starts but {len(goals)} goals", file=file, line=lineno, column=1
        )
    return m


def load_map(name_or_path: str | Path) -> GridMap:
    """A builtin map by name (``ISR``, ``MIT``, ``Pentagon``, ``SUNY``) or a ``.map`` file.

    Builtin names are matched without regard to case (``isr`` is ``ISR``) when no
    file of that name exists.

    Raises:
        FormatError: the file is malformed or not UTF-8 text, or the name is neither
            builtin nor a file.
    """
    from mbds_formal.fileio import read_text

    s = str(name_or_path)
    p = Path(s)
    if s not in BUILTIN_MAPS and not p.is_file():
        s = next((b for b in BUILTIN_MAPS if b.lower() == s.lower()), s)
    if s in BUILTIN_MAPS:
        text = resources.files("mbds_formal.envs").joinpath("maps", f"{s}.map").read_text()
        return parse_map(text, file=f"{s}.map")
    if not p.is_file():
        raise FormatError(
            f"no map {s!r}: give one of {', '.join(BUILTIN_MAPS)} (any case) "
            "or a path to a .map file"
        )
    return parse_map(read_text(p, "a map file"), file=s)


def map_spec_text(grid: GridMap, n_agents: int) -> str:
    """A spec file stating no collision and no obstacle for ``n_agents`` on ``grid`` (the
    built-in gridworld spec, ``specs/gridworld/collision.ltl`` for any map)."""
    obstacles = sorted(r * grid.cols + c for r, c in grid.obstacles)
    lines = [
        f"# {grid.name}: {grid.rows} x {grid.cols} cells, cell = row * {grid.cols} + col",
        f"param N = {n_agents}",
        f"output pos[N] : 0..{grid.rows * grid.cols - 1}",
        "guarantee no_collision: forall i, j in 0..N-1, i < j: G pos[i] != pos[j]",
    ]
    if obstacles:
        wall = " & ".join(f"pos[i] != {o}" for o in obstacles)
        lines.append(f"guarantee no_obstacle: forall i in 0..N-1: G({wall})")
    return "\n".join(lines) + "\n"
