"""Minimality, HOA / JSON / DOT round trips, and malformed input errors."""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings

from mbds_formal.automata import (
    SafetyAutomaton,
    counterexample,
    equivalent,
    is_minimal,
    minimize,
    translate,
)
from mbds_formal.automata.dot import to_dot
from mbds_formal.automata.hoa import read_hoa, to_hoa
from mbds_formal.automata.jsonio import from_json, to_dict, to_json
from mbds_formal.errors import FormatError
from mbds_formal.ltl.ast import AP, BinOp, Bounded, Cmp, Const, Int, Not, UnOp, Var
from tests.strategies import safety_formulas

from .oracle import explicit_minimal_size, transition_table

a, b = AP("a"), AP("b")
SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _explicit_min(aut: SafetyAutomaton) -> int:
    delta = transition_table(aut, list(aut.atoms))
    return explicit_minimal_size(delta, [s != aut.sink for s in aut.states], aut.initial)


@SETTINGS
@given(safety_formulas(max_leaves=7))
def test_translation_is_minimal(f) -> None:  # type: ignore[no-untyped-def]
    aut = translate(f)
    m = minimize(aut)
    assert m.num_states == aut.num_states, (f, aut, m)
    assert equivalent(aut, m)
    assert is_minimal(aut)
    # independent explicit Moore minimisation of the transition table agrees
    assert _explicit_min(aut) == aut.num_states, f


@SETTINGS
@given(safety_formulas(max_leaves=7))
def test_hoa_round_trip(f) -> None:  # type: ignore[no-untyped-def]
    aut = translate(f)
    for keep in (False, True):
        text = to_hoa(aut, keep_sink=keep)
        back = read_hoa(text)
        assert counterexample(aut, back) is None, (f, text)
        assert minimize(back).num_states == aut.num_states, text


@SETTINGS
@given(safety_formulas(max_leaves=7))
def test_json_round_trip(f) -> None:  # type: ignore[no-untyped-def]
    aut = translate(f)
    back = from_json(to_json(aut))
    assert back.atoms == aut.atoms
    assert (back.num_states, back.initial, back.sink) == (aut.num_states, aut.initial, aut.sink)
    assert equivalent(aut, back)
    assert to_dict(back) == to_dict(aut)


def test_equivalent_detects_difference() -> None:
    g = translate(UnOp("G", a))
    gx = translate(BinOp("&", a, UnOp("X", UnOp("G", a))))
    assert equivalent(g, gx)
    w = counterexample(g, translate(UnOp("G", BinOp("|", a, b))))
    assert w is not None and len(w) == 1 and w[0]["a"] is False


def test_hoa_output_is_spot_monitor() -> None:
    aut = translate(UnOp("G", BinOp("->", a, UnOp("X", b))))
    text = to_hoa(aut)
    assert text.startswith("HOA: v1\n")
    for line in ("acc-name: all", "Acceptance: 0 t", 'AP: 2 "a" "b"', "States: 2"):
        assert line in text.splitlines(), text
    assert "properties: trans-labels explicit-labels state-acc deterministic" in text
    assert "complete" not in text  # the sink is dropped: a violation is a missing edge
    assert "complete" in to_hoa(aut, keep_sink=True)


def test_hoa_reads_spot_style_inputs() -> None:
    # a Spot monitor for G(a -> X b) with an alias, comments and a controllable AP
    text = """HOA: v1
name: "G(a -> Xb)" /* comment */
States: 2
Start: 0
AP: 2 "a" "b"
Alias: @a 0
controllable-AP: 1
acc-name: all
Acceptance: 0 t
properties: trans-labels explicit-labels state-acc deterministic
--BODY--
State: 0
[!@a] 0
[@a] 1
State: 1
[!0&1] 0
[0&1] 1
--END--
"""
    aut = read_hoa(text, file="m.hoa")
    assert aut.controllable == (1,)
    assert equivalent(aut, translate(UnOp("G", BinOp("->", a, UnOp("X", b)))))
    # implicit labels, state labels, Buchi with all states accepting
    implicit = """HOA: v1
States: 1
Start: 0
AP: 1 "a"
Acceptance: 1 Inf(0)
--BODY--
State: 0 {0}
0
0
--END--
"""
    assert read_hoa(implicit).sink is None
    state_labels = """HOA: v1
States: 2
Start: 0
AP: 1 "a"
Acceptance: 0 t
--BODY--
State: [0] 0
0
State: [t] 1
1
--END--
"""
    assert equivalent(read_hoa(state_labels), translate(UnOp("G", a)))


@pytest.mark.parametrize(
    ("text", "line", "col", "words"),
    [
        ("HOA: v2\n", 1, 6, "version"),
        (
            'HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\n--BODY--\nState: 0\n[0 & ] 0\n--END--\n',
            7,
            6,
            "label",
        ),
        ('HOA: v1\nStates: 1\nStart: 0\nAP: 2 "a"\n--BODY--\n--END--\n', 4, 1, "AP"),
        (
            'HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\n--BODY--\nState: 0\n[0] 0\n[t] 0\n--END--\n',
            8,
            5,
            "determin",
        ),
        (
            'HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\n--BODY--\nState: 0\n[3] 0\n--END--\n',
            7,
            2,
            "out of range",
        ),
        (
            'HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\n--BODY--\nState: 0\n[0] 0 & 0\n--END--\n',
            7,
            7,
            "altern",
        ),
        ('HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\n--BODY--\nState: 0\n[0] 0\n', 8, 1, "--END--"),
        (
            'HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\n--BODY--\nState: 0\n[0] 0 $\n--END--\n',
            7,
            7,
            "character",
        ),
        ("HOA: v1\nStates: 1\nStart: 0\nAP: 0\nFoo: 1\n--BODY--\n--END--\n", 5, 1, "Foo"),
    ],
)
def test_malformed_hoa_positions(text: str, line: int, col: int, words: str) -> None:
    with pytest.raises(FormatError) as ei:
        read_hoa(text, file="bad.hoa")
    e = ei.value
    assert (e.file, e.line, e.column) == ("bad.hoa", line, col), str(e)
    assert words.lower() in str(e).lower(), str(e)
    assert str(e).startswith(f"bad.hoa:{line}:{col}: ")


def test_hoa_rejects_non_trivial_acceptance() -> None:
    text = (
        'HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\nAcceptance: 1 Inf(0)\n--BODY--\n'
        "State: 0\n[0] 0 {0}\n[!0] 0\n--END--\n"
    )
    with pytest.raises(FormatError) as ei:
        read_hoa(text, file="x.hoa")
    assert ei.value.line == 5 and "all-accepting" in str(ei.value)


def test_json_errors() -> None:
    aut = translate(UnOp("G", Cmp("!=", Var("x"), Int(1))))
    good = to_dict(aut)
    with pytest.raises(FormatError) as ei:
        from_json('{"format": "mbds-safety-automaton",\n "version": 1,,}', file="a.json")
    assert (ei.value.line, ei.value.column) == (2, 15)
    for field, value, words in [
        ("version", 2, "version"),
        ("format", "other", "format"),
        ("states", -1, "states"),
        ("initial", 5, "initial"),
        ("edges", [[0, "0 &", 0]], "edges[0][1]"),
        ("edges", [[0, "t", 1], [1, "t", 0]], "not absorbing"),
        ("edges", [[0, "0", 0], [1, "t", 1]], "not complete"),
        ("edges", [[0, "t", 0], [0, "0", 1], [1, "t", 1]], "overlapping"),
        ("atoms", [{"cmp": "~", "lhs": {"var": "x"}, "rhs": {"int": 1}}], "atoms[0]"),
    ]:
        bad = {**good, field: value}
        with pytest.raises(FormatError) as ei:
            from_json(json.dumps(bad), file="a.json")
        assert words in str(ei.value), (field, str(ei.value))
        assert str(ei.value).startswith("a.json: invalid safety automaton JSON")
    bad = dict(good)
    del bad["edges"]
    with pytest.raises(FormatError, match="missing field 'edges'"):
        from_json(json.dumps(bad))


def test_json_cmp_atoms_round_trip() -> None:
    x = Cmp("<=", Var("x"), Int(3))
    f = UnOp("G", BinOp("->", AP("req"), Bounded("F", 0, 2, x)))
    aut = translate(f)
    back = from_json(to_json(aut))
    assert back.atoms == aut.atoms and equivalent(aut, back)


def test_dot_output() -> None:
    aut = translate(UnOp("G", BinOp("->", a, UnOp("X", Not(Cmp("=", Var("pos0"), Var("pos1")))))))
    dot = to_dot(aut)
    assert dot.startswith("digraph")
    assert 'label="sink"' in dot and "pos0 = pos1" in dot and "__init -> 0" in dot
    assert 'label="sink"' not in to_dot(aut, show_sink=False)
    assert to_dot(translate(Const(True))).count("->") == 2


def test_spot_backend() -> None:
    from mbds_formal.automata.spot_backend import import_spot
    from mbds_formal.errors import BackendError

    f = UnOp("G", BinOp("->", a, Bounded("F", 0, 2, b)))
    try:
        import_spot()
    except BackendError:
        # Spot's absence is reported when Spot is asked for, typed, saying what to do
        with pytest.raises(BackendError, match=r"Spot is not installed: `import spot` failed"):
            translate(f, backend="spot")
        pytest.skip("Spot's Python bindings (import spot) are not installed")
    for g in (f, UnOp("G", a), BinOp("W", a, b), Const(True), Const(False)):
        ours, spots = translate(g), translate(g, backend="spot")
        assert equivalent(ours, spots) and ours.num_states == spots.num_states, g


def test_missing_spot_is_reported_only_when_asked_for(monkeypatch: pytest.MonkeyPatch) -> None:
    """With ``import spot`` failing, the builtin translator and the readers work, and asking
    for Spot gives one typed error naming what is missing and the two ways out."""
    import builtins

    from mbds_formal.errors import BackendError

    real_import = builtins.__import__

    def no_spot(name: str, *args: object, **kw: object) -> object:
        if name == "spot" or name.startswith("spot."):
            raise ImportError("No module named 'spot'")
        return real_import(name, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(builtins, "__import__", no_spot)
    f = UnOp("G", BinOp("->", a, UnOp("X", b)))
    aut = translate(f)
    assert read_hoa(to_hoa(aut)).num_states == aut.num_states
    with pytest.raises(BackendError) as e:
        translate(f, backend="spot")
    msg = str(e.value)
    assert "Spot is not installed" in msg and "`import spot` failed" in msg
    assert "backend='builtin'" in msg and "spot.lre.epita.fr" in msg
    assert "\n" not in msg


def test_unknown_backend() -> None:
    from mbds_formal.errors import BackendError

    with pytest.raises(BackendError, match="unknown"):
        translate(a, backend="ltl3ba")  # type: ignore[arg-type]


def test_deeply_nested_labels_and_guards_read_without_recursion():
    from mbds_formal.automata import from_json, read_hoa, to_json, translate
    from mbds_formal.ltl import parse_formula

    deep = "(" * 3000 + "!" * 3001 + "0" + ")" * 3000
    hoa = (
        'HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\nacc-name: all\nAcceptance: 0 t\n'
        f"--BODY--\nState: 0\n[{deep} & (0 | !0)] 0\n--END--\n"
    )
    aut = read_hoa(hoa)
    assert aut.num_states == 2  # G !a: one live state and the sink
    doc = json.loads(to_json(translate(parse_formula("G a"))))
    doc["edges"] = [[s, "(" * 3000 + g + ")" * 3000, d] for s, g, d in doc["edges"]]
    assert from_json(json.dumps(doc)).num_states == 2


@pytest.mark.parametrize(
    "guard", ["0 | 1 & 2", "!(0 & (1 | !2))", "!!0 & (t | f) & !(!(1))", "((0)) | 2 & !1 | f"]
)
def test_hoa_and_json_read_one_label_syntax(guard: str) -> None:
    """HOA labels and JSON guards go through one parser (``automata.labels``): the same
    guard text gives the same automaton either way, ``&`` binding tighter than ``|``."""
    hoa = (
        'HOA: v1\nStates: 1\nStart: 0\nAP: 3 "a" "b" "c"\nacc-name: all\nAcceptance: 0 t\n'
        f"--BODY--\nState: 0\n[{guard}] 0\n--END--\n"
    )
    doc = {
        "format": "mbds-safety-automaton", "version": 1, "name": None,
        "atoms": [{"ap": "a"}, {"ap": "b"}, {"ap": "c"}],
        "states": 2, "initial": 0, "sink": 1,
        "edges": [[0, guard, 0], [0, f"!({guard})", 1], [1, "t", 1]],
    }  # fmt: skip
    from_hoa, from_js = read_hoa(hoa), from_json(json.dumps(doc))
    assert equivalent(from_hoa, from_js)
    ev = {"0 | 1 & 2": lambda x, y, z: x or (y and z)}.get(guard)
    if ev is not None:  # precedence, against Python's reading of the same expression
        for letter in from_js.letters():
            assert (from_js.step(0, letter) == 0) == ev(*letter)
