"""The project's map files against the published maps (and the workspace's reference copies
where they are there), and map parse errors."""

from __future__ import annotations

import re

import pytest

from mbds_formal.envs.gridworld_maps import BUILTIN_MAPS, load_map, parse_map
from mbds_formal.errors import FormatError
from tests.conftest import shared_data

EXPECTED = {  # size, free cells, starts and goals of the reference README (Melo & Veloso)
    "ISR": ((10, 9, 43), "(7,0) (6,3) (7,4) (6,1)", "(6,3) (7,0) (6,1) (9,3)"),
    "MIT": ((7, 17, 59), "(3,0) (3,16) (6,6) (0,12)", "(3,16) (3,0) (0,12) (6,6)"),
    "Pentagon": ((9, 11, 52), "(3,7) (4,10) (6,5) (3,5)", "(4,10) (3,7) (3,5) (6,5)"),
    # SUNY's published start (7,14) of agent 3 is an obstacle: the nearest free cell
    "SUNY": ((10, 23, 74), "(3,22) (8,17) (5,19) (7,15)", "(8,17) (3,22) (6,11) (5,19)"),
}


def _cells(text: str) -> list[tuple[int, int]]:
    return [(int(r), int(c)) for r, c in re.findall(r"\((\d+),(\d+)\)", text)]


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_builtin_map_is_the_published_one(name):
    """Size, free cells, starts and goals as published; where the workspace's reference
    copy is there (``../shared/data/gridworld``, absent in a user's clone), the obstacle
    grid and its README are compared with it too."""
    m = load_map(name)
    size, starts, goals = EXPECTED[name]
    assert (m.rows, m.cols, len(m.free_cells)) == size
    assert list(m.starts) == _cells(starts) and list(m.goals) == _cells(goals)
    assert all(m.is_free(c) for c in (*m.starts, *m.goals))
    ref = shared_data() / "gridworld"
    if not ref.is_dir():
        return
    rows = [line.split() for line in (ref / f"{name}.txt").read_text().splitlines() if line.strip()]
    assert (m.rows, m.cols) == (len(rows), len(rows[0]))
    assert m.obstacles == {
        (r, c) for r, row in enumerate(rows) for c, v in enumerate(row) if v == "1"
    }
    readme = (ref / "README.md").read_text()
    row = next(line for line in readme.splitlines() if line.startswith(f"| {name} |"))
    published = _cells(row)
    if name == "SUNY":  # the README documents the replacement of the obstacle start
        published[3] = (7, 15)
    assert published == _cells(starts) + _cells(goals)


def test_round_trip():
    m = load_map("ISR")
    assert parse_map(m.to_text(), file="x.map") == m


@pytest.mark.parametrize(
    "text, line, col, what",
    [
        ("grid\n..\n.x\n", 3, 2, "unexpected 'x'"),
        ("grid\n..\n...\n", 3, 4, "ragged"),
        ("nme a\ngrid\n..\n", 1, 1, "unknown key"),
        ("start 0;1\ngrid\n..\n", 1, 7, "bad cell"),
        ("start 0,0\ngrid\n#.\n", 1, 7, "not a free cell"),
    ],
)
def test_errors_have_positions(text, line, col, what):
    with pytest.raises(FormatError) as e:
        parse_map(text, file="bad.map")
    assert (e.value.file, e.value.line, e.value.column) == ("bad.map", line, col)
    assert what in e.value.message


def test_unknown_map_name():
    with pytest.raises(FormatError, match="ISR, MIT, Pentagon, SUNY"):
        load_map("Nowhere")


def test_builtin_map_names_are_case_insensitive(tmp_path, monkeypatch):
    assert load_map("isr").name == "ISR" and load_map("PENTAGON").name == "Pentagon"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "isr").write_bytes(b"\xff\xfe binary")  # a file of that name wins
    with pytest.raises(FormatError, match="UTF-8"):
        load_map("isr")
