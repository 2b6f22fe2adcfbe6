"""``mbds synth``, ``mbds inspect`` and ``mbds check``: outputs and exit codes."""

from __future__ import annotations

import json

from mbds_formal.cli import main
from mbds_formal.shields import files


def test_synth_inspect_check_central(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert (
        main(["synth", "builtin", "--map", "ISR", "--agents", "2", "--k", "2", "-o", str(out)]) == 0
    )
    assert "central shield" in capsys.readouterr().out
    assert main(["inspect", str(out), "--dot", str(tmp_path / "s.dot")]) == 0
    text = capsys.readouterr().out
    assert "machine 0: agents [0, 1]" in text and "per agent" in text
    assert (tmp_path / "s.dot").read_text().startswith("digraph")
    assert main(["check", str(out), "--depth", "3"]) == 0
    text = capsys.readouterr().out
    assert "answered safely" in text and "within 3 steps (not exhaustive" in text


def test_spec_that_does_not_fit_is_a_positioned_error(tmp_path, capsys):
    out = tmp_path / "s.json"
    spec = tmp_path / "c.ltl"
    spec.write_text("output pos[2] : 0..15\nguarantee G(pos[0] != pos[1])\n")
    assert (
        main(["synth", str(spec), "--map", "ISR", "--agents", "2", "--k", "1", "-o", str(out)]) == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{spec}:1:8:" in err[0] and "0..89" in err[0], err
    assert not out.exists()


def test_spec_that_fits_is_used(tmp_path):
    grid = tmp_path / "g.map"
    grid.write_text("grid\n....\n....\n")
    spec = tmp_path / "c.ltl"
    spec.write_text("output pos[2] : 0..7\nguarantee G(pos[0] != pos[1])\n")
    out = tmp_path / "s.json"
    assert (
        main(
            [
                "synth",
                str(spec),
                "--map",
                str(grid),
                "--agents",
                "2",
                "--k",
                "1",
                "--start",
                "0,0",
                "1,3",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    assert files.load(out).spec == str(spec)


def test_check_schemes_and_violation(tmp_path, capsys):
    for scheme in ("factored", "dynamic"):
        out = tmp_path / f"{scheme}.json"
        assert (
            main(
                [
                    "synth",
                    "builtin",
                    "--map",
                    "Pentagon",
                    "--agents",
                    "2",
                    "--k",
                    "2",
                    "--scheme",
                    scheme,
                    "-o",
                    str(out),
                ]
            )
            == 0
        )
        assert main(["check", str(out), "--depth", "1"]) == 0
        assert "no violation" in capsys.readouterr().out
    # tamper: in the start state, execute every proposal as (right, left): a collision
    grid = tmp_path / "line.map"
    grid.write_text("grid\n...\n")
    out = tmp_path / "c.json"
    assert (
        main(
            [
                "synth",
                "builtin",
                "--map",
                str(grid),
                "--agents",
                "2",
                "--k",
                "1",
                "--start",
                "0,0",
                "0,2",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    d = json.loads(out.read_text())
    d["machines"][0]["edges"] = [[0, 4 * 5 + 3, -1, list(range(25))]]  # (right, left)
    out.write_text(json.dumps(d))
    capsys.readouterr()
    assert main(["check", str(out)]) == 1
    text = capsys.readouterr().out
    assert "VIOLATION" in text and "executed [4, 3]" in text


def test_errors_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "mbds-shield", "version": 9}))
    assert main(["inspect", str(bad)]) == 2
    assert "unsupported version 9" in capsys.readouterr().err
    assert main(["check", str(tmp_path / "missing.json")]) == 2
    assert (
        main(
            [
                "synth",
                "builtin",
                "--map",
                "ISR",
                "--agents",
                "2",
                "--start",
                "0,0",
                "-o",
                str(tmp_path / "x.json"),
            ]
        )
        == 2
    )
    assert "start cells" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_shield_bench_smoke():
    from mbds_formal.bench import shields as bench

    report = bench.main(
        size=9,
        agents=(2,),
        steps=2,
        timeout=30,
        ks=(1,),
        group_sizes=(1, 2),
        schemes=("dynamic", "factored", "central"),
        query_agents=(2,),
    )
    assert "### Scaling" in report and "| dynamic | 2 |" in report
    assert "| central | 2 |" in report and "| factored | 2 |" in report
