"""`mbds solve`, strategy export (slugs JSON, JSON, DOT), .structuredslugs, counter traces."""

from __future__ import annotations

import json

import pytest

from mbds_formal.cli import main
from mbds_formal.errors import FormatError
from mbds_formal.games.counter import counter_trace, env_attractor_layers
from mbds_formal.games.gr1 import solve_gr1
from mbds_formal.games.safety import safety_winning
from mbds_formal.games.slugs import parse_slugsin
from mbds_formal.games.strategy import (
    check_strategy,
    enumerate_strategy,
    extract_strategy,
    strategy_to_dot,
    strategy_to_json,
    strategy_to_slugs_json,
)
from mbds_formal.games.structured import parse_structuredslugs

from .conftest import corpus_dir
from .test_slugs import BASIC

UNREAL = """\
[INPUT]
a
[OUTPUT]
b
c
[SYS_INIT]
! c
[SYS_TRANS]
| ! a' ! c'
| ! c c'
| ! b c'
| ! a' b'
"""

# the system may grant only when requested, and must grant and release infinitely often
LIVE = """\
[INPUT]
req
[OUTPUT]
grant
[SYS_TRANS]
| ! grant' req'
[ENV_LIVENESS]
! req
[SYS_LIVENESS]
! grant
grant
"""

COUNTER = """\
# a counter the system steps towards the requested value
[INPUT]
req:0...4
[OUTPUT]
pos:0...4
[ENV_TRANS]
req' = req
[SYS_INIT]
pos = 0
[SYS_TRANS]
pos' = (pos + 1) | pos' = pos - 1 | (pos' = pos)
[SYS_LIVENESS]
pos = req
"""


def test_solve_cli_realizable(tmp_path, capsys):
    f = tmp_path / "basic.slugsin"
    f.write_text(BASIC)
    out = tmp_path / "s.json"
    assert main(["solve", str(f), "--strategy", "slugs-json", "-o", str(out)]) == 0
    assert capsys.readouterr().out.strip() == "realizable"
    doc = json.loads(out.read_text())
    assert doc["version"] == 0 and doc["variables"] == ["a", "b"]
    for node in doc["nodes"].values():
        assert set(node) == {"rank", "state", "trans"}
        assert all(str(t) in doc["nodes"] for t in node["trans"])
        assert len(node["state"]) == 2


def test_solve_cli_unrealizable_and_counter(tmp_path, capsys):
    f = tmp_path / "u.slugsin"
    f.write_text(UNREAL)
    assert main(["solve", str(f), "--counter-strategy", "--backend", "autoref"]) == 1
    out = capsys.readouterr().out
    assert out.startswith("unrealizable\n")
    assert "system has no legal move" in out


def test_solve_cli_counter_strategy_liveness(tmp_path, capsys):
    """The environment never requests: the system can stay safe but never grant."""
    f = tmp_path / "live.slugsin"
    f.write_text(LIVE)
    assert main(["solve", str(f), "--counter-strategy"]) == 1
    out = capsys.readouterr().out
    assert out == (
        "unrealizable\n"
        "counter-strategy (environment wins):\n"
        "  initial inputs: req=0 (no winning initial outputs)\n"
        "  system picks grant=0\n"
        f"  the environment blocks system goal 1 ({f}:11: grant); the system answers with its "
        "first legal move:\n"
        "  0: req=0, grant=0  --env req=0, sys grant=0-->\n"
        "  1: req=0, grant=0  back at step 0: step 0 repeats forever; system goal 1 never "
        "holds on the loop, every environment assumption holds on it\n"
    )
    assert main(["solve", str(f)]) == 1  # without the flag: the verdict only
    assert capsys.readouterr().out == "unrealizable\n"


def test_solve_cli_bad_input(tmp_path, capsys):
    f = tmp_path / "bad.slugsin"
    f.write_text("[INPUT]\na\n[ENV_INIT]\n& a\n")
    assert main(["solve", str(f)]) == 2
    assert f"{f}:4:4: premature end of formula" in capsys.readouterr().err


def test_solve_cli_structured_dot(tmp_path, capsys):
    f = tmp_path / "c.structuredslugs"
    f.write_text(COUNTER)
    assert main(["solve", str(f), "--strategy", "dot"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("realizable\ndigraph strategy {")


def test_structured_domains_and_solution(backend):
    game = parse_structuredslugs(COUNTER, backend)
    assert game.ctx.count(game.state_invariant, ["req", "pos"]) == 25  # 3 bits each, 5 values
    res = solve_gr1(game)
    assert res.realizable
    strat = extract_strategy(res)
    assert check_strategy(strat) == []
    graph = enumerate_strategy(strat)
    for _, d in graph.nodes(data=True):
        assert 0 <= d["state"]["pos"] <= 4 and 0 <= d["state"]["req"] <= 4
    doc = json.loads(strategy_to_json(strat, graph))
    assert doc["inputs"] == ["req"] and doc["outputs"] == ["pos"]
    assert "digraph" in strategy_to_dot(strat, graph)
    slugs = json.loads(strategy_to_slugs_json(strat, graph))
    assert slugs["variables"] == ["req@0", "req@1", "req@2", "pos@0", "pos@1", "pos@2"]


@pytest.mark.parametrize(
    "text, line, col, msg",
    [
        ("[INPUT]\nx:0..\n", 2, 1, "bad declaration"),
        ("[OUTPUT]\nx:0...3\n[SYS_TRANS]\nx' = (x + 1\n", 4, 7, "expected a formula"),
        ("[OUTPUT]\nx:0...3\n[SYS_TRANS]\n(x' = 1\n", 4, 8, "missing"),
        ("[OUTPUT]\nx:0...3\n[SYS_TRANS]\nx' = y\n", 4, 4, "comparison of an enum"),
        ("[OUTPUT]\nx:0...3\n[SYS_TRANS]\nx' # 1\n", 4, 4, "unexpected character"),
        ("[OUTPUT]\nx:0...3\n[ENV_TRANS]\nx' = 1\n", None, None, "mentions bits"),
    ],
)
def test_structured_errors(text, line, col, msg):
    with pytest.raises(FormatError, match=msg) as e:
        parse_structuredslugs(text, filename="f.structuredslugs")
    if line is not None:
        assert (e.value.line, e.value.column) == (line, col)


def test_counter_trace_and_env_attractor(backend):
    game = parse_slugsin(UNREAL, backend)
    res = solve_gr1(game)
    assert not res.realizable
    text = counter_trace(res)
    assert "initial inputs: a=0" in text and "no legal move" in text
    layers = env_attractor_layers(game)
    assert layers[-1] == game.state_invariant & ~safety_winning(game)


def test_genbuf_2_strategy_model_checked():
    path = corpus_dir() / "genbuf_2.slugsin"
    from mbds_formal.games.slugs import read_slugsin

    res = solve_gr1(read_slugsin(path))
    strat = extract_strategy(res)
    assert check_strategy(strat, max_nodes=20_000) == []
    graph = enumerate_strategy(strat)
    assert graph.number_of_nodes() > 0


def test_structured_parentheses_are_linear_and_deep():
    import time

    t0 = time.perf_counter()
    line = "(" * 3000 + "x' = 1" + ")" * 3000 + " & " + "!" * 3001 + "(x + 1 = 2)"
    game = parse_structuredslugs(f"[OUTPUT]\nx:0...3\n[SYS_TRANS]\n{line}\n")
    assert game.ctx.count(game.sys_trans[0], ["x"]) >= 1
    assert time.perf_counter() - t0 < 5  # was exponential in the nesting depth


@pytest.mark.parametrize(
    "text", ["", "# nothing\n", "[SYS_INIT]\n1\n", "[INPUT]\n[OUTPUT]\n[SYS_TRANS]\n1\n"]
)
def test_games_without_variables_are_refused(text):
    for parse in (parse_slugsin, parse_structuredslugs):
        with pytest.raises(FormatError, match="no \\[INPUT\\] or \\[OUTPUT\\] variable"):
            parse(text, filename="g")
