"""``mbds simulate --env spread|adversary``: exit codes (by the physics), the trace format,
and bad input (one line on stderr, exit 2, no file)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mbds_formal.envs import adversary_v0, spread_v0
from tests.cli.helpers import lines, run

RADIUS_SUM = 0.3  # both scenarios: agents of size 0.15
DT = 0.1


def positions(rec: dict, n: int) -> np.ndarray:
    return np.array([(rec["state"][f"x{i}"], rec["state"][f"y{i}"]) for i in range(n)])


def close_pairs(rec: dict, n: int) -> list[list[int]]:
    p = positions(rec, n)
    return [[i, j] for i in range(n) for j in range(i + 1, n) if math.dist(p[i], p[j]) < RADIUS_SUM]


@pytest.mark.parametrize("env", ["spread", "adversary"])
def test_adversarial_unshielded_exit_1_shielded_exit_0(capsys, tmp_path, env):
    trace = tmp_path / "t.jsonl"
    common = ["simulate", "--env", env, "--agents", 4, "--proposals", "adversarial"]
    common += ["--seed", 0, "--trace", trace]
    code, out, err = run(capsys, *common, "--scheme", "none")
    assert code == 1, err
    recs = lines(trace)
    hits = [r for r in recs if r["collisions"]]
    assert hits and all(r["replaced"] == [False] * 4 for r in recs[1:])
    first = hits[0]
    i, j = first["collisions"][0]
    assert out == "" and len(err.splitlines()) == 1
    assert f"{env} N=4, unshielded, adversarial proposals: " in err
    assert f"(first t={first['t']}: agents {i} and {j})" in err
    total = sum(len(r["collisions"]) for r in recs)
    assert f": {total} collision(s) in 25 steps" in err
    for scheme, what in (("dynamic", "dynamic shield, k=2, brake fallback"), ("cbf", "CBF filter")):
        code, out, err = run(capsys, *common, "--scheme", scheme)
        assert code == 0, err
        recs = lines(trace)
        assert len(recs) == 26 and all(r["collisions"] == [] for r in recs)
        assert all(close_pairs(r, 4) == [] for r in recs)  # by the positions, too
        assert any(any(r["replaced"]) for r in recs)
        assert f"{what}, adversarial proposals: 0 collision(s) in 25 steps, " in err
        assert "intervention(s)" in err and " ms per step in the " in err
        assert ("stuck" in err) == (scheme == "cbf")
    # --no-shield is --scheme none
    assert run(capsys, *common, "--no-shield")[0] == 1


def test_trace_format(capsys, tmp_path):
    n, seed = 3, 2
    trace = tmp_path / "out.jsonl"
    argv = ["simulate", "--env", "spread", "--agents", n, "--steps", 12, "--seed", seed]
    code, out, err = run(capsys, *argv, "--trace", trace)  # dynamic, random proposals
    assert code == 0, err
    assert out == "" and err.endswith(f"; trace {trace}\n") and len(err.splitlines()) == 1
    recs = lines(trace)
    assert [r["t"] for r in recs] == list(range(13))
    keys = [f"{f}{i}" for i in range(n) for f in ("x", "y", "vx", "vy")]
    assert all(list(r["state"]) == keys for r in recs)
    assert recs[0] == {
        "t": 0,
        "state": recs[0]["state"],
        "proposed": [],
        "executed": [],
        "replaced": [],
        "collisions": [],
    }
    env = spread_v0.parallel_env(N=n)  # the start is the env's reset(seed=S), world units
    env.reset(seed=seed)
    pos, vel = env.concrete_state()
    assert np.array_equal(positions(recs[0], n), pos) and not vel.any()
    for prev, rec in zip(recs, recs[1:], strict=False):
        assert set(rec) == {
            "t",
            "state",
            "proposed",
            "executed",
            "replaced",
            "collisions",
            "groups",
        }
        assert len(rec["proposed"]) == len(rec["executed"]) == len(rec["replaced"]) == n
        assert all(0 <= a <= 5 for a in rec["executed"])
        assert rec["replaced"] == [
            p != e for p, e in zip(rec["proposed"], rec["executed"], strict=True)
        ]
        assert sorted(a for g in rec["groups"] for a in g) == list(range(n))
        assert rec["collisions"] == close_pairs(rec, n)
        # "state" is after the step; mpe2 moves each agent by the velocity of the step before
        for i in range(n):
            for ax in ("x", "y"):
                s0, s1 = prev["state"], rec["state"]
                assert s1[f"{ax}{i}"] == s0[f"{ax}{i}"] + s0[f"v{ax}{i}"] * DT
    assert not list(tmp_path.glob(".out.jsonl.*"))  # no temporary file left
    # the same run to stdout: the same lines, the summary still on stderr
    code, out, err = run(capsys, *argv, "--trace", "-")
    assert code == 0 and [json.loads(x) for x in out.splitlines()] == recs
    assert "0 collision(s) in 12 steps" in err and "trace" not in err


def test_no_brake_and_adversary(capsys, tmp_path):
    trace = tmp_path / "t.jsonl"
    argv = ["simulate", "--env", "adversary", "--agents", 3, "--scheme", "cbf", "--no-brake"]
    argv += ["--proposals", "random", "--steps", 10, "--seed", 1, "--trace", trace]
    code, _, err = run(capsys, *argv)
    assert code == 0, err
    assert "adversary N=3, no brake, CBF filter, random proposals" in err
    recs = lines(trace)
    assert len(recs) == 11 and all(max(r["executed"] + r["proposed"]) <= 4 for r in recs[1:])
    env = adversary_v0.parallel_env(N=3, brake=False)
    env.reset(seed=1)
    assert np.array_equal(positions(recs[0], 3), env.concrete_state()[0])


def test_no_safe_action_is_recorded_and_stops(capsys, tmp_path):
    """The plain k = 1 game (``--no-terminal``) cannot steer momentum (an action first moves
    an agent two steps later): the dynamic shield runs out of safe actions; the proposal
    runs, the line says why, and the run stops there."""
    trace = tmp_path / "t.jsonl"
    argv = ["simulate", "--env", "spread", "--k", 1, "--proposals", "adversarial"]
    code, _, err = run(capsys, *argv, "--no-terminal", "--trace", trace)
    recs = lines(trace)
    last = recs[-1]
    assert 1 < len(recs) < 26 and "no safe joint action" in last["error"]
    assert last["executed"] == last["proposed"] and "groups" not in last
    assert all("error" not in r for r in recs[:-1])
    assert f"mbds: note: t={last['t']}: no safe joint action" in err
    assert f"in {last['t']} steps" in err.splitlines()[-1]
    assert code == (1 if any(r["collisions"] for r in recs) else 0)


def test_the_brake_fallback_saves_k1(capsys, tmp_path):
    """The same run with the default terminal condition (the brake fallback): k = 1 now
    never runs out of safe actions, and nothing collides."""
    trace = tmp_path / "t.jsonl"
    argv = ["simulate", "--env", "spread", "--k", 1, "--proposals", "adversarial"]
    code, _, err = run(capsys, *argv, "--trace", trace)
    recs = lines(trace)
    assert code == 0 and len(recs) == 26, err
    assert all("error" not in r and r["collisions"] == [] for r in recs)
    assert "dynamic shield, k=1, brake fallback" in err and "note" not in err


def test_central_runs_at_two_agents(capsys, tmp_path):
    """Central shielding on the whole frame: feasible at N = 2 (about 10 s to build)."""
    trace = tmp_path / "t.jsonl"
    argv = ["simulate", "--env", "spread", "--agents", 2, "--scheme", "central", "--steps", 2]
    code, _, err = run(capsys, *argv, "--proposals", "adversarial", "--trace", trace)
    assert code == 0, err
    assert "central shield, k=2" in err and len(lines(trace)) == 3


def test_gridworld_scheme_none_is_no_shield(capsys, tmp_path):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    argv = ["simulate", "builtin", "--agents", 2, "--steps", 30, "--proposals", "adversarial"]
    code_a = run(capsys, *argv, "--scheme", "none", "--trace", a)[0]
    code_b = run(capsys, *argv, "--no-shield", "--trace", b)[0]
    assert code_a == code_b and lines(a) == lines(b)
    assert all(not any(r["replaced"]) for r in lines(a))


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--env", "gridworld"], "unknown env 'gridworld': expected one of spread, adversary"),
        (["--env", "spread", "--agents", "1"], "--agents must be >= 2 on a particle world"),
        (["--env", "adversary", "--agents", "0"], "--agents must be >= 2"),
        (["--env", "spread", "--position-resolution", "0"], "--position-resolution: "),
        (["--env", "spread", "--position-resolution", "1e-7"], "too fine"),
        (["--env", "spread", "--velocity-resolution", "1e-9"], "--velocity-resolution: "),
        (["--env", "spread", "--velocity-resolution", "nan"], "positive number"),
        (["--env", "spread", "--k", "0"], "--k must be >= 1, not 0"),
        (["--env", "spread", "--duration", "3"], "--duration must be in 1..k"),
        (["--env", "spread", "--steps", "-1"], "--steps must be >= 0"),
        (["--env", "spread", "--scheme", "factored"], "needs a bounded map partitioned"),
        (["--env", "spread", "--scheme", "central"], "infeasible beyond 2 agents"),
        (["--env", "spread", "--proposals", "greedy"], "unknown proposals 'greedy'"),
        (["--env", "spread", "--scheme", "cbf", "--no-shield"], "give one of them"),
        (["--env", "spread", "--map", "ISR"], "--map is for the gridworld"),
        (["--env", "spread", "--terminal", "--no-terminal"], "give one of them"),
        (["builtin", "--no-terminal"], "--no-terminal is for the particle worlds"),
        (["specs/mpe/collision.ltl", "--env", "spread"], "leave out"),
        (["--env", "spread", "--agents", "x"], "invalid int value"),
        ([], "give SPEC_OR_SHIELD"),
        (["builtin", "--no-brake"], "--no-brake is for the particle worlds"),
        (["builtin", "--scheme", "cbf"], "runs on the particle worlds only"),
    ],
)
def test_bad_input_exit_2_no_file(capsys, tmp_path, argv, needle):
    trace = tmp_path / "t.jsonl"
    code, out, err = run(capsys, "simulate", *argv, "--trace", trace)
    assert code == 2
    assert needle in err and len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err and out == ""
    assert not trace.exists() and list(tmp_path.iterdir()) == []
