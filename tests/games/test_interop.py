"""Issue 17, slugs items: constructs of slugs' own files that we used to refuse.

Each test runs a small file written for it under ``tests/data/interop`` (none is a
copy of a slugs example; each shows the same construct).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mbds_formal.errors import FormatError
from mbds_formal.games.arena import GameSpec, build_game
from mbds_formal.games.explicit import explicit_game, explicit_gr1, explicit_realizable
from mbds_formal.games.gr1 import solve_gr1
from mbds_formal.games.slugs import PLUGIN_SECTIONS, parse_slugsin, read_slugsin
from mbds_formal.games.strategy import check_strategy, extract_strategy
from mbds_formal.games.structured import parse_structuredslugs, read_structuredslugs
from mbds_formal.ltl.ast import AP, BinOp, BoolDomain, Const, Not

DATA = Path(__file__).resolve().parent.parent / "data" / "interop"


# ---------------------------------------------------------------- item 1: prefix lines


def test_prefix_line_in_structured_file_is_read_as_slugs_does(backend):
    """``| ! fill ! fill'`` is the assumption "never two fills in a row": with it the tank
    is realizable, without it the supply overflows the tank."""
    path = DATA / "tank.structuredslugs"
    game = read_structuredslugs(path, backend)
    assert len(game.env_trans) == 1
    ctx = game.ctx
    fill, fill_n = ctx.compile(AP("fill")), ctx.compile(AP("fill'"))
    assert game.env_trans[0] == (~fill | ~fill_n)
    res = solve_gr1(game)
    assert res.realizable
    assert check_strategy(extract_strategy(res)) == []
    text = path.read_text()
    without = text.replace("| ! fill ! fill'", "")
    assert not solve_gr1(parse_structuredslugs(without, backend)).realizable
    infix = text.replace("| ! fill ! fill'", "!fill | !fill'")
    assert solve_gr1(parse_structuredslugs(infix, backend)).realizable


@pytest.mark.parametrize(
    "line, want",
    [
        ("& a ! b'", BinOp("&", AP("a"), Not(AP("b'")))),
        ("^ a 1", BinOp("xor", AP("a"), Const(True))),
        ("| | a b 0", BinOp("|", BinOp("|", AP("a"), AP("b")), Const(False))),
    ],
)
def test_prefix_line_means_its_formula(line, want, backend):
    text = "[INPUT]\na\n[OUTPUT]\nb\n[SYS_TRANS]\n" + line + "\n"
    game = parse_structuredslugs(text, backend)
    assert game.sys_trans == [game.ctx.compile(want)]


def test_broken_prefix_line_says_why_it_was_read_as_infix():
    text = "[INPUT]\na\n[OUTPUT]\nb\n[SYS_TRANS]\n| a\n"
    with pytest.raises(FormatError, match="unexpected '\\|'.*not one complete formula") as e:
        parse_structuredslugs(text, filename="p.structuredslugs")
    assert (e.value.line, e.value.column) == (6, 1)


# ---------------------------------------------------------------- item 2: primed liveness


def test_assumption_over_next_outputs_fastslow_style(backend):
    """A liveness assumption over ``go'`` (a next output) holds on transitions: keeping the
    slow action running obliges the environment to complete it (realizable, as slugs says
    of its fast/slow example); a system that must drop the action never gets it done."""
    game = read_slugsin(DATA / "relay.slugsin", backend)
    res = solve_gr1(game)
    assert res.realizable
    assert check_strategy(extract_strategy(res)) == []
    assert not solve_gr1(read_slugsin(DATA / "relay_drops.slugsin", backend)).realizable


@pytest.mark.parametrize("drops", [False, True])
def test_assumption_over_next_outputs_matches_explicit_solver(drops, backend):
    """The same two games written as a GameSpec: the explicit reference solver, which
    evaluates assumptions on (state, next state), gives the same winning region."""
    go, gon, done, donen = AP("go"), AP("go'"), AP("done"), AP("done'")
    assumption = BinOp(
        "|",
        BinOp("|", BinOp("&", go, donen), BinOp("&", go, Not(gon))),
        Not(go),
    )
    spec = GameSpec(
        [("done", BoolDomain(), "env"), ("go", BoolDomain(), "sys")],
        env_init=Not(done),
        sys_init=Not(go),
        sys_trans=[BinOp("|", Not(go), Not(gon))] if drops else [],
        env_justice=[assumption],
        sys_justice=[donen],
    )
    game = build_game(spec, backend)
    res = solve_gr1(game)
    eg = explicit_game(spec)
    want = explicit_gr1(eg)
    got = {(v["done"], v["go"]) for v in game.ctx.valuations(res.winning, ["done", "go"])}
    assert got == want
    assert res.realizable == explicit_realizable(eg, want) == (not drops)


# ---------------------------------------------------------------- item 3: plugin sections


def test_plugin_section_is_named_with_its_plugin():
    with pytest.raises(
        FormatError, match=r"\[OUTPUT_S\] belongs to the slugs plugin --IROSfastslow"
    ) as e:
        read_slugsin(DATA / "plugin.slugsin")
    assert (e.value.line, e.value.column) == (5, 1)


@pytest.mark.parametrize("header", sorted(PLUGIN_SECTIONS))
def test_every_plugin_section_is_refused_by_name(header):
    for parse in (parse_slugsin, parse_structuredslugs):
        with pytest.raises(FormatError, match=rf"{header[1:-1]}\] belongs to the slugs plugin"):
            parse(f"[INPUT]\na\n{header}\nb\n", filename="f")


def test_unknown_section_lists_the_sections():
    with pytest.raises(FormatError, match=r"unknown section \[FOO\] \(the sections are \[INPUT\]"):
        parse_slugsin("[INPUT]\na\n[FOO]\n")
