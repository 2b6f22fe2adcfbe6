"""Unrealizable cores (``mbds_formal.games.core``, ``mbds solve --core``)."""

from __future__ import annotations

import pytest

from mbds_formal.errors import GameError
from mbds_formal.games.core import ddmin, minimize_linear, unrealizable_core
from mbds_formal.games.from_spec import spec_game
from mbds_formal.games.gr1 import solve_gr1
from mbds_formal.ltl.spec import load_spec, parse_spec
from tests.cli.helpers import run
from tests.conftest import REPO
from tests.games.test_from_spec import generated_spec

EXAMPLES = REPO / "solvers" / "examples"

KNOWN = {
    "unrealizable/immediate_mutex.ltl": ["mutex", "immediate1", "immediate2"],
    "unrealizable/busy_response.ltl": ["response", "quiet"],
    "unrealizable/starved_client.ltl": ["only_on_request2", "serve2"],
    "arbiter_unrealizable.ltl": ["only_on_request", "serve2"],
}


def _realizable(spec, keep) -> bool:  # noqa: ANN001
    return solve_gr1(spec_game(spec, keep=keep).game).realizable


@pytest.mark.parametrize("name", sorted(KNOWN))
def test_hand_written_specs_have_their_known_cores(name):
    spec = load_spec(EXAMPLES / name)
    core = unrealizable_core(spec)
    assert [g.name for g in core.guarantees] == KNOWN[name]
    assert not core.result.realizable


def test_generated_cores_are_minimal_and_unrealizable():
    seen = 0
    for seed in range(300):
        text = generated_spec(seed)
        spec = parse_spec(text, "gen.ltl")
        everything = list(range(len(spec.guarantees())))
        if len(everything) < 2 or _realizable(spec, everything):
            continue
        core = unrealizable_core(spec, lines=text.splitlines())
        assert core.indices and not _realizable(spec, core.indices), text
        for i in core.indices:
            assert _realizable(spec, [j for j in core.indices if j != i]), (text, core.indices, i)
        seen += 1
        if seen == 40:
            break
    assert seen == 40


def test_ddmin_and_the_linear_pass_on_a_monotone_predicate():
    # fails on supersets of {3, 7} or {1, 2, 5}: ddmin finds one, the linear pass keeps it minimal
    def fails(xs: list[int]) -> bool:
        s = set(xs)
        return {3, 7} <= s or {1, 2, 5} <= s

    out = minimize_linear(ddmin(list(range(10)), fails), fails)
    assert sorted(out) in ([3, 7], [1, 2, 5])
    assert minimize_linear([0, 1, 2, 3, 7], fails) == [3, 7]


def test_a_realizable_spec_has_no_core():
    with pytest.raises(GameError, match="realizable"):
        unrealizable_core(load_spec(EXAMPLES / "arbiter.ltl"))


def test_cli_core_prints_file_line_and_text(capsys):
    path = EXAMPLES / "unrealizable" / "immediate_mutex.ltl"
    code, out, _ = run(capsys, "solve", "--core", path)
    lines = out.splitlines()
    assert code == 1 and lines[0] == "unrealizable"
    assert lines[1].startswith("core: 3 of 5 guarantees")
    assert lines[2:] == [
        f"  {path}:9: guarantee mutex: G !(g1 & g2)",
        f"  {path}:10: guarantee immediate1: G(r1 -> g1)",
        f"  {path}:11: guarantee immediate2: G(r2 -> g2)",
    ]
    code, out, _ = run(capsys, "solve", "--core", "--counter-strategy", path)
    assert code == 1 and len(out.splitlines()) > 5
    assert run(capsys, "solve", "--core", EXAMPLES / "arbiter.ltl")[:2] == (0, "realizable\n")
