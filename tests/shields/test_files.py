"""Shield files and their Mealy machines: round trips (JSON, npz), validation errors,
joint-action codes, DOT, and the independent check."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mbds_formal.envs.gridworld_maps import parse_map
from mbds_formal.errors import FormatError
from mbds_formal.shields import files, mealy, schemes

GRID = parse_map("name tiny\ngrid\n....\n.#..\n....\n")


@pytest.fixture(scope="module")
def central():
    return schemes.synthesize(GRID, 2, 2, "central", [(0, 0), (0, 2)])


def test_codes():
    assert mealy.encode_action((1, 0, 4)) == 29
    assert mealy.decode_action(29, 3) == (1, 0, 4)


def test_json_round_trip_and_check(central, tmp_path):
    p = tmp_path / "s.json"
    files.save(central, p)
    back = files.load(p)
    assert back.machines[0].states == central.machines[0].states
    assert back.machines[0].edges == central.machines[0].edges
    assert (back.grid.to_text(), back.agents, back.k, back.scheme) == (
        GRID.to_text(),
        2,
        2,
        "central",
    )
    assert mealy.verify_machine(back, back.machines[0]) is None
    total, per = back.machines[0].changed()
    assert total > 0 and len(per) == 2


def test_npz_round_trip(central, tmp_path):
    p = tmp_path / "s.npz"
    files.save(central, p)
    back = files.load(p)
    assert back.machines[0].edges == central.machines[0].edges
    with np.load(p, allow_pickle=False) as z:
        assert "header" in z.files
    # an object array would need pickle: refused as a format error
    bad = tmp_path / "bad.npz"
    np.savez(bad, header=np.array([{"x": 1}], dtype=object))
    with pytest.raises(FormatError):
        files.load(bad)


def _doc(central):
    return json.loads(files.dump_json(central))


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(version=2), "unsupported version 2"),
        (lambda d: d.update(format="other"), "expected 'mbds-shield'"),
        (lambda d: d.pop("k"), "missing field 'k'"),
        (lambda d: d.update(agents="2"), r"\$.agents: expected int"),
        (lambda d: d.update(terminal=1), r"\$.terminal: expected bool"),
        (lambda d: d.update(scheme="magic"), "expected one of central"),
        (lambda d: d.update(start=[[0, 0]]), "1 cells for 2 agents"),
        (lambda d: d.update(start=[[1, 1], [0, 0]]), "not a free cell"),
        (lambda d: d["machines"][0].pop("edges"), "missing field 'edges'"),
        (lambda d: d["machines"][0]["edges"].pop(), "inputs, expected 25"),
        (lambda d: d["machines"][0]["states"][0].__setitem__(0, 5), r"t in 0\.\.1"),
        (lambda d: d["machines"][0]["edges"][0].__setitem__(1, 99), "code outside"),
        (lambda d: d["map"].update(text="grid\n.x.\n"), "unexpected 'x'"),
    ],
)
def test_malformed_files(central, edit, message):
    d = _doc(central)
    edit(d)
    with pytest.raises(FormatError, match=message):
        files.loads(json.dumps(d), "s.json")


def test_not_json():
    with pytest.raises(FormatError, match="not JSON"):
        files.loads("{", "s.json")


def test_check_finds_a_tampered_output(central):
    d = _doc(central)
    # state 0: agents at (0,0), (0,2); make input (right, left) execute as-is -> collision
    bad = mealy.encode_action((4, 3))
    for e in d["machines"][0]["edges"]:
        if e[0] == 0 and bad in e[3]:
            e[3].remove(bad)
    d["machines"][0]["edges"].append([0, bad, -1, [bad]])
    sf = files.loads(json.dumps(d))
    trace = mealy.verify_machine(sf, sf.machines[0])
    assert trace is not None and "collision" in trace[-1]


def test_dot(central):
    dot = mealy.to_dot(central.machines[0], GRID.cols)
    assert dot.startswith("digraph shield {") and "t=0: (0,0) (0,2)" in dot


def test_scheme_files_have_one_machine_per_initial_group():
    fac = schemes.synthesize(GRID, 3, 1, "factored", [(0, 0), (0, 1), (2, 3)])
    assert [m.group for m in fac.machines] == [(0, 1), (2,)]
    assert fac.config == {"region_size": 3, "capacity": 2}
    dyn = schemes.synthesize(GRID, 2, 1, "dynamic", [(0, 0), (2, 3)], radius=2)
    assert [m.group for m in dyn.machines] == [(0,), (1,)]
    for sf in (fac, dyn):
        back = files.loads(files.dump_json(sf))
        assert all(mealy.verify_machine(back, m) is None for m in back.machines)


def test_central_machine_local_equals_global():
    """The built-in central machine (local game) equals the one from the global game."""
    from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
    from mbds_formal.shields.kstep import ShieldGame

    sf = schemes.synthesize(GRID, 2, 2, "central", [(0, 0), (2, 1)])
    ab = GridworldAbstraction(GRID, 2)
    sh = ShieldGame(ab).kstep(ab.abstract([(0, 0), (2, 1)]), 2)
    glob = mealy.enumerate_mealy(
        lambda t, cs: sh.allowed(t, tuple((c,) for c in cs)), ab, (0, 1), (0, 9), 2
    )
    assert sf.machines[0].states == glob.states and sf.machines[0].edges == glob.edges


def test_machines_past_max_states_are_refused():
    """The state guard: one state more than ``max_states`` is a ShieldError naming the
    limit; exactly enough states pass (the same machine, built again)."""
    from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
    from mbds_formal.errors import ShieldError
    from mbds_formal.shields.kstep import ShieldGame

    ab = GridworldAbstraction(GRID, 2)
    sh = ShieldGame(ab).kstep(ab.abstract([(0, 0), (2, 1)]), 2)

    def build(limit: int) -> mealy.MealyMachine:
        return mealy.enumerate_mealy(
            lambda t, cs: sh.allowed(t, tuple((c,) for c in cs)),
            ab,
            (0, 1),
            (0, 9),
            2,
            max_states=limit,
        )

    n = len(build(20_000).states)
    assert n > 1 and len(build(n).states) == n
    with pytest.raises(ShieldError, match=f"more than {n - 1} states: lower k"):
        build(n - 1)
