"""What a new user hits (issue 18), through the installed CLI as a subprocess.

Every bad input gets exit status 2 and exactly one line on stderr, never a
traceback, and the inputs that used to run until killed now fail within a
few seconds, naming the limit they cross.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import REPO

ARBITER = REPO / "solvers" / "examples" / "arbiter.structuredslugs"
MONITOR = REPO / "specs" / "req_ack_monitor.hoa"
TINY_GAME = "[INPUT]\nr\n[OUTPUT]\ng\n[SYS_TRANS]\ng' -> r'\n[SYS_LIVENESS]\ng | ! r\n"


def mbds(
    *argv: str, timeout: float = 60, cwd: Path | None = None, **kw
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mbds_formal.cli", *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd or REPO,
        **kw,
    )


def one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> str:
    """Exit 2, one stderr line, no traceback, no stdout; the line, which has every needle."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-500:], proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def quick(*argv: str, limit: float = 8.0, **kw) -> subprocess.CompletedProcess:
    """Run a former hang: it must come back within ``limit`` seconds (start-up included)."""
    t0 = time.perf_counter()
    proc = mbds(*argv, timeout=limit + 30, **kw)
    took = time.perf_counter() - t0
    assert took < limit, f"{argv} took {took:.1f} s"
    return proc


def write(path: Path, text: str | bytes) -> Path:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


# ------------------------------------------------------------------ the README


def _readme_block(after: str) -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    tail = text[text.index(after) :]
    return re.search(r"```sh\n(.*?)```", tail, re.S).group(1).strip()  # type: ignore[union-attr]


def _stub(folder: Path, name: str, body: str) -> None:
    p = folder / name
    p.write_text("#!/bin/sh\n" + body + "\n")
    p.chmod(0o755)


@pytest.mark.parametrize("uid", ["0", "1000"], ids=["root-without-sudo", "user-with-sudo"])
def test_readme_test_command_runs_under_sh_without_sudo(tmp_path, uid):
    """The README's test command, run by sh with the tools it calls replaced by stubs that
    log their arguments: as root with no sudo on PATH it must not call sudo; as a user
    it must call apt-get through sudo."""
    line = _readme_block("Install and run the whole test suite")
    assert "\n" not in line
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    log = tmp_path / "log"
    rec = f'echo "$(/usr/bin/basename "$0") $*" >> {log}'
    _stub(bin_, "id", f'{rec}\n[ "$1" = -u ] && echo {uid} || echo "uid={uid}"')
    _stub(bin_, "apt-get", rec)
    venv_bin = tmp_path / ".venv" / "bin"
    # `python3 -m venv .venv` makes an activate script that puts the stubs pip/python first
    _stub(
        bin_,
        "python3",
        f"{rec}\n/bin/mkdir -p {venv_bin}\n"
        f"echo 'PATH={venv_bin}:$PATH; export PATH' > {venv_bin}/activate\n"
        f"for t in pip python; do printf '#!/bin/sh\\n{rec}\\n' > {venv_bin}/$t; "
        f"/bin/chmod +x {venv_bin}/$t; done",
    )
    if uid != "0":
        _stub(bin_, "sudo", f'{rec}\nexec "$@"')
    env = {"PATH": str(bin_), "HOME": str(tmp_path)}
    if uid == "0":
        assert shutil.which("sudo", path=env["PATH"]) is None
    proc = subprocess.run(
        ["/bin/sh", "-c", line], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert "not found" not in proc.stderr, proc.stderr
    calls = log.read_text().splitlines()
    assert "apt-get update" in calls and "apt-get install -y mona graphviz" in calls, calls
    assert ("sudo apt-get update" in calls) == (uid != "0"), calls
    assert calls[-1] == "python -m pytest -q", calls


def test_tour_automaton_file_ships_and_compiles():
    tour = (REPO / "README.md").read_text(encoding="utf-8")
    for path in re.findall(r"mbds compile -A (\S+)", tour):
        assert (REPO / path).is_file(), path
    assert "specs/req_ack_monitor.hoa" in tour
    proc = mbds("compile", "-A", str(MONITOR), "--dot")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("digraph")
    proc = mbds("compile", "-A", str(MONITOR), "--stats")
    assert proc.stdout.splitlines()[1].split()[-3:-1] == ["3", "5"]  # G(req -> X ack) + sink


def test_tour_says_how_long_the_long_commands_take():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    line = {
        k: next(ln for ln in text.splitlines() if k in ln) for k in ("bench gr1", "bench shields")
    }
    assert "--only" in line["bench gr1"] and "--timeout" in line["bench gr1"]
    assert "30 min" in line["bench gr1"] and "9 min" in line["bench shields"]
    assert "45 min" in text[text.index("mbds experiment gridworld") :].split("```")[0]
    solve = next(ln for ln in text.splitlines() if "--strategy json" in ln)
    assert "genbuf_5" not in solve.split("#")[0]  # the example's strategy is small


# --------------------------------------------------------- never a traceback or a hang


def test_huge_bound_names_the_limit_at_once():
    proc = quick("compile", "-f", "G(req -> F[0..100000] ack)")
    one_line_error(proc, "<formula>:1:", "100000", "MBDS_MAX_BOUND")


def test_bounds_and_nesting_below_the_limit_do_not_recurse(tmp_path):
    deep = "(" * 3000 + "a" + ")" * 3000
    chain = " & ".join(f"p{i % 40}" for i in range(3000))
    for formula in (deep, f"G({chain})", "X " * 300 + "b", "!" * 3001 + "a", "G(r -> F[0..300] a)"):
        proc = mbds("compile", "-f", formula, "--stats")
        assert proc.returncode == 0, proc.stderr[-1500:]
    spec = write(
        tmp_path / "wide.ltl",
        "param N = 1200\noutput p[N] : bool\nguarantee g: forall i in 0..N-1: G(!p[i])\n",
    )
    proc = mbds("compile", str(spec), "--dot")
    assert proc.returncode == 0, proc.stderr[-1500:]
    lines = "\n".join("(" * 2000 + "g" + ")" * 2000 for _ in range(1))
    game = write(tmp_path / "deep.structuredslugs", TINY_GAME.replace("g' -> r'", lines))
    proc = mbds("solve", str(game))
    assert proc.returncode == 0, proc.stderr[-1500:]


@pytest.mark.parametrize(
    "text, needles",
    [
        ("output x : 0..99999999999999999999\n", ["big.ltl:1:15:", "64-bit"]),
        ("output x : 0..9999999999\n", ["big.ltl:1:12:", "MBDS_MAX_DOMAIN"]),
        ("param N = 100000000\noutput pos[N] : 0..3\n", ["big.ltl:2:12:", "MBDS_MAX_ARRAY"]),
        (
            "param N = 100000000\noutput x : bool\nguarantee g: forall i in 0..N-1: G(x)\n",
            ["big.ltl:3:26:", "MBDS_MAX_INSTANCES"],
        ),
        ("output x : bool\nguarantee g: G(x -> F[0..1e20] x)\n", ["big.ltl:2:27:"]),
        ("output x : bool\nguarantee g: G(F[0..100000000000000000000] x)\n", ["64-bit"]),
        ("output x : bool\nguarantee g: G(x -> X[" + "9" * 5000 + "] x)\n", ["too large"]),
    ],
    ids=["overflow", "domain", "array", "forall", "1e20", "huge-bound", "5000-digits"],
)
def test_sizes_past_the_limits_fail_within_seconds(tmp_path, text, needles):
    spec = write(tmp_path / "big.ltl", text + "guarantee h: G(true)\n")
    one_line_error(quick("compile", "--stats", spec.name, cwd=tmp_path), *needles)


def test_limits_can_be_raised_and_are_checked(tmp_path):
    spec = write(tmp_path / "arr.ltl", "output p[20000] : bool\nguarantee g: G(p0)\n")
    one_line_error(mbds("compile", "--stats", str(spec)), "MBDS_MAX_ARRAY")
    env = {**os.environ, "MBDS_MAX_ARRAY": "30000"}
    assert mbds("compile", "--stats", str(spec), env=env).returncode == 0
    env["MBDS_MAX_ARRAY"] = "lots"
    one_line_error(mbds("compile", "--stats", str(spec), env=env), "MBDS_MAX_ARRAY='lots'")


def test_structured_game_domain_overflow(tmp_path):
    game = write(tmp_path / "g.structuredslugs", "[OUTPUT]\nx:0...99999999999999999999\n")
    one_line_error(quick("solve", str(game)), "g.structuredslugs:2:7:", "64-bit")
    game = write(tmp_path / "g.structuredslugs", "[OUTPUT]\nx:0...99999999999\n")
    one_line_error(quick("solve", str(game)), "g.structuredslugs:2:", "MBDS_MAX_DOMAIN")


@pytest.mark.parametrize("command", [["compile", "-A"], ["solve"], ["compile", "-F"]])
def test_binary_file_is_one_positioned_line(tmp_path, command):
    blob = write(tmp_path / "blob.bin", b"HOA: v1\n\x00\xf8\x91garbage\xff")
    one_line_error(mbds(*command, str(blob)), f"{blob}:2:2:", "UTF-8")


def test_experiment_k_and_agents_past_the_limit(tmp_path):
    out = tmp_path / "x"
    one_line_error(quick("experiment", "gridworld", "--k", "1000000", "-o", str(out)), "MBDS_MAX_K")
    one_line_error(
        quick("experiment", "gridworld", "--agents", "100000", "-o", str(out)), "MBDS_MAX_AGENTS"
    )
    assert not out.exists()


# -------------------------------------------------------------- no silent success


@pytest.mark.parametrize("text", ["", "# only a comment\n", "[SYS_INIT]\n1\n"])
@pytest.mark.parametrize("suffix", [".slugsin", ".structuredslugs"])
def test_solve_refuses_a_game_without_variables(tmp_path, text, suffix):
    game = write(tmp_path / f"empty{suffix}", text)
    line = one_line_error(mbds("solve", str(game)), str(game), "no [INPUT] or [OUTPUT]")
    assert ("SYS_INIT" in line) == ("SYS_INIT" in text)


def test_solve_refuses_output_without_strategy(tmp_path):
    out = tmp_path / "out.json"
    one_line_error(mbds("solve", str(ARBITER), "-o", str(out)), "--strategy")
    assert not out.exists()
    assert mbds("solve", str(ARBITER), "--strategy", "json", "-o", str(out)).returncode == 0
    assert json.loads(out.read_text())


# --------------------------------------------------------------- long work shows progress


def test_bench_gr1_prints_rows_as_they_come_and_a_progress_line(tmp_path):
    for name in ("a1", "a2"):
        write(tmp_path / f"{name}.slugsin", "[INPUT]\nr\n[OUTPUT]\ng\n[SYS_TRANS]\n| ! g' r'\n")
    proc = mbds("bench", "gr1", str(tmp_path), "--no-omega", "--timeout", "60")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("| instance |") and lines[2].startswith("| a1 | realizable")
    assert lines[3].startswith("| a2 | realizable")
    assert "1/2 done" in proc.stderr and "2/2 done" in proc.stderr


def test_bench_gr1_no_strategy_leaves_the_strategy_column_empty(tmp_path):
    write(tmp_path / "a1.slugsin", "[INPUT]\nr\n[OUTPUT]\ng\n[SYS_TRANS]\n| ! g' r'\n")
    cells = lambda out: out.splitlines()[2].split("|")  # noqa: E731
    with_s = mbds("bench", "gr1", str(tmp_path), "--no-omega", "--timeout", "60")
    without = mbds("bench", "gr1", str(tmp_path), "--no-omega", "--no-strategy", "--timeout", "60")
    assert with_s.returncode == 0 and without.returncode == 0, without.stderr
    # column 9 is "ours strategy s": a number with strategies, "–" without
    assert cells(with_s.stdout)[9].strip() != "–"
    assert cells(without.stdout)[9].strip() == "–"
    assert cells(without.stdout)[5].strip() != "–"  # the winning set is still timed


def test_bench_gr1_repeat_reports_the_median_and_range(tmp_path):
    write(tmp_path / "a1.slugsin", "[INPUT]\nr\n[OUTPUT]\ng\n[SYS_TRANS]\n| ! g' r'\n")
    proc = mbds("bench", "gr1", str(tmp_path), "--no-omega", "--repeat", "3", "--timeout", "60")
    assert proc.returncode == 0, proc.stderr
    cell = proc.stdout.splitlines()[2].split("|")[5].strip()
    median, lo, hi = (float(x) for x in re.fullmatch(r"(\S+) \((\S+)–(\S+)\)", cell).groups())
    assert lo <= median <= hi


def test_bench_gr1_cluster_nodes_reaches_our_solver(tmp_path):
    from mbds_formal.bench.gr1 import _worker_ours

    spec = "[INPUT]\nr\n[OUTPUT]\ng\nh\n[SYS_TRANS]\n| ! g' r'\n| ! h' g'\n| h' ! r'\n"
    path = write(tmp_path / "a1.slugsin", spec)
    apart = _worker_ours(str(path), False, 0)
    default = _worker_ours(str(path), False)
    assert apart["verdict"] == default["verdict"] == "realizable"
    assert apart["clusters"][1] > default["clusters"][1] == 1  # three parts, kept apart
    proc = mbds("bench", "gr1", str(tmp_path), "--no-omega", "--cluster-nodes", "0")
    assert proc.returncode == 0, proc.stderr
    assert "clustering budget of 0 nodes, not the default" in proc.stdout
    doc = write(tmp_path / "b.md", "# B\n\n## GR(1) games\n\nold\n")
    proc = mbds("bench", "gr1", str(tmp_path), "--no-omega", "--cluster-nodes", "0", "--write", doc)
    assert proc.returncode == 2 and "leave out --cluster-nodes" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "old" in doc.read_text()


def test_bench_gr1_reorder_controls_reach_our_worker(tmp_path):
    pytest.importorskip("dd.cudd")
    import dd

    from mbds_formal.bench.cudd_ctl import KNOWN_DD

    if dd.__version__ not in KNOWN_DD:
        pytest.skip(f"dd {dd.__version__}: bench.cudd_ctl knows the layout of {KNOWN_DD}")
    spec = "[INPUT]\nr\n[OUTPUT]\ng\n[SYS_TRANS]\n| ! g' r'\n"
    write(tmp_path / "a1.slugsin", spec)
    args = ("bench", "gr1", str(tmp_path), "--no-omega", "--no-strategy")
    proc = mbds(*args, "--reorder-method", "sift", "--first-reorder", "100")
    assert proc.returncode == 0, proc.stderr
    assert "CUDD's sift reordering, not group-sift" in proc.stdout
    assert "first reordering at 100 live nodes" in proc.stdout
    assert "| realizable |" in proc.stdout
    proc = mbds(*args, "--reorder-method", "linear")
    assert proc.returncode == 2 and "invalid choice" in proc.stderr
    doc = write(tmp_path / "b.md", "# B\n\n## GR(1) games\n\nold\n")
    proc = mbds(*args, "--first-reorder", "100", "--write", doc)
    assert proc.returncode == 2 and "leave out --first-reorder" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "old" in doc.read_text()


def test_repeated_runs_combine_to_medians_and_keep_failures():
    from mbds_formal.bench.gr1 import _combine

    ok = [
        {"verdict": "realizable", "win_s": w, "strategy_s": s, "peak_nodes": p}
        for w, s, p in ((3.0, 1.0, 10), (1.0, 2.0, 30), (2.0, 3.0, 20))
    ]
    c = _combine(ok)
    assert (c["win_s"], c["strategy_s"], c["peak_nodes"]) == (2.0, 2.0, 30)
    assert c["win_s_runs"] == [3.0, 1.0, 2.0]
    # a strategy timeout in any run is the cell; a winning-set timeout is the result
    assert _combine([*ok[:2], {**ok[2], "strategy_s": "timeout"}])["strategy_s"] == "timeout"
    assert _combine([ok[0], {"verdict": "timeout", "win_s": None}]) == {
        "verdict": "timeout",
        "win_s": None,
    }
    flip = _combine([ok[0], {**ok[1], "verdict": "unrealizable"}])
    assert flip["verdict"] == "error" and "differ" in flip["error"]


def test_bench_gr1_ctrl_c_prints_the_partial_table(tmp_path):
    write(tmp_path / "g0.slugsin", "[INPUT]\nr\n[OUTPUT]\ng\n[SYS_TRANS]\n| ! g' r'\n")
    # the later rows take seconds each, so the interrupt lands while one runs even on a
    # loaded machine (tiny instances could all finish before the signal arrives)
    slow = (REPO / "solvers" / "corpus" / "synt15_10.slugsin").read_text()
    for i in range(1, 4):
        write(tmp_path / f"g{i}.slugsin", slow)
    p = subprocess.Popen(
        [sys.executable, "-m", "mbds_formal.cli", "bench", "gr1", str(tmp_path), "--no-omega"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a background job's children inherit SIGINT ignored (then Python installs no
        # handler): give the bench the default disposition, as a terminal would
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    seen = []
    assert p.stdout is not None
    while not (seen and seen[-1].startswith("| g0 ")):
        seen.append(p.stdout.readline())
    p.send_signal(signal.SIGINT)  # while the next instance's worker starts
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Verdicts agree" in out and "Traceback" not in err
    assert "interrupted after" in err and "of 4 rows" in err and "partial" in err


# ------------------------------------------------------------------ files and messages


def test_output_into_a_missing_folder_names_the_users_path(tmp_path):
    target = tmp_path / "no" / "such" / "x.hoa"
    line = one_line_error(mbds("compile", "-f", "G a", "-o", str(target)), str(target))
    assert "/." not in line  # no hidden temporary file


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_output_files_follow_the_umask(tmp_path, umask, mode):
    target = tmp_path / "x.hoa"
    proc = mbds("compile", "-f", "G a", "-o", str(target), umask=umask)
    assert proc.returncode == 0, proc.stderr
    assert stat.S_IMODE(target.stat().st_mode) == mode


def test_messages(tmp_path):
    spec = write(tmp_path / "u.ltl", "output x : 0..3\nguarantee g: G(foo[1] = 2)\n")
    one_line_error(mbds("compile", str(spec)), "u.ltl:2:16:", "undeclared array 'foo'")
    spec = write(tmp_path / "v.ltl", "output pos[2] : 0..3\nguarantee g: G(po[1] = 2)\n")
    one_line_error(mbds("compile", str(spec)), "undeclared array 'po'", "did you mean 'pos'")
    empty = write(tmp_path / "empty.ltl", "")
    line = one_line_error(mbds("compile", str(empty)), "no guarantee")
    assert line.count("empty.ltl") == 1, line


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["solve", str(ARBITER), "--max-nodes", "-5"], "--max-nodes: -5 must be >= 1"),
        (["solve", str(ARBITER), "--max-nodes", "many"], "not an integer"),
        (["bench", "gr1", ".", "--timeout", "0"], "--timeout: 0 must be > 0"),
        (["bench", "shields", "--k", "0"], "--k: 0 must be >= 1"),
        (["bench", "shields", "--agents", "4,-1"], "positive integers"),
        (["bench", "ltl", "--max-n", "-2"], "--max-n"),
        (["inspect", "s.json", "--machine", "-1"], "--machine: -1 must be >= 0"),
        (["experiment", "gridworld", "--jobs", "0"], "--jobs: 0 must be >= 1"),
    ],
)
def test_numeric_flags_are_validated(argv, needle):
    one_line_error(mbds(*argv), needle)


# ----------------------------------------------------------------------- help text

COMMANDS = [
    "",
    "demo",
    "compile",
    "solve",
    "synth",
    "inspect",
    "check",
    "experiment",
    "bench",
    "model",
]


@pytest.mark.parametrize("command", COMMANDS + ["bench ltl", "bench gr1", "bench shields"])
def test_help_has_no_markup(command):
    proc = mbds(*command.split(), "--help", env={**os.environ, "COLUMNS": "100"})
    assert proc.returncode == 0, proc.stderr
    for markup in ("``", ":func:", ":mod:", ":meth:", ":class:"):
        assert markup not in proc.stdout, (command, markup)


def test_help_shows_defaults_and_every_benchmark():
    env = {**os.environ, "COLUMNS": "100"}
    assert "(default: 100000)" in mbds("solve", "--help", env=env).stdout
    shields = mbds("bench", "shields", "--help", env=env).stdout
    assert "(default: 4,8,16,32,64)" in shields and "seed of map and walks (default: 0)" in shields
    bench = mbds("bench", "--help", env=env).stdout
    for what in ("ltl", "gr1", "shields"):
        assert "ltl|gr1|shields" in bench and what in bench


# ------------------------------------------------------------------ flag consistency


def test_output_flag_is_spelled_output_and_out_still_works(tmp_path):
    help_ = mbds("experiment", "--help").stdout
    assert "-o OUTPUT, --output OUTPUT" in help_ and "--out " not in help_
    args = ["experiment", "gridworld", "--map", "isr", "--agents", "2", "--methods", "cq"]
    args += ["--seeds", "1", "--episodes", "1", "--solo-episodes", "5", "--quiet"]
    for flag in ("--output", "--out"):
        out = tmp_path / flag.strip("-")
        proc = mbds(*args, flag, str(out))
        assert proc.returncode == 0, proc.stderr
        assert "| ISR | cq | 1 |" in proc.stdout  # map names are case-insensitive
        assert (out / "ISR.png").exists()


def test_inspect_dot_is_a_format_switch_as_in_compile(tmp_path):
    from mbds_formal.cli import main

    shield = tmp_path / "s.json"
    assert main(["synth", "builtin", "--agents", "2", "--k", "1", "-o", str(shield)]) == 0
    proc = mbds("inspect", str(shield), "-d")
    assert proc.returncode == 0 and proc.stdout.startswith("digraph"), proc.stderr
    dot = tmp_path / "m.dot"
    proc = mbds("inspect", str(shield), "-d", "-o", str(dot))
    assert proc.returncode == 0 and "machine 0" in proc.stdout
    assert dot.read_text().startswith("digraph")
    one_line_error(mbds("inspect", str(shield), "-o", str(dot)), "-d/--dot")
