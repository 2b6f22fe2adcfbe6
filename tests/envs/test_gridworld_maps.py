"""The project's map files against the shared reference copies, and map parse errors."""

from __future__ import annotations

import re

import pytest

from mbds_formal.envs.gridworld_maps import BUILTIN_MAPS, load_map, parse_map
from mbds_formal.errors import FormatError

EXPECTED = {  # size and free-cell counts from the reference README
    "ISR": (10, 9, 43),
    "MIT": (7, 17, 59),
    "Pentagon": (9, 11, 52),
    "SUNY": (10, 23, 74),
}


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_builtin_map_matches_shared_copy(name, shared_data_dir):
    m = load_map(name)
    rows = [
        line.split()
        for line in (shared_data_dir / "gridworld" / f"{name}.txt").read_text().splitlines()
        if line.strip()
    ]
    assert (m.rows, m.cols) == (len(rows), len(rows[0]))
    ref = {(r, c) for r, row in enumerate(rows) for c, v in enumerate(row) if v == "1"}
    assert m.obstacles == ref
    assert (m.rows, m.cols, len(m.free_cells)) == EXPECTED[name]


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_builtin_starts_goals_match_readme(name, shared_data_dir):
    readme = (shared_data_dir / "gridworld" / "README.md").read_text()
    row = next(line for line in readme.splitlines() if line.startswith(f"| {name} |"))
    cells = [tuple(map(int, t)) for t in re.findall(r"\((\d+),(\d+)\)", row)]
    starts, goals = cells[:4], cells[4:]
    if name == "SUNY":  # the README documents the replacement of the obstacle start
        starts[3] = (7, 15)
    m = load_map(name)
    assert list(m.starts) == starts and list(m.goals) == goals
    assert all(m.is_free(c) for c in (*m.starts, *m.goals))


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
