"""``mbds simulate``: the trace format, exit codes, shield files, and bad input."""

from __future__ import annotations

import json

import pytest

from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
from mbds_formal.envs.gridworld_maps import load_map
from tests.cli.helpers import lines, run
from tests.conftest import REPO

LIBRARY = sorted((REPO / "specs" / "gridworld").glob("*.ltl"))
ISR = load_map("ISR")
ROOM_MAP = "name room\nstart 0,0 2,3\ngoal 0,3 2,0\ngrid\n....\n.#..\n....\n"


def test_trace_format(capsys, tmp_path):
    trace = tmp_path / "out.jsonl"
    code, out, err = run(
        capsys, "simulate", "builtin", "--agents", 3, "--steps", 25, "--seed", 1, "--trace", trace
    )
    assert code == 0, err
    assert out.startswith("no violation in 25 steps") and str(trace) in out
    recs = lines(trace)
    assert [r["t"] for r in recs] == list(range(26))
    first = recs[0]
    assert first == {
        "t": 0,
        "state": {"pos0": 63, "pos1": 57, "pos2": 67},  # ISR's starts (7,0) (6,3) (7,4)
        "proposed": [],
        "executed": [],
        "replaced": [],
        "violations": [],
    }
    ab = GridworldAbstraction(ISR, 3)
    for prev, rec in zip(recs, recs[1:], strict=False):
        assert set(rec) == {"t", "state", "proposed", "executed", "replaced", "violations"}
        assert len(rec["proposed"]) == len(rec["executed"]) == len(rec["replaced"]) == 3
        assert all(isinstance(f, bool) for f in rec["replaced"])
        assert rec["replaced"] == [
            p != e for p, e in zip(rec["proposed"], rec["executed"], strict=True)
        ]
        # "state" is the state after the executed step
        cells = [ab.move(prev["state"][f"pos{i}"], a) for i, a in enumerate(rec["executed"])]
        assert rec["state"] == {f"pos{i}": c for i, c in enumerate(cells)}
        assert rec["violations"] == []
    assert not list(tmp_path.glob(".out.jsonl.*"))  # no temporary file left


def test_seeded_and_stdout(capsys, tmp_path):
    argv = ["simulate", REPO / "specs/gridworld/doorway_mutex.ltl", "--proposals", "adversarial"]
    argv += ["--agents", 2, "--steps", 30, "--seed", 4]
    code, out, err = run(capsys, *argv, "--trace", "-")
    assert code == 0, err
    assert "no violation in 30 steps" in err  # the verdict goes to stderr with --trace -
    recs = [json.loads(x) for x in out.splitlines()]
    assert len(recs) == 31
    trace = tmp_path / "t.jsonl"
    assert run(capsys, *argv, "--trace", trace)[0] == 0
    assert lines(trace) == recs


@pytest.mark.parametrize("spec", LIBRARY, ids=[p.stem for p in LIBRARY])
def test_library_no_shield_violates_shield_does_not(capsys, tmp_path, spec):
    trace = tmp_path / "t.jsonl"
    common = [spec, "--agents", 2, "--steps", 150, "--proposals", "adversarial", "--seed", 0]
    code, out, err = run(capsys, "simulate", *common, "--trace", trace, "--no-shield")
    assert code == 1, (out, err)
    recs = lines(trace)
    assert all(r["replaced"] == [False, False] for r in recs[1:])
    first = next(r for r in recs if r["violations"])
    # one line: file:line:col: t=T: name violated (...)
    assert len(out.splitlines()) == 1
    assert (
        out.startswith(f"{spec}:") and f": t={first['t']}: {first['violations'][0]} violated" in out
    )
    code, out, err = run(capsys, "simulate", *common, "--trace", trace, "--k", 3, "--duration", 1)
    assert code == 0, (out, err)
    assert all(r["violations"] == [] for r in lines(trace))


@pytest.mark.parametrize("scheme", ["dynamic", "factored"])
@pytest.mark.parametrize("spec", LIBRARY, ids=[p.stem for p in LIBRARY])
def test_library_other_schemes(capsys, tmp_path, spec, scheme):
    trace = tmp_path / "t.jsonl"
    argv = ["simulate", spec, "--scheme", scheme, "--k", 3, "--duration", 1, "--steps", 100]
    argv += ["--agents", 2]
    code, out, err = run(capsys, *argv, "--proposals", "adversarial", "--trace", trace)
    multi = spec.stem in ("doorway_mutex", "handover")
    if scheme == "factored" and multi:  # refused, positioned: the spec spans regions
        assert code == 2 and err.startswith(f"mbds: {spec}:") and "cannot place" in err
        assert not trace.exists()
        return
    assert code == 0, (out, err)
    assert all(r["violations"] == [] for r in lines(trace))


def test_random_no_shield_exit_1(capsys, tmp_path):
    trace = tmp_path / "t.jsonl"
    spec = REPO / "specs/gridworld/collision.ltl"
    argv = ["simulate", spec, "--agents", 2, "--steps", 300, "--trace", trace, "--no-shield"]
    code, out, _ = run(capsys, *argv)
    assert code == 1
    assert out.startswith(f"{spec}:11:11: t=") and "no_collision[0,1] violated" in out
    assert trace.exists()


def test_greedy_reaches_the_goals(capsys, tmp_path):
    room = tmp_path / "room.map"
    room.write_text(ROOM_MAP)
    trace = tmp_path / "t.jsonl"
    argv = ["simulate", "builtin", "--map", room, "--agents", 2, "--steps", 6]
    argv += ["--proposals", "greedy"]
    code, _, err = run(capsys, *argv, "--trace", trace)
    assert code == 0, err
    recs = lines(trace)
    assert recs[0]["state"] == {"pos0": 0, "pos1": 11}
    assert recs[-1]["state"] == {"pos0": 3, "pos1": 8}  # both on their goals, and stay
    assert recs[-1]["proposed"] == [0, 0]


def test_shield_error_is_recorded_and_stops(capsys, tmp_path):
    # a 1-step shield lets an agent into the dwell corridor where it is then trapped
    trace = tmp_path / "t.jsonl"
    argv = ["simulate", REPO / "specs/gridworld/bounded_dwell.ltl", "--proposals", "adversarial"]
    argv += ["--agents", 2]
    argv += ["--k", 1, "--duration", 1, "--steps", 200, "--seed", 0, "--trace", trace]
    code, out, err = run(capsys, *argv)
    recs = lines(trace)
    last = recs[-1]
    assert "error" in last and "no safe joint action" in last["error"]
    assert last["executed"] == last["proposed"] and len(recs) < 201
    assert all("error" not in r for r in recs[:-1])
    assert f"t={last['t']}: the shield has no safe action" in err
    assert code == (1 if any(r["violations"] for r in recs) else 0)


def test_shield_file(capsys, tmp_path):
    shield = tmp_path / "shield.json"
    code, _, err = run(
        capsys, "synth", "builtin", "--map", "ISR", "--agents", 2, "--k", 2, "-o", shield
    )
    assert code == 0, err
    trace = tmp_path / "t.jsonl"
    code, out, err = run(capsys, "simulate", shield, "--steps", 40, "--trace", trace)
    assert code == 0, err
    assert "central shield, k=2" in out and len(lines(trace)) == 41
    # options that agree with the file are fine; others are refused
    assert run(capsys, "simulate", shield, "--k", 2, "--map", "ISR", "--trace", trace)[0] == 0
    trace.unlink()
    code, out, err = run(capsys, "simulate", shield, "--k", 3, "--trace", trace)
    assert code == 2 and "--k 3 disagrees" in err and not trace.exists()
    # a file with a stored spec (every scheme carries one now): shield and monitor use it
    mutex = tmp_path / "dyn.json"
    spec = REPO / "specs/gridworld/doorway_mutex.ltl"
    argv = ["synth", spec, "--agents", 2, "--k", 3, "--scheme", "dynamic", "-o", mutex]
    code, _, err = run(capsys, *argv)
    assert code == 0, err
    code, out, err = run(
        capsys, "simulate", mutex, "--proposals", "adversarial", "--steps", 80, "--trace", trace
    )
    assert code == 0, err
    assert "dynamic shield, k=3, 1 obligation(s)" in out
    assert any(any(r["replaced"]) for r in lines(trace))
    # the same proposals unshielded violate the stored spec
    code, out, _ = run(
        capsys,
        "simulate",
        mutex,
        "--proposals",
        "adversarial",
        "--steps",
        80,
        "--trace",
        trace,
        "--no-shield",
    )
    assert code == 1 and "corridor_mutex[0,1] violated" in out
    # a file whose spec field names a spec file but stores no text (older files)
    doc = json.loads(shield.read_text())
    doc["spec"] = str(REPO / "specs/gridworld/doorway_mutex.ltl")
    doc.pop("spec_text", None)
    with_spec = tmp_path / "mutex.json"
    with_spec.write_text(json.dumps(doc))
    code, out, err = run(
        capsys, "simulate", with_spec, "--proposals", "adversarial", "--steps", 60, "--trace", trace
    )
    assert code == 0, err
    assert "1 obligation(s)" in out


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["nope.ltl"], "nope.ltl: no such spec file"),
        (["specs/gridworld/collision.ltl", "--map", "MIT"], "collision.ltl:"),  # domain
        (["builtin", "--steps", "-1"], "--steps must be >= 0"),
        (["builtin", "--agents", "0"], "--agents must be >= 1"),
        (["builtin", "--k", "0"], "--k must be >= 1"),
        (["builtin", "--proposals", "lazy"], "invalid choice"),
        (["specs/collision.ltl"], "specs/collision.ltl:"),  # written for a 4x4 grid
    ],
)
def test_bad_input_exit_2_no_file(capsys, tmp_path, argv, needle):
    trace = tmp_path / "t.jsonl"
    argv = [str(REPO / a) if a.startswith("specs/") else a for a in argv]
    code, out, err = run(capsys, "simulate", *argv, "--trace", trace)
    assert code == 2
    assert needle in err and len(err.strip().splitlines()) == 1, err
    assert not trace.exists() and list(tmp_path.iterdir()) == []


def test_missing_trace_folder_exit_2(capsys, tmp_path):
    code, _, err = run(capsys, "simulate", "builtin", "--trace", tmp_path / "no" / "t.jsonl")
    assert code == 2 and err == f"mbds: {tmp_path / 'no'}: no such folder for the trace\n"


def test_bad_shield_file_exit_2(capsys, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something else"}')
    trace = tmp_path / "t.jsonl"
    code, _, err = run(capsys, "simulate", bad, "--trace", trace)
    assert code == 2 and "bad.json" in err and not trace.exists()
