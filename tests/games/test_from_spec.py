"""GR(1) games from spec files (``mbds_formal.games.from_spec``, ``mbds solve SPEC.ltl``).

Three independent checks of the reduction:

- the arena emitted as ``.slugsin`` (``--emit slugsin``) and read back by the slugs
  reader has the same verdict and the same winning region (over the valid states)
  as the arena built from the ``.ltl`` file, on every example and on 300 generated
  specs with safety monitors; omega solves the ``.slugsin`` side of a subset;
- every strategy extracted from an ``.ltl`` spec is model-checked in closed loop
  against the spec's own automata, stepped explicitly (guards evaluated on the
  spec's variables, the arena's monitor variables ignored): no guarantee automaton
  reaches its sink while every assumption automaton is alive, every input the
  assumptions allow is answered, and no cycle meets every assumption's justice
  while missing a guarantee's;
- bad input is one positioned line and exit 2.
"""

from __future__ import annotations

import io
import itertools
import json
import random
from contextlib import redirect_stdout

import networkx as nx
import pytest

from mbds_formal.automata.dfa import copy_guard
from mbds_formal.automata.translate import translate
from mbds_formal.games.explicit import eval_formula
from mbds_formal.games.from_spec import SpecGame, load_spec_game, spec_game, split_instances
from mbds_formal.games.gr1 import solve_gr1
from mbds_formal.games.slugs import parse_slugsin, write_slugsin
from mbds_formal.games.strategy import enumerate_strategy, extract_strategy
from mbds_formal.games.structured import read_structuredslugs
from mbds_formal.ltl.ast import BoolDomain, EnumDomain, IntRange, UnOp, atoms
from mbds_formal.ltl.classify import gr1_kind
from mbds_formal.ltl.spec import parse_spec
from mbds_formal.symbolic.care import care_set
from tests.cli.helpers import run
from tests.conftest import REPO

EXAMPLES = REPO / "solvers" / "examples"
LTL_EXAMPLES = sorted(EXAMPLES.glob("*.ltl")) + sorted((EXAMPLES / "unrealizable").glob("*.ltl"))


# ------------------------------------------------------------------ the cross-check


def cross_check(sg: SpecGame) -> bool:
    """Solve the arena and its emitted ``.slugsin``; assert same verdict and region."""
    game = sg.game
    res = solve_gr1(game, reorder="never")
    text = write_slugsin(game)
    other = parse_slugsin(text, "cudd", reorder=False)
    res2 = solve_gr1(other, reorder="never")
    assert res.realizable == res2.realizable, text
    inv = copy_guard(game.state_invariant, other.bdd, {b: b for b in game.ctx.bits()})
    ours = copy_guard(res.winning, other.bdd, {b: b for b in game.ctx.bits()})
    assert ours == res2.winning & inv, text
    return res.realizable


@pytest.mark.parametrize("path", LTL_EXAMPLES, ids=lambda p: p.name)
def test_examples_agree_with_their_emitted_slugsin(path):
    cross_check(load_spec_game(path, "cudd"))


def test_example_verdicts():
    verdict = {p.name: solve_gr1(load_spec_game(p).game).realizable for p in LTL_EXAMPLES}
    assert verdict == {
        "arbiter.ltl": True,
        "arbiter_unrealizable.ltl": False,
        "bounded_response_arbiter.ltl": True,
        "busy_response.ltl": False,
        "immediate_mutex.ltl": False,
        "starved_client.ltl": False,
    }
    # the arbiters in our language decide as their slugs versions do
    for name in ("arbiter", "arbiter_unrealizable"):
        slugs = solve_gr1(read_structuredslugs(EXAMPLES / f"{name}.structuredslugs"))
        assert slugs.realizable == verdict[f"{name}.ltl"]


def test_bounded_response_needs_monitors():
    sg = load_spec_game(EXAMPLES / "bounded_response_arbiter.ltl")
    assert [m.var for m in sg.monitors] == ["_m0_response", "_m1_response", "_m2_response"]
    assert all(m.owner == "sys" for m in sg.monitors)
    assert {p.role for p in sg.pieces} == {"init", "invariant", "transition", "justice", "monitor"}


# ------------------------------------------------------------------ generated specs

_INPUTS = [("a", "bool"), ("b", "bool"), ("c", "0..2")]
_OUTPUTS = [("x", "bool"), ("y", "bool"), ("z", "0..2")]


def _lit(rng: random.Random, names: list[tuple[str, str]]) -> str:
    n, d = rng.choice(names)
    if d == "bool":
        return n if rng.random() < 0.6 else f"!{n}"
    return f"{n} {rng.choice(['=', '!='])} {rng.randrange(3)}"


def generated_spec(seed: int) -> str:
    """A small GR(1) spec with safety monitors on both sides (seeded)."""
    rng = random.Random(seed)
    ins = rng.sample(_INPUTS, rng.randint(1, 2))
    outs = rng.sample(_OUTPUTS, rng.randint(1, 2))
    both = ins + outs
    lines = [f"input {n} : {d}" for n, d in ins] + [f"output {n} : {d}" for n, d in outs]
    assume = [
        lambda: f"GF {_lit(rng, ins)}",
        lambda: f"G({_lit(rng, ins)} -> X {_lit(rng, ins)})",
        lambda: f"G({_lit(rng, both)} -> X {_lit(rng, ins)})",
        lambda: f"G({_lit(rng, ins)} -> X X {_lit(rng, ins)})",
        lambda: f"G({_lit(rng, both)} -> F[0..{rng.randint(1, 2)}] {_lit(rng, ins)})",
    ]
    guarantee = [
        lambda: _lit(rng, outs),
        lambda: f"G({_lit(rng, both)} -> {_lit(rng, outs)})",
        lambda: f"G({_lit(rng, both)} -> X {_lit(rng, outs)})",
        lambda: f"G({_lit(rng, both)} -> F[0..{rng.randint(1, 3)}] {_lit(rng, outs)})",
        lambda: f"{_lit(rng, outs)} W {_lit(rng, both)}",
        lambda: f"G({_lit(rng, both)} -> X X {_lit(rng, outs)})",
        lambda: f"G({_lit(rng, outs)} -> X !({_lit(rng, outs)}))",
        lambda: f"GF {_lit(rng, both)}",
    ]
    for _ in range(rng.randint(0, 2)):
        lines.append(f"assume {rng.choice(assume)()}")
    for _ in range(rng.randint(1, 5)):
        lines.append(f"guarantee {rng.choice(guarantee)()}")
    return "\n".join(lines) + "\n"


def _spec_game(text: str, name: str = "gen.ltl") -> SpecGame:
    return spec_game(parse_spec(text, name), "cudd", lines=text.splitlines())


def test_generated_specs_agree_with_their_emitted_slugsin():
    verdicts, monitors = [], 0
    for seed in range(300):
        sg = _spec_game(generated_spec(seed))
        monitors += len(sg.monitors)
        verdicts.append(cross_check(sg))
    # the generator covers both verdicts and carries monitors on both sides
    assert 60 < sum(verdicts) < 290, sum(verdicts)
    assert monitors > 300


def test_emitted_slugsin_matches_omega_on_a_subset():
    ogr1 = pytest.importorskip("omega.games.gr1", reason="omega is in the bench extra")
    from mbds_formal.bench.gr1 import omega_automaton

    for seed in range(0, 300, 7):
        sg = _spec_game(generated_spec(seed))
        res = solve_gr1(sg.game, reorder="never")
        aut, game = omega_automaton(write_slugsin(sg.game))
        with redirect_stdout(io.StringIO()):
            z, _, _ = ogr1.solve_streett_game(aut)
            ok = ogr1.is_realizable(z, aut)
        assert ok == res.realizable, seed
        inv = copy_guard(sg.game.state_invariant, game.bdd, {b: b for b in sg.game.ctx.bits()})
        assert copy_guard(res.winning, game.bdd, {b: b for b in sg.game.ctx.bits()}) == z & inv


@pytest.mark.parametrize("path", LTL_EXAMPLES, ids=lambda p: p.name)
def test_examples_match_omega(path):
    """Every example, the unrealizable ones included: omega, solving the emitted
    ``.slugsin`` in its own BDD manager, gives our verdict and winning region."""
    ogr1 = pytest.importorskip("omega.games.gr1", reason="omega is in the bench extra")
    from mbds_formal.bench.gr1 import omega_automaton

    sg = load_spec_game(path, "cudd")
    res = solve_gr1(sg.game, reorder="never")
    aut, game = omega_automaton(write_slugsin(sg.game))
    with redirect_stdout(io.StringIO()):
        z, _, _ = ogr1.solve_streett_game(aut)
        ok = ogr1.is_realizable(z, aut)
    assert ok == res.realizable
    assert res.realizable == (
        path.parent.name != "unrealizable" and "unrealizable" not in path.name
    )
    inv = copy_guard(sg.game.state_invariant, game.bdd, {b: b for b in sg.game.ctx.bits()})
    assert copy_guard(res.winning, game.bdd, {b: b for b in sg.game.ctx.bits()}) == z & inv


# ------------------------------------------------------------------ closed loop


def _values(d: object) -> list:
    if isinstance(d, BoolDomain):
        return [False, True]
    if isinstance(d, IntRange):
        return list(range(d.lo, d.hi + 1))
    assert isinstance(d, EnumDomain)
    return list(d.values)


def check_closed_loop(sg: SpecGame, *, max_nodes: int = 5000) -> int:
    """Model-check the extracted strategy against the spec's own automata (explicit).

    Returns the number of product states explored.
    """
    spec = sg.spec
    domains = spec.domains()
    safety: dict[str, list] = {"assume": [], "guarantee": []}
    justice: dict[str, list] = {"assume": [], "guarantee": []}
    for sf in [*spec.assumptions(), *sg.guarantees]:
        for inst in split_instances(sf.formula):
            if gr1_kind(inst) == "justice":
                assert isinstance(inst, UnOp) and isinstance(inst.arg, UnOp)
                justice[sf.kind].append(inst.arg.arg)
            else:
                safety[sf.kind].append(translate(inst, care=care_set(atoms(inst), domains)))
    res = solve_gr1(sg.game)
    assert res.realizable
    graph = enumerate_strategy(extract_strategy(res), max_nodes=max_nodes)
    names = list(spec.variables)
    ins, outs = spec.inputs(), spec.outputs()

    def step(auts: list, qs: tuple, val: dict) -> tuple:
        return tuple(
            a.step(q, [bool(eval_formula(x, val)) for x in a.atoms])  # type: ignore[arg-type]
            for a, q in zip(auts, qs, strict=True)
        )

    def alive(auts: list, qs: tuple) -> bool:
        return all(q != a.sink for a, q in zip(auts, qs, strict=True))

    def allowed(qa: tuple | None, xs: tuple) -> bool:
        """The assumptions survive the next inputs ``xs`` whatever the outputs."""
        for ys in itertools.product(*(_values(domains[n]) for n in outs)):
            val = dict(zip(ins + outs, xs + ys, strict=True))
            start = tuple(a.initial for a in safety["assume"]) if qa is None else qa
            if not alive(safety["assume"], step(safety["assume"], start, val)):
                return False
        return True

    all_inputs = list(itertools.product(*(_values(domains[n]) for n in ins)))
    prod = nx.DiGraph()
    todo = []
    init_inputs = set()
    for n, d in graph.nodes(data=True):
        if d["initial"]:
            val = {k: d["state"][k] for k in names}
            init_inputs.add(tuple(val[k] for k in ins))
            key = (
                n,
                step(safety["guarantee"], tuple(a.initial for a in safety["guarantee"]), val),
                step(safety["assume"], tuple(a.initial for a in safety["assume"]), val),
            )
            prod.add_node(key)
            todo.append(key)
    for xs in all_inputs:
        if allowed(None, xs):
            assert xs in init_inputs, f"initial inputs {xs} are not answered"
    while todo:
        key = todo.pop()
        n, qg, qa = key
        val = {k: graph.nodes[n]["state"][k] for k in names}
        if not alive(safety["assume"], qa):
            continue  # the environment broke an assumption: nothing more is owed
        assert alive(safety["guarantee"], qg), f"a guarantee is violated at {val}"
        answered = set()
        for m in graph.successors(n):
            nv = {k: graph.nodes[m]["state"][k] for k in names}
            answered.add(tuple(nv[k] for k in ins))
            nxt = (m, step(safety["guarantee"], qg, nv), step(safety["assume"], qa, nv))
            if nxt not in prod:
                todo.append(nxt)
            prod.add_edge(key, nxt)
        for xs in all_inputs:
            if xs not in answered:
                assert not allowed(qa, xs), f"input {xs} in {val} is not answered"
    live = [k for k in prod if alive(safety["assume"], k[2])]

    def holds(p: object, k: tuple) -> bool:
        return bool(eval_formula(p, graph.nodes[k[0]]["state"]))  # type: ignore[arg-type]

    for p in justice["guarantee"]:
        sub = prod.subgraph([k for k in live if not holds(p, k)])
        for comp in nx.strongly_connected_components(sub):
            cyclic = len(comp) > 1 or any(sub.has_edge(k, k) for k in comp)
            if cyclic:
                met = all(any(holds(e, k) for k in comp) for e in justice["assume"])
                assert not met, "a fair cycle misses a guarantee's justice goal"
    return prod.number_of_nodes()


@pytest.mark.parametrize(
    "path", [p for p in LTL_EXAMPLES if "unrealizable" not in str(p)], ids=lambda p: p.name
)
def test_example_strategies_meet_the_spec_automata(path):
    sg = load_spec_game(path)
    if solve_gr1(sg.game).realizable:
        assert check_closed_loop(sg) > 0


def test_generated_strategies_meet_the_spec_automata():
    checked = 0
    for seed in range(0, 300, 3):
        sg = _spec_game(generated_spec(seed))
        if solve_gr1(sg.game, reorder="never").realizable:
            check_closed_loop(sg)
            checked += 1
    assert checked > 20


def _outputs_depend_on_inputs(sg: SpecGame) -> int:
    """The nodes of the enumerated strategy whose successors differ in their outputs
    (a Moore system commits to its outputs before it sees the inputs: none)."""
    graph = enumerate_strategy(extract_strategy(solve_gr1(sg.game)), max_nodes=5000)
    outs = sg.spec.outputs()
    return sum(
        1
        for n in graph
        if len({tuple(graph.nodes[m]["state"][k] for k in outs) for m in graph.successors(n)}) > 1
    )


def test_moore_strategies_meet_the_spec_automata_and_commit_first():
    """Moore strategies from ``.ltl`` specs, model-checked in closed loop against the
    spec's own automata like the Mealy ones, and their outputs never depend on the
    inputs they answer (checked to fail on a Mealy strategy that copies its input)."""
    checked = 0
    examples = [p for p in LTL_EXAMPLES if "unrealizable" not in str(p)]
    games = [load_spec_game(p, moore=True) for p in examples]
    games += [
        spec_game(parse_spec(generated_spec(seed), "gen.ltl"), moore=True, lines=[])
        for seed in range(0, 120, 3)
    ]
    for sg in games:
        if solve_gr1(sg.game, reorder="never").realizable:
            assert check_closed_loop(sg) > 0
            assert _outputs_depend_on_inputs(sg) == 0
            checked += 1
    assert checked > 5
    copy = parse_spec("input r : bool\noutput g : bool\nguarantee G(g <-> r)\n", "c.ltl")
    assert _outputs_depend_on_inputs(spec_game(copy, lines=[])) > 0
    assert not solve_gr1(spec_game(copy, moore=True, lines=[]).game).realizable


def test_the_closed_loop_check_catches_a_wrong_arena():
    """Dropping a guarantee monitor from the arena makes the checker fail."""
    text = "input r : bool\noutput g : bool\nguarantee G(r -> F[0..1] g)\nguarantee !g\n"
    sg = _spec_game(text)
    full = sg.guarantees
    weak = _spec_game(text)
    weak.game.sys_trans.clear()  # forget the monitor's update and its sink
    weak.game.sys_init = weak.game.bdd.true
    weak.guarantees = full
    for attr in ("env_rel", "sys_rel"):
        weak.game.__dict__.pop(attr, None)
    with pytest.raises(AssertionError, match="violated|answered"):
        check_closed_loop(weak)
    check_closed_loop(sg)


# ------------------------------------------------------------------ the CLI


def test_cli_solves_spec_files_with_strategies(capsys, tmp_path):
    code, out, _ = run(capsys, "solve", EXAMPLES / "arbiter.ltl")
    assert (code, out) == (0, "realizable\n")
    code, out, _ = run(capsys, "solve", EXAMPLES / "arbiter_unrealizable.ltl", "--counter-strategy")
    assert code == 1 and out.startswith("unrealizable\n") and len(out.splitlines()) > 2
    s = tmp_path / "s.json"
    code, _, _ = run(
        capsys, "solve", EXAMPLES / "bounded_response_arbiter.ltl", "--strategy", "json", "-o", s
    )
    doc = json.loads(s.read_text())
    assert code == 0 and doc["inputs"] == ["req0", "req1", "req2"]
    assert doc["outputs"][0] == "grant"
    assert {n["state"]["grant"] for n in doc["nodes"]} <= {0, 1, 2, 3}
    # a spec recognised by its content, whatever its suffix
    other = tmp_path / "arbiter.spec"
    other.write_text((EXAMPLES / "arbiter.ltl").read_text())
    assert run(capsys, "solve", other)[:2] == (0, "realizable\n")


def test_cli_emit_slugsin(capsys, tmp_path):
    out = tmp_path / "a.slugsin"
    code, stdout, _ = run(
        capsys, "solve", "--emit", "slugsin", EXAMPLES / "arbiter_unrealizable.ltl", "-o", out
    )
    assert code == 0 and stdout == ""
    assert run(capsys, "solve", out)[:2] == (1, "unrealizable\n")
    code, _, err = run(
        capsys, "solve", "--emit", "slugsin", "--strategy", "json", EXAMPLES / "arbiter.ltl"
    )
    assert code == 2 and "--emit" in err


BAD = {
    "liveness": (
        "input r : bool\noutput g : bool\nguarantee resp: G(r -> F g)\n",
        ":3:24:",
        "F[0..k]",
    ),
    "assume_output": (
        "input r : bool\noutput g : bool\nassume a: G(r -> X g)\nguarantee G(g -> r)\n",
        ":3:18:",
        "output g",
    ),
    "assume_only_outputs": (
        "input r : bool\noutput g : bool\nassume a: GF g\n",
        ":3:11:",
        "outputs only",
    ),
    "unknown": ("input r : bool\noutput g : bool\nguarantee G(g -> q)\n", ":3:18:", "'q'"),
    "until": ("input r : bool\noutput g : bool\nguarantee r U g\n", ":3:13:", "W"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_specs_are_one_positioned_line(name, capsys, tmp_path):
    text, where, says = BAD[name]
    p = tmp_path / f"{name}.ltl"
    p.write_text(text)
    code, out, err = run(capsys, "solve", p)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"mbds: {p}{where}"), err
    assert says in lines[0]


def test_slugs_formats_are_read_as_before(capsys):
    assert run(capsys, "solve", EXAMPLES / "arbiter.structuredslugs")[:2] == (0, "realizable\n")
    code, _, err = run(capsys, "solve", "--core", EXAMPLES / "arbiter.structuredslugs")
    assert code == 2 and "--core needs a spec file" in err


def test_moore_monitors_run_one_step_behind():
    """A Moore system commits to its outputs first: it can answer a request within one
    step by acknowledging always, but cannot acknowledge only on request."""
    resp = "input r : bool\noutput g : bool\nguarantee G(r -> F[0..1] g)\n"
    only = resp + "guarantee G(g -> r)\n"
    for text, mealy, moore in ((resp, True, True), (only, True, False)):
        spec = parse_spec(text, "m.ltl")
        assert solve_gr1(spec_game(spec, lines=[]).game).realizable is mealy
        sg = spec_game(spec, moore=True, lines=[])
        assert solve_gr1(sg.game).realizable is moore
