"""The CUDD controls behind ``mbds bench gr1 --reorder-method/--first-reorder``."""

from __future__ import annotations

from pathlib import Path

import pytest

cudd = pytest.importorskip("dd.cudd")

from mbds_formal.bench import cudd_ctl  # noqa: E402
from mbds_formal.games.gr1 import solve_gr1  # noqa: E402
from mbds_formal.games.slugs import read_slugsin  # noqa: E402

CORPUS = Path(__file__).resolve().parents[2] / "solvers" / "corpus"

import dd  # noqa: E402

known_layout = pytest.mark.skipif(
    dd.__version__ not in cudd_ctl.KNOWN_DD,
    reason=f"dd {dd.__version__}: bench.cudd_ctl knows the layout of {cudd_ctl.KNOWN_DD}",
)


def _solve(name: str, **kw) -> tuple[list[str], int, bool]:
    game = read_slugsin(CORPUS / f"{name}.slugsin", "cudd")
    if kw:
        cudd_ctl.set_reordering(game.bdd, **kw)
    res = solve_gr1(game, early_unrealizable=False)
    levels = game.bdd.var_levels
    order = sorted(levels, key=levels.__getitem__)
    return order, cudd_ctl.reorderings(game.bdd), res.realizable


@known_layout
def test_method_and_threshold_read_back():
    bdd = cudd.BDD()
    bdd.declare("a", "b")
    bdd.configure(reordering=False)
    assert cudd_ctl.reordering_method(bdd) is None
    cudd_ctl.set_reordering(bdd, method="window3", first=123456)
    assert cudd_ctl.reordering_method(bdd) == "window3"
    assert cudd_ctl.next_reordering(bdd) == 123456
    bdd.configure(reordering=True)  # dd.cudd's own switch: group sifting
    assert cudd_ctl.reordering_method(bdd) == "group-sift"


@known_layout
def test_the_solver_keeps_a_chosen_method_and_threshold():
    base_order, base_n, ok = _solve("genbuf_5")
    assert ok and base_n > 0
    # a first threshold no instance reaches: CUDD never reorders
    order, n, ok = _solve("genbuf_5", first=1 << 30)
    assert ok and n == 0
    # another method leaves another order (same operations, deterministic)
    order, n, ok = _solve("genbuf_5", method="window2")
    assert ok and n > 0 and order != base_order
    # and the default run is reproducible, so the difference is the method's
    assert _solve("genbuf_5")[:2] == (base_order, base_n)


def test_refuses_what_it_cannot_reach():
    import dd.autoref

    with pytest.raises(cudd_ctl.CuddControlError, match="dd.cudd manager"):
        cudd_ctl.set_reordering(dd.autoref.BDD(), method="sift")
    with pytest.raises(cudd_ctl.CuddControlError, match="unknown reordering method"):
        cudd_ctl.set_reordering(cudd.BDD(), method="linear")


def test_an_unknown_dd_version_is_refused_before_memory_is_read(monkeypatch):
    monkeypatch.setattr(dd, "__version__", "99.0.0")
    with pytest.raises(cudd_ctl.CuddControlError, match="dd 99.0.0: the layout"):
        cudd_ctl.set_reordering(cudd.BDD(), method="sift")
