"""The backend helpers: the one BDD conjunction, and errors that drop the frames holding
BDD nodes."""

from __future__ import annotations

import traceback

import pytest

from mbds_formal.errors import FormatError
from mbds_formal.symbolic.backend import conjoin, drops_frames_on_error, new_manager


def test_conjoin(backend):
    bdd = new_manager(backend)
    bdd.declare("a", "b")
    a, b = bdd.var("a"), bdd.var("b")
    assert conjoin(bdd, []) == bdd.true
    assert conjoin(bdd, [a]) == a
    assert conjoin(bdd, iter([a, b, a])) == a & b


def test_an_error_leaves_without_the_frames_that_held_nodes(backend):
    bdd = new_manager(backend)
    bdd.declare("x")

    @drops_frames_on_error
    def build(flag: bool):
        u = bdd.var("x")  # a node held by this frame
        if flag:
            raise FormatError("bad input", file="f.txt", line=3, column=4, hint="fix it")
        return u

    assert build(False) == bdd.var("x")
    with pytest.raises(FormatError) as info:
        build(True)
    err = info.value
    assert (err.message, err.file, err.line, err.column, err.hint) == (
        "bad input",
        "f.txt",
        3,
        4,
        "fix it",
    )
    frames = [f.name for f in traceback.extract_tb(err.__traceback__)]
    assert "build" not in frames, frames  # the frame holding the node is gone
    assert err.__context__ is None


def test_other_exceptions_pass_unchanged():
    @drops_frames_on_error
    def boom():
        raise KeyError("k")

    with pytest.raises(KeyError):
        boom()
