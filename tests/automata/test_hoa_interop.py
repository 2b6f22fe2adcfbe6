"""Issue 17, HOA items: what the HOA format allows and Spot writes, that we used to refuse.

The files are small ones written for these tests under ``tests/data/interop``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mbds_formal.automata import counterexample, equivalent, translate
from mbds_formal.automata.hoa import read_hoa
from mbds_formal.errors import FormatError
from mbds_formal.ltl.ast import AP, BinOp, Const, UnOp

DATA = Path(__file__).resolve().parent.parent / "data" / "interop"
a, b = AP("a"), AP("b")


def _read(name: str):  # noqa: ANN202
    path = DATA / name
    return read_hoa(path.read_text(), file=str(path))


def test_no_start_is_the_empty_language() -> None:
    """Item 4: without ``Start:`` no run exists (HOA spec), so every word is rejected."""
    aut = _read("no_start.hoa")
    assert aut.initial == aut.sink
    assert aut.rejects([{"a": True}]) and aut.rejects([{"a": False}])
    assert equivalent(aut, translate(Const(False)))
    assert not equivalent(aut, translate(UnOp("G", a)))


def test_v1_1_with_dotted_and_unknown_lowercase_headers() -> None:
    """Item 5: ``HOA: v1.1``, ``spot.highlight.edges:``, ``!complete`` are read; the
    automaton is G(a -> X b)."""
    aut = _read("spot_v11.hoa")
    assert aut.name == "G(a -> X b)"
    assert counterexample(aut, translate(UnOp("G", BinOp("->", a, UnOp("X", b))))) is None


def test_other_versions_and_unknown_capitalised_headers_are_still_refused() -> None:
    text = (DATA / "spot_v11.hoa").read_text()
    with pytest.raises(FormatError, match=r"version 'v2'.*v1 and v1\.1"):
        read_hoa(text.replace("v1.1", "v2", 1))
    with pytest.raises(FormatError, match="unsupported HOA header Spot.extra"):
        read_hoa(text.replace("tool:", "Spot.extra:", 1))


def test_comments_nest() -> None:
    """Item 6: ``/* a /* b */ c */`` is one comment; the edge inside it is not read."""
    aut = _read("nested_comments.hoa")
    assert equivalent(aut, translate(UnOp("G", a)))
    with pytest.raises(FormatError, match="unterminated comment") as e:
        read_hoa("HOA: v1 /* a /* b */\nStates: 1\n", file="c.hoa")
    assert (e.value.line, e.value.column) == (1, 9)


def test_comment_lines_are_counted() -> None:
    text = "HOA: v1 /* one\n two /* three\n */ four */\nStates: 1\nStart: 7\n--BODY--\n--END--\n"
    with pytest.raises(FormatError) as e:
        read_hoa(text, file="c.hoa")
    assert e.value.line == 5


def test_start_given_twice_is_one_initial_state() -> None:
    """Item 7: ``Start: 0`` twice is one initial state; two different ones are refused."""
    aut = _read("start_twice.hoa")
    assert equivalent(aut, translate(a))
    text = (
        (DATA / "start_twice.hoa").read_text().replace("Start: 0\nStart: 0", "Start: 0\nStart: 1")
    )
    with pytest.raises(FormatError, match="Start: 1 after Start: 0.*not deterministic") as e:
        read_hoa(text, file="s.hoa")
    assert (e.value.line, e.value.column) == (4, 8)
