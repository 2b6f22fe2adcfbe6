"""Every reader a user can reach, fed malformed files through the CLI.

For each file format the toolkit reads (spec files, also as GR(1) games, HOA, our JSON automata,
slugsin, structuredslugs, shield files, experiment results) a valid file is mutated
at random (truncated, a byte replaced, a line dropped or duplicated, bytes
inserted) and handed to the command that reads it. The command either still
accepts the file (exit 0 or 1: a mutation can leave a valid file) or refuses it
with exit 2 and exactly one line on stderr; never a traceback, never an escaped
exception. Commands run in-process through :func:`mbds_formal.cli.main`, so an
escaped exception fails the test directly (a subprocess run of one case per
format checks the same through the installed entry point).
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mbds_formal.cli import main
from tests.conftest import REPO

SPEC = REPO / "specs" / "bounded_response.ltl"
HOA = REPO / "specs" / "req_ack_monitor.hoa"
STRUCTURED = REPO / "solvers" / "examples" / "arbiter.structuredslugs"
SLUGSIN = REPO / "solvers" / "corpus" / "genbuf_2.slugsin"
GR1_SPEC = REPO / "solvers" / "examples" / "bounded_response_arbiter.ltl"

#: 100 mutations per format (8 formats, about 800 CLI runs in-process).
MUTATIONS = settings(
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _mutate(data: bytes, draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["truncate", "replace", "drop", "dup", "insert", "empty"]))
    if kind == "empty" or not data:
        return b""
    i = draw(st.integers(0, len(data) - 1))
    if kind == "truncate":
        return data[:i]
    if kind == "replace":
        return data[:i] + bytes([draw(st.integers(0, 255))]) + data[i + 1 :]
    if kind == "insert":
        junk = draw(
            st.sampled_from([b"{", b"}", b"[", b"]", b'"', b":", b"\n", b"&", b"-1", b"\xff"])
        )
        return data[:i] + junk + data[i:]
    lines = data.split(b"\n")
    j = draw(st.integers(0, len(lines) - 1))
    if kind == "drop":
        del lines[j]
    else:
        lines.insert(j, lines[j])
    return b"\n".join(lines)


@st.composite
def mutations(draw: st.DrawFn, data: bytes) -> bytes:
    return _mutate(data, draw)


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    capsys.readouterr()
    code = main(argv)
    return code, capsys.readouterr().err


def _ok_or_one_line(code: int, err: str, file: Path) -> None:
    assert code in (0, 1, 2), (code, err)
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1, err
        assert "Traceback" not in err
        assert lines[0].startswith("mbds: "), lines[0]


# ------------------------------------------------------------------ valid inputs


@pytest.fixture(scope="module")
def json_automaton(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    out = tmp_path_factory.mktemp("aut") / "a.json"
    assert main(["compile", "--json", "-f", "G(req -> X(ack | X ack))", "-o", str(out)]) == 0
    return out.read_bytes()


@pytest.fixture(scope="module")
def shield_file(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    out = tmp_path_factory.mktemp("sh") / "s.json"
    argv = ["synth", "builtin", "--map", "ISR", "--agents", "2", "--k", "1", "-o", str(out)]
    assert main(argv) == 0
    return out.read_bytes()


# ------------------------------------------------------------------ the readers

READERS: dict[str, tuple[str, Callable[[Path], list[str]]]] = {
    "spec": (".ltl", lambda p: ["compile", "--stats", str(p)]),
    "hoa": (".hoa", lambda p: ["compile", "-A", str(p)]),
    "json-automaton": (".json", lambda p: ["compile", "-A", str(p)]),
    "slugsin": (".slugsin", lambda p: ["solve", str(p)]),
    "structuredslugs": (".structuredslugs", lambda p: ["solve", str(p)]),
    "gr1-spec": (".ltl", lambda p: ["solve", str(p)]),
    "shield": (".json", lambda p: ["inspect", str(p)]),
    "results": ("/results.json", lambda p: ["report", str(p.parent)]),
}


def _input_path(tmp_path: Path, suffix: str) -> Path:
    """``input<suffix>``, or for a results file ``input/results.json`` (a folder)."""
    if suffix.startswith("/"):
        (tmp_path / "input").mkdir(exist_ok=True)
        return tmp_path / "input" / suffix[1:]
    return tmp_path / f"input{suffix}"


def _fuzz(
    name: str, data: bytes, tmp_path: Path, capsys: pytest.CaptureFixture[str], blob: bytes
) -> None:
    suffix, argv = READERS[name]
    path = _input_path(tmp_path, suffix)
    path.write_bytes(blob)
    code, err = _run(argv(path), capsys)
    _ok_or_one_line(code, err, path)


@pytest.mark.parametrize(
    "name,source",
    [
        ("spec", SPEC),
        ("hoa", HOA),
        ("slugsin", SLUGSIN),
        ("structuredslugs", STRUCTURED),
        ("gr1-spec", GR1_SPEC),
    ],
)
def test_readers_of_repo_files_refuse_mutations_in_one_line(name, source, tmp_path, capsys):
    data = source.read_bytes()
    code, err = _run(READERS[name][1](source), capsys)
    assert code in (0, 1), err  # the unmutated file is accepted

    @MUTATIONS
    @given(mutations(data))
    def check(blob: bytes) -> None:
        _fuzz(name, data, tmp_path, capsys, blob)

    check()


def test_json_automaton_reader_refuses_mutations_in_one_line(json_automaton, tmp_path, capsys):
    @MUTATIONS
    @given(mutations(json_automaton))
    def check(blob: bytes) -> None:
        _fuzz("json-automaton", json_automaton, tmp_path, capsys, blob)

    check()


def test_results_reader_refuses_mutations_in_one_line(tmp_path, capsys):
    data = (REPO / "docs" / "results" / "gridworld-random-targets" / "results.json").read_bytes()

    @MUTATIONS
    @given(mutations(data))
    def check(blob: bytes) -> None:
        _fuzz("results", data, tmp_path, capsys, blob)

    check()


def test_shield_file_reader_refuses_mutations_in_one_line(shield_file, tmp_path, capsys):
    @MUTATIONS
    @given(mutations(shield_file))
    def check(blob: bytes) -> None:
        _fuzz("shield", shield_file, tmp_path, capsys, blob)

    check()


@pytest.mark.parametrize(
    "text",
    [
        "{}",
        "[]",
        '{"format": "mbds-automaton"}',
        '{"format": "mbds-shield", "version": 1}',
        '{"format": "mbds-shield", "version": 99}',
        json.dumps({"format": "mbds-shield", "version": 1, "scheme": "nope"}),
    ],
)
def test_wrong_json_shapes_are_one_line(text, tmp_path, capsys):
    p = tmp_path / "x.json"
    p.write_text(text)
    for argv in (["inspect", str(p)], ["check", str(p)], ["compile", "-A", str(p)]):
        code, err = _run(argv, capsys)
        assert code == 2, (argv, err)
        _ok_or_one_line(code, err, p)


def test_a_missing_file_is_one_line_for_every_reader(tmp_path, capsys):
    for _name, (suffix, argv) in READERS.items():
        missing = (
            tmp_path / "nope" / "results.json"
            if suffix.startswith("/")
            else tmp_path / f"nope{suffix}"
        )
        code, err = _run(argv(missing), capsys)
        assert code == 2, err
        _ok_or_one_line(code, err, missing)


@pytest.mark.parametrize("name", sorted(READERS))
def test_installed_entry_point_gives_one_line(name, tmp_path):
    suffix, argv = READERS[name]
    p = _input_path(tmp_path, suffix)
    p.write_bytes(b'{"\n[\x00')
    proc = subprocess.run(
        [sys.executable, "-m", "mbds_formal.cli", *argv(p)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
