"""Particle-world shield files (``mbds synth --env``): synthesis, the independent check,
the file format, and the CLI's refusals.

The check (:func:`~mbds_formal.shields.particle_files.verify`) uses the abstraction's
explicit successors, its collision predicate and the terminal condition's definition,
never the pair tables the shields decided with; it must pass every synthesized machine
and fail machines that answer a proposal unsafely.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.envs import adversary_v0, spread_v0
from mbds_formal.errors import FormatError
from mbds_formal.shields import particle_files as pf
from tests.cli.helpers import run


def _file(env_name: str, n: int, *, brake: bool, seed: int, duration: int = 1, start=None):
    make = spread_v0.parallel_env if env_name == "spread" else adversary_v0.parallel_env
    env = make(N=n, brake=brake, max_cycles=25)
    env.reset(seed=seed)
    pos, vel = env.concrete_state() if start is None else start
    ab = env.abstraction
    cells = ab.abstract((pos, vel))
    radius, machines = pf.synthesize(ab, cells, 2, duration=duration, terminal=True)
    sf = pf.ParticleShieldFile(
        env_name, n, brake, 25, {"kind": "given", **pf.abstraction_record(ab)}, 2, duration,
        True, radius, seed, np.asarray(pos).tolist(), np.asarray(vel).tolist(),
        tuple(tuple(int(x) for x in c) for c in cells), len(ab.actions(0)), machines,
    )  # fmt: skip
    return sf, ab


@settings(max_examples=12, deadline=None)
@given(
    env_name=st.sampled_from(["spread", "adversary"]),
    n=st.integers(2, 5),
    brake=st.booleans(),
    seed=st.integers(0, 10_000),
)
def test_synthesized_machines_pass_the_independent_check_and_round_trip(env_name, n, brake, seed):
    sf, ab = _file(env_name, n, brake=brake, seed=seed)
    assert sorted(a for mm in sf.machines for a in mm.group) == list(range(n))
    for mm in sf.machines:
        assert pf.verify(sf, mm, ab) is None
        assert len(mm.states) == 1  # duration 1: the answer at the start is what runs
    back = pf.loads(pf.dump_json(sf))
    assert back == sf


def _close_pair(brake: bool):
    """Two agents 0.8 apart on x, flying toward each other at 0.6 each: the shield must
    replace proposals that keep them on course."""
    pos = np.array([[-0.4, 0.0], [0.4, 0.0]])
    vel = np.array([[0.6, 0.0], [-0.6, 0.0]])
    return pos, vel


@pytest.mark.parametrize("brake", [True, False])
def test_the_check_fails_a_machine_that_passes_proposals_through(brake: bool):
    """The identity machine (every proposal executed) answers some proposal unsafely
    from a closing pair, and the check says which agents and why."""
    sf, ab = _file("spread", 2, brake=brake, seed=0, start=_close_pair(brake))
    (mm,) = [m for m in sf.machines if m.group == (0, 1)]
    assert pf.verify(sf, mm, ab) is None
    replaced = [(s, o, d, i) for s, o, d, i in mm.edges if any(c != o for c in i)]
    assert replaced, "the shield replaced nothing from a closing pair"
    mm.edges = [(0, c, -1, (c,)) for c in range(sf.actions**2)]
    found = pf.verify(sf, mm, ab)
    assert found is not None
    why = found[-1]
    assert "agents 0 and 1" in why and ("collide" in why or "terminal condition" in why), why


def test_the_check_finds_tampered_inputs_starts_and_successors():
    sf, ab = _file("adversary", 3, brake=True, seed=4, duration=2)
    big = max(sf.machines, key=lambda m: len(m.group))
    assert pf.verify(sf, big, ab) is None
    src, out, dst, inputs = big.edges[0]
    # an input dropped
    big.edges[0] = (src, out, dst, inputs[1:]) if len(inputs) > 1 else (src, out, dst, ())
    assert "inputs missing" in pf.verify(sf, big, ab)[-1]
    big.edges[0] = (src, out, dst, inputs)
    # a successor left out
    e = next(n for n, e in enumerate(big.edges) if isinstance(e[2], tuple) and len(e[2]) > 1)
    src, out, dst, inputs = big.edges[e]
    big.edges[e] = (src, out, dst[1:], inputs)  # type: ignore[index]
    assert "successors are not the abstraction's" in pf.verify(sf, big, ab)[-1]
    big.edges[e] = (src, out, dst, inputs)
    # another start
    t0, cells = big.states[0]
    big.states[0] = (t0, ((cells[0][0] + 1, *cells[0][1:]), *cells[1:]))
    assert "start state" in pf.verify(sf, big, ab)[-1]


def _doc(sf) -> dict:
    return json.loads(pf.dump_json(sf))


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda d: d.update(format="mbds-shield"), "$.format"),
        (lambda d: d.update(version=2), "unsupported version 2"),
        (lambda d: d["env"].update(name="tag"), "$.env.name"),
        (lambda d: d["env"].pop("brake"), "missing field 'brake'"),
        (lambda d: d.update(actions=7), "$.actions"),
        (lambda d: d.update(duration=3), "duration (3) in 1..k"),
        (lambda d: d["abstraction"].update(kind="guessed"), "$.abstraction.kind"),
        (lambda d: d["start"]["cells"].pop(), "$.start.cells"),
        (lambda d: d["machines"][0]["edges"].pop(), "inputs, expected"),
        (lambda d: d["machines"][0]["edges"][0].__setitem__(2, 7), "-1 or a list"),
        (lambda d: d["machines"][0]["states"][0].__setitem__(0, 1), "t = 1 outside"),
    ],
)
def test_malformed_files_are_refused_with_a_json_path(edit, words):
    sf, _ab = _file("spread", 2, brake=True, seed=1)
    doc = _doc(sf)
    edit(doc)
    with pytest.raises(FormatError, match=None) as e:
        pf.loads(json.dumps(doc), "f.json")
    assert words in str(e.value) and "f.json" in str(e.value), str(e.value)


def test_synth_check_and_inspect_from_the_cli(capsys, tmp_path: Path):
    out = tmp_path / "s.json"
    code, text, err = run(capsys, "synth", "--env", "spread", "--agents", "3", "--seed", "2",
                          "-o", out)  # fmt: skip
    assert code == 0, err
    assert "spread dynamic shields, k=2, seed 2" in text
    doc = json.loads(out.read_text())
    assert doc["format"] == "mbds-particle-shield" and doc["env"]["brake"] is True
    code, text, err = run(capsys, "check", out)
    assert code == 0, err
    assert "every proposal is answered with no collision" in text
    code, text, err = run(capsys, "inspect", out)
    assert code == 0 and "spread N=3, seed 2" in text, err
    code, text, err = run(capsys, "inspect", out, "-d")
    assert code == 0 and text.startswith("digraph shield") and "recompute" in text, err
    # an unsafe machine: exit 1 with the trace
    sf = pf.load(out)
    sf2, _ab = _file("spread", 2, brake=True, seed=0, start=_close_pair(True))
    mm = sf2.machines[0]
    mm.edges = [(0, c, -1, (c,)) for c in range(36)]
    bad = tmp_path / "bad.json"
    bad.write_text(pf.dump_json(sf2))
    code, text, err = run(capsys, "check", bad)
    assert code == 1 and text.startswith("VIOLATION in machine 0 (agents [0, 1])"), text
    assert sf.agents == 3


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--env", "spread", "--map", "ISR"], "--map is for the gridworld"),
        (["--env", "spread", "--scheme", "central"], "hold dynamic shields"),
        (["--env", "spread", "specs/mutex.ltl"], "collision spec built into"),
        (["--env", "spread", "--agents", "1"], ">= 2 on a particle world"),
        (["--env", "spread", "--k", "2", "--duration", "3"], "--duration must be in 1..k"),
        (["--env", "spread", "--model", "m.pt"], "add --no-brake"),
        (["--env", "tag"], "unknown env"),
        (["builtin", "--no-brake"], "--no-brake is for the particle worlds"),
        (["builtin", "--model", "m.pt"], "--model is for the particle worlds"),
        (["--env", "spread", "-o", "x.npz"], "JSON"),
        (["--env", "spread", "--duration", "2", "--max-states", "1"], "more than 1 states"),
    ],
)
def test_synth_refusals_are_one_line(capsys, tmp_path: Path, args, words):
    out = tmp_path / "x.json"
    argv = [tmp_path / a if a == "x.npz" else a for a in args]
    argv = argv if "-o" in args else [*argv, "-o", out]
    code, _text, err = run(capsys, "synth", *argv)
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists() and not (tmp_path / "x.npz").exists()


def test_check_refuses_a_model_for_a_given_abstraction(capsys, tmp_path: Path):
    out = tmp_path / "s.json"
    assert run(capsys, "synth", "--env", "adversary", "--agents", "2", "-o", out)[0] == 0
    code, _text, err = run(capsys, "check", out, "--model", tmp_path / "m.pt")
    assert code == 2 and "given abstraction" in err and len(err.strip().splitlines()) == 1
    code, _text, err = run(capsys, "check", out, "--depth", "3")
    assert code == 2 and "--depth" in err
