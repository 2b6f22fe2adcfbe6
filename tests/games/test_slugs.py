"""The .slugsin reader and writer: the shared corpus, malformed inputs, round trips."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mbds_formal.errors import FormatError, GameError
from mbds_formal.games.arena import build_game
from mbds_formal.games.gr1 import solve_gr1
from mbds_formal.games.slugs import parse_slugsin, read_slugsin, write_slugsin
from mbds_formal.games.strategy import check_strategy, extract_strategy
from tests.conftest import BACKENDS
from tests.games.gamegen import game_specs

from .conftest import corpus_dir, shared_gr1_dir

CORPUS = sorted(corpus_dir().glob("*.slugsin"))
SMALL = ["jcss12_2", "genbuf_5", "synt15_5"]

assert CORPUS, "solvers/corpus holds no instances"  # never a skip for want of the corpus


@pytest.mark.parametrize("path", CORPUS, ids=lambda p: p.stem)
def test_corpus_parses(path):
    game = read_slugsin(path)
    assert game.env_vars and game.sys_vars
    assert game.sys_justice


@pytest.mark.parametrize(
    "name, backend",
    # the pure-Python backend on the smallest instance only (the oracle suites run both
    # backends on generated games; autoref on SMALL took 39 s of CI for the same verdicts)
    [(n, "cudd") for n in SMALL] + [("genbuf_2", "autoref")],
)
def test_small_corpus_realizable(name, backend):
    if backend not in BACKENDS:
        pytest.skip(f"{backend} not available")
    game = read_slugsin(corpus_dir() / f"{name}.slugsin", backend)
    res = solve_gr1(game, reorder="first" if backend == "cudd" else "never")
    assert res.realizable
    assert res.complete


BASIC = """\
# a toggle: the system copies the input, and must see both values infinitely often
[INPUT]
a

[OUTPUT]
b

[ENV_INIT]
! a

[SYS_INIT]
! b

[SYS_TRANS]
| & a' b' & ! a' ! b'

[ENV_LIVENESS]
a
! a

[SYS_LIVENESS]
b
$ 2 ! b ? 0
"""


def test_basic(backend):
    game = parse_slugsin(BASIC, backend)
    assert game.env_vars == ["a"] and game.sys_vars == ["b"]
    assert len(game.sys_justice) == 2 and len(game.env_justice) == 2
    res = solve_gr1(game)
    assert res.realizable
    assert check_strategy(extract_strategy(res)) == []


@pytest.mark.parametrize(
    "text, line, col, msg",
    [
        ("[INPUT]\na\n[FOO]\n", 3, 1, "unknown section"),
        ("a\n", 1, 1, "before the first section"),
        ("[INPUT]\na\n[ENV_INIT]\n& a\n", 4, 4, "premature end"),
        ("[INPUT]\na\n[ENV_INIT]\n  & a a a\n", 4, 9, "stray token"),
        ("[INPUT]\na\n[ENV_INIT]\n| a zz\n", 4, 5, "unknown variable zz"),
        ("[INPUT]\na\n[OUTPUT]\nb\n[ENV_TRANS]\nb'\n", 6, 1, "may not appear in \\[ENV_TRANS\\]"),
        ("[INPUT]\na\n[SYS_INIT]\na'\n", 4, 1, "may not appear"),
        ("[INPUT]\na\n[ENV_INIT]\n$ 2 a ? 2\n", 4, 9, "back-reference"),
        ("[INPUT]\na\n[ENV_INIT]\n? 0\n", 4, 1, "outside"),
        ("[INPUT]\na\n[ENV_INIT]\n$ x a\n", 4, 3, "positive integer"),
        ("[INPUT]\na\na\n", 3, 1, "declared twice"),
    ],
)
def test_malformed(text, line, col, msg):
    with pytest.raises(FormatError, match=msg) as e:
        parse_slugsin(text, filename="bad.slugsin")
    assert (e.value.file, e.value.line, e.value.column) == ("bad.slugsin", line, col)
    assert str(e.value).startswith(f"bad.slugsin:{line}:{col}: ")


def test_read_error_has_path(tmp_path):
    p = tmp_path / "x.slugsin"
    p.write_text("[INPUT]\n! !\n")
    with pytest.raises(FormatError) as e:
        read_slugsin(p)
    assert e.value.file == str(p)


@settings(max_examples=100, deadline=None, suppress_health_check=list(HealthCheck))
@given(game_specs(moore=False), st.sampled_from(BACKENDS))
def test_write_read_roundtrip(spec, backend):
    """Writing a game and reading it back gives the same winning region and verdict."""
    spec.init = "forall_exists"
    game = build_game(spec, backend)
    again = parse_slugsin(write_slugsin(game), backend)
    r1, r2 = solve_gr1(game), solve_gr1(again)
    assert r1.realizable == r2.realizable
    care = set(game.ctx.bits())

    def cubes(g, u):
        return {tuple(sorted(a.items())) for a in g.bdd.pick_iter(u, care_vars=care)}

    # the re-read game knows only bits, not domains: compare on valid states
    valid = cubes(game, game.state_invariant)
    assert cubes(game, r1.winning) == cubes(again, r2.winning) & valid


def test_manifest_lists_the_corpus():
    import json
    from pathlib import Path

    manifest = json.loads(
        (Path(__file__).resolve().parents[2] / "solvers" / "gr1_corpus.json").read_text()
    )
    assert {p.stem for p in CORPUS} == set(manifest["instances"])
    for name in SMALL:
        assert manifest["instances"][name]["expected"] == "realizable"


def test_corpus_is_the_reference_copy():
    """Every in-repo instance has the SHA-256 its manifest records (that of the published
    file); where the workspace's reference copy exists, the files are also compared byte
    for byte with it."""
    manifest = json.loads(
        (Path(__file__).resolve().parents[2] / "solvers" / "gr1_corpus.json").read_text()
    )
    for p in CORPUS:
        digest = hashlib.sha256(p.read_bytes()).hexdigest()
        assert digest == manifest["instances"][p.stem]["sha256"], p.name
    ref = shared_gr1_dir()
    if ref.is_dir():  # an extra cross-check in the workspace; a user's clone has no copy
        for p in CORPUS:
            assert p.read_bytes() == (ref / p.name).read_bytes(), p.name


def test_goal_names_say_where_goals_were_written():
    game = parse_slugsin(BASIC, filename="basic.slugsin")
    assert game.goal_names == ["basic.slugsin:22: b", "basic.slugsin:23: $ 2 ! b ? 0"]
    long = BASIC.replace("[SYS_LIVENESS]\nb\n", "[SYS_LIVENESS]\n" + "& b " * 30 + "b\n")
    name = parse_slugsin(long, filename="x").goal_names[0]
    assert name.startswith("x:22: & b & b") and name.endswith("…")
    assert len(name) == len("x:22: ") + 60


def test_goal_names_must_match_goals():
    from dataclasses import replace

    game = parse_slugsin(BASIC)
    with pytest.raises(GameError, match="2 goal names for 1 system goals"):
        replace(game, sys_justice=game.sys_justice[:1])
