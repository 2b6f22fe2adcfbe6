"""Shields from spec automata: look-ahead, merging, obligations across merge/split, the
spec library in closed loop, and the CLI on bad specs.

Every verdict here comes from something other than the shield's game: the closed-loop
explorer with the spec's explicit automata (:func:`explore_closed_loop`), or the runtime
monitor stepping them on the executed trace.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from mbds_formal.cli import main
from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
from mbds_formal.envs.gridworld_maps import load_map, parse_map
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.spec import load_spec, parse_spec
from mbds_formal.marl.closed_loop import closed_loop, make_proposer
from mbds_formal.marl.monitor import RuntimeMonitor
from mbds_formal.shields import (
    CentralizedShielding,
    DynamicShielding,
    FactoredShielding,
    compile_spec,
)
from mbds_formal.shields.check import explore_closed_loop

SCHEMES = {
    "central": CentralizedShielding,
    "dynamic": DynamicShielding,
    "factored": FactoredShielding,
}

# A hall on top and on the bottom, joined by a corridor of three cells (column 2):
# a dwell of at most D = 2 steps in the corridor traps an agent that walks to its middle.
CORRIDOR_MAP = "grid\n.....\n##.##\n##.##\n##.##\n.....\n"
DWELL = """
param N = 1
param D = 2
output pos[N] : 0..24
define inside(i) := pos[i] = 7 | pos[i] = 12 | pos[i] = 17
guarantee dwell: forall i in 0..N-1: G(inside(i) -> F[0..D] !inside(i))
"""


def _dwell(n: int):
    grid = parse_map(CORRIDOR_MAP)
    ab = GridworldAbstraction(grid, n)
    return grid, ab, compile_spec(parse_spec(DWELL, "dwell.ltl", params={"N": n}), ab)


# ---------------------------------------------------------------- look-ahead


@pytest.mark.parametrize("scheme", ["central", "dynamic", "factored"])
def test_lookahead_one_step_is_trapped_two_steps_are_safe(scheme):
    """k = 1 walks into the corridor's middle and then has no safe action (the explorer
    finds the trace); k = 2 recomputed every step (look-ahead 2 at every step) is safe on
    the whole reachable closed loop."""
    _grid, ab, spec = _dwell(1)
    start = ab.state_of_cells([(0, 2)])
    cls = SCHEMES[scheme]
    short = explore_closed_loop(cls(ab, 1, spec=spec), ab, [start], spec=spec)
    assert short.trace is not None and "no safe joint action" in short.violation
    cells = [s[0][0] for s in (st.state for st in short.trace)]
    assert 12 in cells  # it reached the middle of the corridor
    long = explore_closed_loop(cls(ab, 2, spec=spec, duration=1), ab, [start], spec=spec)
    assert long.trace is None and long.complete and long.explored > 10, long


def test_lookahead_shrinks_over_a_shields_life():
    """With the paper's duration (k steps) a k-step shield looks only one step ahead on its
    last step, so k = 2 is trapped as k = 1 is; the terminal condition (the product's own
    controlled invariant) makes even k = 1 safe."""
    _grid, ab, spec = _dwell(1)
    start = ab.state_of_cells([(0, 2)])
    paper = explore_closed_loop(CentralizedShielding(ab, 2, spec=spec), ab, [start], spec=spec)
    assert paper.trace is not None
    term = CentralizedShielding(ab, 1, spec=spec, terminal=True)
    assert explore_closed_loop(term, ab, [start], spec=spec).trace is None


def test_lookahead_through_the_cli(tmp_path, capsys):
    mp = tmp_path / "corridor.map"
    mp.write_text(CORRIDOR_MAP)
    spec = tmp_path / "dwell.ltl"
    spec.write_text(DWELL)
    base = ["synth", str(spec), "--map", str(mp), "--agents", "1", "--start", "0,2"]
    short, long = tmp_path / "k1.json", tmp_path / "k2.json"
    assert main([*base, "--k", "1", "-o", str(short)]) == 0
    assert main([*base, "--k", "2", "--duration", "1", "-o", str(long)]) == 0
    capsys.readouterr()
    assert main(["check", str(short)]) == 1
    out = capsys.readouterr().out
    assert "VIOLATION" in out and "no safe joint action" in out
    assert main(["check", str(long)]) == 0
    out = capsys.readouterr().out
    assert "whole reachable closed loop" in out and "closed-loop states" in out


# ---------------------------------------------------------------- merging

# A zone of two cells far apart, (0,0) and (0,4), at most one agent in it: agents below
# either cell are 4 moves apart, more than the radius 2 used below (collisions alone would
# never merge them), but they can step into the zone at once.
DOOR_MAP = "grid\n.###.\n.....\n"
MUTEX = """
param N = 2
output pos[N] : 0..9
define zone(i) := pos[i] = 0 | pos[i] = 4
guarantee one_in_zone: forall i, j in 0..N-1, i < j: G !(zone(i) & zone(j))
"""


def test_dynamic_merges_groups_of_an_active_pairwise_obligation():
    grid = parse_map(DOOR_MAP)
    ab = GridworldAbstraction(grid, 2)
    spec = compile_spec(parse_spec(MUTEX, "mutex.ltl"), ab)
    start = ab.state_of_cells([(1, 0), (1, 4)])
    apart = DynamicShielding(ab, 1, spec=spec, radius=2, merge_obligations=False)
    assert apart.clusters(start) == [(0,), (1,)]
    bad = explore_closed_loop(apart, ab, [start], spec=spec, depth=6)
    assert bad.trace is not None and "one_in_zone" in bad.violation
    merged = DynamicShielding(ab, 1, spec=spec, radius=2)
    assert explore_closed_loop(merged, ab, [start], spec=spec).trace is None
    # the obligation is active only where both could be in the zone within k steps
    merged.reset(start)
    assert merged.clusters(start) == [(0, 1)]
    far = ab.state_of_cells([(1, 1), (1, 4)])  # agent 0 is 2 moves from the zone, k = 1
    assert merged.clusters(far) == [(0,), (1,)]


def test_factored_refuses_a_pairwise_obligation():
    grid = parse_map(DOOR_MAP)
    ab = GridworldAbstraction(grid, 2)
    spec = compile_spec(parse_spec(MUTEX, "mutex.ltl"), ab)
    with pytest.raises(ShieldError, match=r"mutex.ltl:5:\d+: factored .* one_in_zone\[0,1\]"):
        FactoredShielding(ab, 1, spec=spec)


# ---------------------------------------------------------------- obligations in flight

OBLIGATION_MAP = "grid\n......\n.#..#.\n......\n"
OBLIGATIONS = """
param N = 3
param D = 2
output pos[N] : 0..17
define inside(i) := pos[i] = 2 | pos[i] = 3 | pos[i] = 8 | pos[i] = 9
guarantee dwell: forall i in 0..N-1: G(inside(i) -> F[0..D] !inside(i))
guarantee order: G(inside(0) -> (!inside(1) W pos[0] >= 12))
"""


class ObligationsInFlight(RuleBasedStateMachine):
    """Dynamic shielding through merges, splits and expiries while dwell and ordering
    automata are mid-obligation; the explicit monitor must never fire. A shield that finds
    no safe action (possible: the look-ahead is finite) ends the episode, which is counted
    but is not a violation.

    40 examples, not 100: an example is 40 steps of a three-agent dynamic shield whose group
    shields carry automata (about 0.4 s each on one core: 100 examples took 39 s), and the
    40 examples' 1600 shielded steps already put every obligation mid-flight through
    merges, splits and expiries (:func:`test_obligations_in_flight_are_exercised` asserts
    it); the spec library's long runs below cover the other specs."""

    @initialize(data=st.data())
    def setup(self, data):
        grid = parse_map(OBLIGATION_MAP)
        self.ab = GridworldAbstraction(grid, 3)
        self.spec = compile_spec(parse_spec(OBLIGATIONS, "obligations.ltl"), self.ab)
        k = data.draw(st.integers(2, 3), label="k")
        duration = data.draw(st.integers(1, k), label="duration")
        self.shield = DynamicShielding(self.ab, k, spec=self.spec, radius=2, duration=duration)
        self.monitor = RuntimeMonitor(self.spec, self.ab)
        outside = [c for c in grid.free_cells if c[0] * grid.cols + c[1] not in (2, 3, 8, 9)]
        self.rng_cells = data.draw(st.permutations(outside), label="cells")
        self._restart(self.ab.state_of_cells(self.rng_cells[:3]))
        self.mid_obligation = 0

    def _restart(self, state):
        self.state = state
        self.monitor.reset(state)
        self.shield.reset(state)

    @rule(data=st.data())
    def step(self, data):
        proposal = tuple(data.draw(st.lists(st.integers(0, 4), min_size=3, max_size=3)))
        try:
            out, _ = self.shield.step(self.state, proposal)
        except ShieldError as e:
            assert "no safe joint action" in str(e), e
            self._restart(self.ab.state_of_cells(self.rng_cells[:3]))
            return
        (nxt,) = self.ab.successors(self.state, out)
        assert self.ab.is_safe(nxt) and self.ab.is_safe_transition(self.state, out, nxt)
        assert self.monitor.step(self.state, out, nxt) == []
        self.state = nxt
        mem = self.shield.watch.memory()
        initial = {o.index: o.start(self.ab.valuation(nxt)) for o in self.spec.monitors()}
        self.mid_obligation += any(mem[i] != initial[i] for i in mem if i in initial)

    @invariant()
    def monitor_is_quiet(self):
        if hasattr(self, "monitor"):
            assert self.monitor.violated == [] or not self.monitor.violated


ObligationsInFlight.TestCase.settings = settings(
    max_examples=40,
    stateful_step_count=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
TestObligationsInFlight = ObligationsInFlight.TestCase


def test_obligations_in_flight_are_exercised():
    """The machine above is not vacuous: on its map, random play merges, splits and
    recomputes while automata are mid-obligation, and the monitor stays quiet."""
    grid = parse_map(OBLIGATION_MAP)
    ab = GridworldAbstraction(grid, 3)
    spec = compile_spec(parse_spec(OBLIGATIONS, "obligations.ltl"), ab)
    shield = DynamicShielding(ab, 2, spec=spec, radius=2, duration=1)
    monitor = RuntimeMonitor(spec, ab)
    rng = np.random.default_rng(1)
    state = ab.state_of_cells([(0, 0), (2, 5), (0, 5)])
    shield.reset(state)
    monitor.reset(state)
    mid = 0
    for _ in range(400):
        out, _ = shield.step(state, tuple(int(a) for a in rng.integers(0, 5, 3)))
        (nxt,) = ab.successors(state, out)
        assert monitor.step(state, out, nxt) == []
        state = nxt
        before = {o.index: o.start(ab.valuation(state)) for o in spec.monitors()}
        mid += any(q != before[i] for i, q in shield.watch.memory().items() if i in before)
    c = shield.counters()
    assert c["merges"] > 0 and c["splits"] > 0 and c["recomputes"] > 0 and mid > 0, (c, mid)


# ---------------------------------------------------------------- the spec library

LIBRARY = ["collision", "doorway_mutex", "bounded_dwell", "handover"]
AGENT_STEPS = 100_000


def _library_runs(shielded: bool):
    """(agent-steps, violations, shield failures) over the spec library on ISR, 2 agents."""
    grid = load_map("ISR")
    ab = GridworldAbstraction(grid, 2)
    total = violations = failures = 0
    budget = AGENT_STEPS // (len(LIBRARY) * 3 * 2 * 2)  # specs x schemes x proposers x agents
    for name in LIBRARY:
        spec = compile_spec(load_spec(f"specs/gridworld/{name}.ltl", params={"N": 2}), ab)
        for scheme, cls in SCHEMES.items():
            if scheme == "factored" and spec.coupling():
                continue  # refused (test_factored_refuses_a_pairwise_obligation)
            for seed, kind in enumerate(["random", "adversarial"]):
                rng = np.random.default_rng(seed)
                shield = cls(ab, 3, spec=spec, duration=1) if shielded else None
                propose = make_proposer(kind, ab, spec=spec, goals=grid.goals[:2])
                start = ab.state_of_cells(grid.starts[:2])
                monitor = RuntimeMonitor(spec, ab)
                steps = budget * (2 if scheme != "factored" or not spec.coupling() else 1)
                for rec in closed_loop(ab, start, steps, propose, rng, monitor, shield):
                    total += 2 * (rec["t"] > 0)
                    violations += len(rec["violations"])
                    failures += "error" in rec
            if not shielded:
                break  # one unshielded run per spec and proposer is enough
    return total, violations, failures


@pytest.mark.slow
def test_spec_library_shielded_runs_never_violate():
    total, violations, failures = _library_runs(True)
    assert total >= AGENT_STEPS * 0.8, total
    assert violations == 0 and failures == 0, (violations, failures)


def test_spec_library_unshielded_runs_violate():
    total, violations, _ = _library_runs(False)
    assert violations > 0, total


# ---------------------------------------------------------------- bad specs on the CLI


@pytest.mark.parametrize(
    ("text", "scheme", "where", "what"),
    [
        ("output pos[2] : 0..89\nguarantee G F(pos[0] = 1)\n", "central", ":2:", "safety"),
        ("output q : 0..89\nguarantee G(q != 1)\n", "central", ":2:", "state variable"),
        ("output pos[2] : 0..15\nguarantee G(pos[0] != 1)\n", "dynamic", ":1:", "domain"),
        (
            "output pos[2] : 0..89\nguarantee G !(pos[0] = 19 & pos[1] = 28)\n",
            "factored",
            ":2:",
            "factored",
        ),
    ],
)
def test_bad_specs_are_one_positioned_line(tmp_path, capsys, text, scheme, where, what):
    spec = tmp_path / "bad.ltl"
    spec.write_text(text)
    out = tmp_path / "s.json"
    args = ["synth", str(spec), "--map", "ISR", "--agents", "2", "--k", "1"]
    assert main([*args, "--scheme", scheme, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{spec}{where}" in err[0] and what in err[0], err
    assert not out.exists()
