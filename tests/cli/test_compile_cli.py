"""``mbds compile``: formats, statistics, and the one-line error contract."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mbds_formal.cli import main
from tests.conftest import REPO

SPECS = sorted((REPO / "specs").glob("*.ltl"))


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_hoa_default_is_spot_monitor(capsys):
    code, out, err = run(capsys, "compile", "-f", "G(a -> X b)")
    assert code == 0, err
    assert out.startswith("HOA: v1")
    assert "acc-name: all" in out and "Acceptance: 0 t" in out
    assert "deterministic" in out and out.rstrip().endswith("--END--")


def test_dot_and_json(capsys, tmp_path):
    code, out, _ = run(capsys, "compile", "-f", "G a", "--dot")
    assert code == 0 and out.lstrip().startswith("digraph")
    target = tmp_path / "a.json"
    code, out, _ = run(capsys, "compile", "-f", "a W b", "--json", "-o", str(target))
    assert code == 0 and out == ""
    data = json.loads(target.read_text())
    assert data["format"] == "mbds-safety-automaton" and data["version"] == 1


@pytest.mark.parametrize("spec", SPECS, ids=[p.name for p in SPECS])
def test_every_example_spec_compiles(capsys, spec):
    code, out, err = run(capsys, "compile", "--stats", str(spec))
    assert code == 0, err
    assert str(spec) in out


def test_stats_columns(capsys):
    code, out, _ = run(capsys, "compile", "--stats", "-f", "G(req -> F[0..3] ack)")
    assert code == 0
    header, row = out.strip().splitlines()
    assert header.split() == ["formula", "states", "edges", "seconds"]
    # G(req -> F[0..3] ack): waiting 0..3 steps since the oldest open request, plus the sink.
    assert int(row.split()[1]) == 5


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["-f", "G(a U b)"], "a U b"),
        (["-f", "G(a"], "<formula>:1:"),
        (["-f", "a &"], "<formula>:1:"),
        ([], "nothing to compile"),
    ],
)
def test_errors_are_one_line_exit_2(capsys, argv, needle):
    code, out, err = run(capsys, "compile", *argv)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert needle in lines[0] and "Traceback" not in err


def test_no_half_written_output(capsys, tmp_path):
    target = tmp_path / "out.hoa"
    code, _, _ = run(capsys, "compile", "-f", "G a", "-f", "F b", "-o", str(target))
    assert code == 2
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_bad_spec_file_points_into_file(capsys, tmp_path):
    bad = tmp_path / "bad.ltl"
    bad.write_text("output x : 0..7\nguarantee g: G(x = 9)\n")
    code, _, err = run(capsys, "compile", str(bad))
    assert code == 2
    assert err.startswith(f"mbds: {bad}:2:")


def test_missing_file(capsys, tmp_path):
    code, _, err = run(capsys, "compile", str(tmp_path / "nope.ltl"))
    assert code == 2 and len(err.strip().splitlines()) == 1


def test_console_script_entry_point():
    proc = subprocess.run(
        [sys.executable, "-m", "mbds_formal.cli", "compile", "-f", "G(a"],
        capture_output=True,
        text=True,
        cwd=Path(REPO),
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr


def test_automaton_in_hoa_and_json(capsys, tmp_path):
    hoa, js = tmp_path / "a.hoa", tmp_path / "a.json"
    assert run(capsys, "compile", "-f", "G(a -> X b)", "-o", str(hoa))[0] == 0
    assert run(capsys, "compile", "-f", "G(a -> X b)", "--json", "-o", str(js))[0] == 0
    for path in (hoa, js):
        code, out, err = run(capsys, "compile", "-A", str(path), "--stats")
        assert code == 0, err
        assert out.splitlines()[1].split()[-3:-1] == ["3", "5"]
    # a monitor written by hand, with a redundant state: read and minimised
    hand = tmp_path / "hand.hoa"
    hand.write_text(
        'HOA: v1\nStates: 2\nStart: 0\nAP: 1 "a"\nacc-name: all\nAcceptance: 0 t\n'
        "--BODY--\nState: 0\n[0] 1\nState: 1\n[0] 0\n--END--\n"
    )
    code, out, _ = run(capsys, "compile", "-A", str(hand), "--stats")
    assert code == 0 and out.splitlines()[1].split()[-3] == "2"  # G a: one live state + sink


def test_malformed_automaton_is_one_positioned_line(capsys, tmp_path):
    bad = tmp_path / "bad.hoa"
    bad.write_text(
        'HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\nAcceptance: 0 t\n'
        "--BODY--\nState: 0\n[0 1] 0\n--END--\n"
    )
    code, out, err = run(capsys, "compile", "-A", str(bad))
    assert code == 2 and out == ""
    assert err.startswith(f"mbds: {bad}:8:4:") and len(err.strip().splitlines()) == 1
