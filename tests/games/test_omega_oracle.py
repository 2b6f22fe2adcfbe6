"""Our GR(1) solver against omega 0.4.0 (the reference Python GR(1) solver).

Each game is written as ``.slugsin`` and read into omega's own BDD manager by
the benchmark's adapter (:func:`mbds_formal.bench.gr1.omega_automaton`), so our
winning region and omega's are BDDs of one manager and must be the same node.
omega's goals are state predicates and its games Mealy with ``\\A \\E``
initial states: the generated games stay inside that fragment.
"""

from __future__ import annotations

import io
from contextlib import redirect_stdout

import pytest
from hypothesis import HealthCheck, given, settings

from mbds_formal.bench.gr1 import omega_automaton
from mbds_formal.games.arena import build_game
from mbds_formal.games.gr1 import solve_gr1
from mbds_formal.games.slugs import write_slugsin
from tests.games.gamegen import game_specs

from .conftest import corpus_dir

ogr1 = pytest.importorskip("omega.games.gr1", reason="omega is in the bench extra")


def _omega(aut):  # noqa: ANN001, ANN202
    with redirect_stdout(io.StringIO()):
        z, _, _ = ogr1.solve_streett_game(aut)
        return z, ogr1.is_realizable(z, aut)


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(game_specs(moore=False, state_goals=True, init="forall_exists"))
def test_gr1_matches_omega(spec):
    text = write_slugsin(build_game(spec, "cudd"))
    aut, game = omega_automaton(text)
    z, ok = _omega(aut)
    res = solve_gr1(game, reorder="never")
    assert res.realizable == ok
    assert res.winning == z


@pytest.mark.parametrize("name", ["jcss12_2", "genbuf_5", "synt15_5"])
def test_corpus_winning_region_matches_omega(name):
    path = corpus_dir() / f"{name}.slugsin"
    aut, game = omega_automaton(path.read_text(encoding="utf-8"), filename=str(path))
    z, ok = _omega(aut)
    res = solve_gr1(game)
    assert ok and res.realizable
    assert res.winning == z
