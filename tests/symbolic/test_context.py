"""The symbolic context: bit-blasting, domain invariants, compilation, enumeration, relations."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mbds_formal.errors import GameError
from mbds_formal.ltl.ast import (
    AP,
    Arith,
    BinOp,
    BoolDomain,
    Cmp,
    EnumDomain,
    EnumLit,
    Int,
    IntRange,
    Not,
    UnOp,
    Var,
)
from mbds_formal.symbolic.backend import and_exists, backend_name
from mbds_formal.symbolic.context import SymbolicContext
from mbds_formal.symbolic.relation import PartitionedRelation
from tests.conftest import BACKENDS as BACKENDS_AVAILABLE

SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=list(HealthCheck))


def make(backend):
    ctx = SymbolicContext(backend)
    ctx.declare("b", BoolDomain(), "env")
    ctx.declare("x", IntRange(0, 4), "sys")
    ctx.declare("c", EnumDomain(("RED", "GREEN", "BLUE")), "sys")
    ctx.declare("y", IntRange(-2, 1), "sys")
    return ctx


def test_interleaved_order(backend):
    ctx = make(backend)
    order = sorted(ctx.bdd.vars, key=ctx.bdd.level_of_var)
    assert order[:4] == ["b", "b'", "x@0", "x@0'"], order
    for v in ctx.vars.values():
        for b, pb in zip(v.bits, v.pbits, strict=True):
            assert ctx.bdd.level_of_var(pb) == ctx.bdd.level_of_var(b) + 1


def test_no_leaking_values(backend):
    """0..4 in 3 bits: 5, 6, 7 never come out, not even from `true` or a negation."""
    ctx = make(backend)
    bdd = ctx.bdd
    vals = sorted(v["x"] for v in ctx.valuations(bdd.true, ["x"]))
    assert vals == [0, 1, 2, 3, 4], vals
    not3 = ctx.compile(Not(Cmp("=", Var("x"), Int(3))))
    assert sorted(v["x"] for v in ctx.valuations(not3, ["x"])) == [0, 1, 2, 4]
    assert ctx.count(bdd.true, ["x"]) == 5
    assert ctx.count(bdd.true, ["c"]) == 3
    assert ctx.count(bdd.true, ["x"], primed=True) == 5
    assert ctx.count(ctx.compile(Cmp(">", Var("x"), Int(4))), ["x"]) == 0
    # the invariant excludes exactly the three unused codes
    inv = ctx.invariant(["x"])
    assert bdd.count(~inv & ctx.invariant([]), nvars=3) == 3


def test_compile_matches_python(backend):
    ctx = make(backend)
    f = BinOp(
        "&",
        Cmp("<=", Arith("+", Var("x"), Var("y")), Int(2)),
        BinOp("|", AP("b"), Cmp("=", Var("c"), EnumLit("GREEN"))),
    )
    u = ctx.compile(f)
    got = {(v["b"], v["x"], v["c"], v["y"]) for v in ctx.valuations(u, ["b", "x", "c", "y"])}
    want = {
        (b, x, c, y)
        for b, x, c, y in itertools.product(
            [False, True], range(5), ["RED", "GREEN", "BLUE"], range(-2, 2)
        )
        if x + y <= 2 and (b or c == "GREEN")
    }
    assert got == want


def test_next_values_and_renaming(backend):
    ctx = make(backend)
    u = ctx.compile(Cmp("=", Var("x'"), Arith("+", Var("x"), Int(1))))
    v = ctx.compile(UnOp("X", Cmp("=", Var("x"), Int(2))))
    assert v == ctx.prime(ctx.compile(Cmp("=", Var("x"), Int(2))))
    assert ctx.unprime(v) == ctx.eq("x", 2)
    pre = ctx.exist(["x"], u & v, primed=True)
    assert pre == ctx.eq("x", 1)


def test_cube_roundtrip(backend):
    ctx = make(backend)
    for val in ctx.valuations(ctx.bdd.true, ["b", "x", "c", "y"]):
        assert list(ctx.valuations(ctx.cube(val), ["b", "x", "c", "y"])) == [val]


@pytest.mark.parametrize(
    "f, msg",
    [
        (AP("zz"), "unknown variable"),
        (AP("x"), "not boolean"),
        (Cmp("<", Var("c"), EnumLit("RED")), "not ordered"),
        (Cmp("=", Var("c"), Int(1)), "enum value with a number"),
        (UnOp("X", UnOp("X", AP("b"))), "nested X"),
        (UnOp("G", AP("b")), "not allowed"),
        (BinOp("U", AP("b"), AP("b")), "temporal operator"),
    ],
)
def test_compile_errors(backend, f, msg):
    ctx = make(backend)
    with pytest.raises(GameError, match=msg):
        ctx.compile(f)


def test_declare_errors(backend):
    ctx = make(backend)
    with pytest.raises(GameError, match="twice"):
        ctx.declare("x", BoolDomain())
    with pytest.raises(GameError, match="empty"):
        ctx.declare("w", IntRange(3, 2))
    with pytest.raises(GameError, match="domain"):
        ctx.eq("x", 7)


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 4), st.integers(0, 4)), min_size=1, max_size=6))
def test_partitioned_image_equals_monolithic(pairs):
    """``\\E x'. T_1 & .. & T_n & u`` by the schedule equals the monolithic product."""
    for backend in ("cudd", "autoref"):
        ctx = SymbolicContext(backend)
        for n in "pqr":
            ctx.declare(n, IntRange(0, 4))
        parts = []
        for a, b in pairs:
            parts.append(
                ctx.compile(BinOp("|", Cmp("!=", Var("p"), Int(a)), Cmp("=", Var("q'"), Int(b))))
            )
            parts.append(ctx.compile(Cmp("<=", Var("r'"), Arith("+", Var("q"), Int(a - b)))))
        qv = ctx.bits(["q", "r"], primed=True)
        target = ctx.compile(Cmp("<", Var("q'"), Var("r'")))
        mono = ctx.bdd.true
        for p in parts:
            mono &= p
        # unclustered, and clustered under a budget small enough to leave several
        # clusters, and under the default budget
        for budget in (0, 12, 2000):
            rel = PartitionedRelation(ctx.bdd, parts, qv, max_nodes=budget)
            assert rel.and_exists(target) == ctx.bdd.exist(qv, mono & target)
            assert rel.monolithic == mono
            # every quantified bit is dropped once, after the last part mentioning it
            dropped = [b for q in rel.schedule for b in q]
            assert len(dropped) == len(set(dropped))
            assert set(dropped) | rel.unmentioned == set(qv)
        assert and_exists(ctx.bdd, mono, target, qv) == ctx.bdd.exist(qv, mono & target)
        assert backend_name(ctx.bdd) == backend


def test_bit_pairs_stay_adjacent_under_reordering():
    """On dd.cudd each current/next pair is a reordering group: sifting keeps it together."""
    if "cudd" not in BACKENDS_AVAILABLE:
        pytest.skip("dd.cudd not available")
    ctx = SymbolicContext("cudd")
    names = [f"v{k}" for k in range(8)]
    for n in names:
        ctx.declare(n, IntRange(0, 5), "sys")
    bdd = ctx.bdd
    # a function whose best order pulls far-apart bits together
    u = bdd.true
    for a, b in zip(names[:4], reversed(names[4:]), strict=True):
        u &= ctx.compile(Cmp("=", Var(a), UnOp("X", Var(b))))
    before = len(u)
    bdd.reorder()
    assert len(u) <= before
    for b in ctx.bits():
        assert abs(bdd.level_of_var(b) - bdd.level_of_var(b + "'")) == 1
    # an existing manager is left as it is unless grouping is asked for
    assert not SymbolicContext(bdd=bdd)._group
    assert SymbolicContext(bdd=bdd, group_pairs=True)._group
    assert not SymbolicContext("cudd", group_pairs=False)._group
