"""Spec files: params, arrays, definitions, forall, continuation lines, type errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from mbds_formal.errors import SpecError
from mbds_formal.ltl.ast import AP, BoolDomain, Cmp, Const, EnumDomain, EnumLit, Int, IntRange, Var
from mbds_formal.ltl.classify import check_safety, conjuncts, is_syntactic_safety
from mbds_formal.ltl.parser import parse_formula
from mbds_formal.ltl.printer import to_string
from mbds_formal.ltl.spec import load_spec, parse_spec

SPECS = sorted((Path(__file__).parents[2] / "specs").glob("*.ltl"))


def test_specs_folder_is_not_empty() -> None:
    names = {p.name for p in SPECS}
    assert {
        "collision.ltl",
        "obstacles.ltl",
        "bounded_response.ltl",
        "geofence.ltl",
        "mutex.ltl",
    } <= names


@pytest.mark.parametrize("path", SPECS, ids=[p.name for p in SPECS])
def test_every_spec_parses_and_is_safety(path) -> None:
    spec = load_spec(path)
    assert spec.formulas
    for sf in spec.formulas:
        assert is_syntactic_safety(sf.formula), sf.name
        check_safety(sf.formula)
        # printing and parsing again (without declarations) gives the same formula back
        if not any(isinstance(t, EnumLit) for t in _terms(sf.formula)):
            assert parse_formula(to_string(sf.formula)) == sf.formula


def _terms(f):
    from mbds_formal.ltl.ast import Arith, subformulas

    for g in subformulas(f):
        if isinstance(g, Cmp):
            stack = [g.lhs, g.rhs]
            while stack:
                t = stack.pop()
                yield t
                if isinstance(t, Arith):
                    stack += [t.lhs, t.rhs]


def test_collision_expands_to_one_conjunct_per_pair() -> None:
    spec = load_spec(Path(__file__).parents[2] / "specs" / "collision.ltl")
    assert spec.params == {"N": 4, "SIDE": 4}
    assert spec.arrays == {"act": 4, "pos": 4}
    assert spec.domains()["pos3"] == IntRange(0, 15)
    assert spec.variables["act0"].domain == EnumDomain(("stay", "up", "down", "left", "right"))
    assert spec.variables["pos2"].owner == "output" and spec.variables["pos2"].array == "pos"
    assert spec.inputs() == ["act0", "act1", "act2", "act3"]
    (g,) = spec.guarantees()
    parts = conjuncts(g.formula)
    assert len(parts) == 6
    assert to_string(parts[0], full_parens=False) == "G !(pos0 = pos1)"
    assert to_string(parts[-1], full_parens=False) == "G !(pos2 = pos3)"


def test_collision_for_twelve_agents() -> None:
    text = (
        "param N = 12\noutput pos[N] : 0..143\n"
        "guarantee forall i, j in 0..N-1, i < j: G(pos[i] != pos[j])\n"
    )
    assert len(conjuncts(parse_spec(text).formulas[0].formula)) == 66


SPEC = """\
# a small spec exercising everything
param N = 3
param K = N * 2 - 1          # 5
param L = [1, K]
input  a : {stay, up, down}
output x : 0..K + 2
output y : 0..7
output grant : bool
output p[N] : bool
define near(i) := x + i <= y
define busy := grant & p[0]
define resp(q, r) := G(q -> F[0..K] r)
assume a_init: a = stay
guarantee g1: G(near(1) | busy)
guarantee resp(grant, p1)
guarantee forall i in 0..N-1:
    forall k in L: G(p[i] -> x != k)
guarantee long: G(x <= 6 &
y >= 0)
guarantee G(a != down -> X !grant)
"""


def test_a_spec_with_everything() -> None:
    s = parse_spec(SPEC, "t.ltl")
    assert s.params == {"N": 3, "K": 5}
    assert s.lists == {"L": (1, 5)}
    assert s.domains() == {
        "a": EnumDomain(("stay", "up", "down")),
        "x": IntRange(0, 7),
        "y": IntRange(0, 7),
        "grant": BoolDomain(),
        "p0": BoolDomain(),
        "p1": BoolDomain(),
        "p2": BoolDomain(),
    }
    names = [f.name for f in s.formulas]
    assert names == ["a_init", "g1", "guarantee_2", "guarantee_3", "long", "guarantee_5"]
    assert [f.name for f in s.assumptions()] == ["a_init"]
    f = {sf.name: sf.formula for sf in s.formulas}
    assert f["a_init"] == Cmp("=", Var("a"), EnumLit("stay"))
    assert to_string(f["g1"], full_parens=False) == "G(x + 1 <= y | grant & p0)"
    assert to_string(f["guarantee_2"], full_parens=False) == "G(grant -> F[0..5] p1)"
    assert len(conjuncts(f["guarantee_3"])) == 6
    assert to_string(f["long"], full_parens=False) == "G(x <= 6 & y >= 0)"
    assert f["g1"].pos.line == 14 and s.formulas[1].pos == f["g1"].pos.__class__(14, 11, "t.ltl")
    # a folded parameter keeps the position of its name
    assert f["guarantee_2"].arg.rhs.lo == 0 and isinstance(f["a_init"].rhs, EnumLit)


def test_declared_names_are_not_split_by_spot_lexing() -> None:
    s = parse_spec("output c : {RED, GREEN}\noutput Fast : bool\nguarantee G(Fast -> c = GREEN)\n")
    f = s.formulas[0].formula
    assert f.arg.lhs == AP("Fast") and f.arg.rhs == Cmp("=", Var("c"), EnumLit("GREEN"))
    # undeclared words still follow Spot: Ga is G a
    s = parse_spec("output a : bool\nguarantee Ga\n")
    assert to_string(s.formulas[0].formula) == "G a"


def test_bool_variables_are_aps_and_constants_fold() -> None:
    s = parse_spec("param N = 2\noutput b : bool\nguarantee G(b | N > 1)\n")
    assert s.formulas[0].formula.arg.lhs == AP("b")
    assert s.formulas[0].formula.arg.rhs == Const(True)
    s = parse_spec("param N = 2\noutput x : 0..3\nguarantee G(x != N + 1)\n")
    assert s.formulas[0].formula.arg == Cmp("!=", Var("x"), Int(3))


# (spec text, line, column, fragment of the message)
SPEC_ERRORS = [
    ("output x : 0..7\nguarantee G(z = 1)\n", 2, 13, "unknown variable 'z'"),
    ("output x : 0..7\nguarantee G(x = 9)\n", 2, 17, "value 9 is out of the domain of x (0..7)"),
    ("output x : 0..7\nguarantee G(x + 1 = 9)\n", 2, 21, "out of the range 1..8"),
    ("output c : {RED, GREEN}\nguarantee G(c = PURPLE)\n", 2, 17, "unknown variable 'PURPLE'"),
    (
        "output c : {RED, GREEN}\noutput d : {PURPLE}\nguarantee G(c != PURPLE)\n",
        3,
        18,
        "'PURPLE' is not a value of c : {RED, GREEN}",
    ),
    ("output b : bool\nguarantee G(b = 1)\n", 2, 13, "'b' is a boolean variable"),
    ("output c : {RED}\noutput x : 0..3\nguarantee G(c = x)\n", 3, 17, "type mismatch"),
    ("output c : {RED}\nguarantee G(c + 1 = RED)\n", 2, 13, "arithmetic on enum 'c'"),
    ("output c : {RED}\nguarantee G(c < RED)\n", 2, 15, "enum values are unordered"),
    ("output x : 0..3\nguarantee G(x)\n", 2, 13, "'x' is a variable of domain 0..3, not a formula"),
    (
        "output x : 0..3\noutput x : bool\n",
        2,
        8,
        "duplicate declaration of 'x' (first declared at 1:8)",
    ),
    ("param N = 2\noutput N : bool\n", 2, 8, "duplicate declaration of 'N'"),
    ("output p[2] : bool\noutput p1 : bool\n", 2, 8, "duplicate declaration of 'p1'"),
    ("output M : bool\n", 1, 8, "'M' cannot be used"),
    ("output true : bool\n", 1, 8, "'true' cannot be used"),
    (
        "output x : 0..3\nguarantee G(x = 1 &\n  (x = 2)\n",
        2,
        12,
        "'(' opened at 2:12 is never closed",
    ),
    ("output x : 0..3\nguarantee G(x = 1))\n", 2, 19, "')' at 2:19 has no matching '('"),
    ("output x : 0..3\nguarantee G(x = 1 % 2)\n", 2, 19, "unknown character '%'"),
    ("output a : bool\nguarantee G(a until a)\n", 2, 15, "unknown operator 'until'"),
    ("output p[2] : bool\nguarantee G p[2]\n", 2, 15, "index 2 out of range for array p[2]"),
    ("output p[2] : bool\nguarantee G p\n", 2, 13, "'p' is an array of 2"),
    ("param N = 2\nparam M = N + K\n", 2, 15, "unknown variable 'K'"),
    ("output x : 3..1\n", 1, 15, "empty domain 3..1"),
    ("output x 0..3\n", 1, 10, "expected ':'"),
    ("grant : bool\n", 1, 1, "unknown statement 'grant'"),
    ("  output x : bool\n", 1, 3, "indented line outside a statement"),
    (
        "output a : bool\ndefine d(i) := a\nguarantee G d(1, 2)\n",
        3,
        13,
        "d takes 1 argument(s), given 2",
    ),
    ("output a : bool\nguarantee g: G a\nguarantee g: a\n", 3, 11, "duplicate formula name 'g'"),
    ("output a : bool\nguarantee forall a in 0..1: a\n", 2, 18, "shadows a declared name"),
    ("output a : bool\nguarantee\n", 2, 10, "missing formula"),
]


@pytest.mark.parametrize("text,line,col,msg", SPEC_ERRORS, ids=[e[3][:40] for e in SPEC_ERRORS])
def test_spec_errors(text, line, col, msg) -> None:
    with pytest.raises(SpecError) as ei:
        parse_spec(text, "bad.ltl")
    e = ei.value
    assert msg in e.message, e.message
    assert (e.file, e.line, e.column) == ("bad.ltl", line, col), str(e)
    src_line = text.splitlines()[line - 1]
    assert e.caret() == f"{src_line}\n{' ' * (col - 1)}^"


def test_load_spec_missing_file(tmp_path) -> None:
    with pytest.raises(SpecError) as ei:
        load_spec(tmp_path / "nope.ltl")
    assert "cannot read spec file" in str(ei.value)
