"""The experiment runner, ``mbds experiment`` and ``mbds demo`` at tiny budgets."""

from __future__ import annotations

import json

import pytest

from mbds_formal.cli import main
from mbds_formal.errors import ExperimentError
from mbds_formal.marl.experiment import RunConfig, parse_methods, run_one, summarize


def _cfg(method: str, **kw) -> RunConfig:
    base = dict(
        map="ISR", agents=4, method=method, seed=3, episodes=4, max_steps=40, solo_episodes=60, k=2
    )
    base.update(kw)
    return RunConfig(**base)


@pytest.mark.parametrize("method", ["cq+fs", "cq+ds", "iql+ds"])
def test_shielded_runs_never_collide(method):
    r = run_one(_cfg(method))
    assert len(r.episodes) == 4
    assert r.collisions == 0
    assert r.eval_collisions == 0


def test_centralized_run_never_collides():
    # centralized shielding over 4 agents is slow (that is the point); 2 agents keep it short
    r = run_one(_cfg("cq+cs", agents=2, episodes=3))
    assert r.collisions == 0 and r.eval_collisions == 0
    assert r.shield_counters["interventions"] >= r.interventions
    assert r.shield_counters["recomputes"] >= 1


def test_unshielded_learning_collides():
    # the same budget without a shield: untrained joint behaviour collides on ISR
    r = run_one(_cfg("iql", episodes=6))
    assert r.collisions > 0


def test_runs_are_seeded():
    a, b = run_one(_cfg("cq+ds")), run_one(_cfg("cq+ds"))
    strip = [(e.ret, e.collisions, e.steps, e.arrived, e.interventions) for e in a.episodes]
    assert strip == [(e.ret, e.collisions, e.steps, e.arrived, e.interventions) for e in b.episodes]


def test_summary_and_bad_methods():
    rows = summarize([run_one(_cfg("cq", seed=s, episodes=2)) for s in (0, 1)])
    assert rows[0]["seeds"] == 2 and rows[0]["method"] == "cq"
    assert parse_methods("CQ, cq+ds") == ["cq", "cq+ds"]
    with pytest.raises(ExperimentError, match="unknown method"):
        parse_methods("cq+xx")


def test_experiment_cli_smoke(tmp_path, capsys):
    out = tmp_path / "res"
    rc = main(
        [
            "experiment",
            "gridworld",
            "--map",
            "ISR",
            "--agents",
            "2",
            "--methods",
            "cq,cq+ds",
            "--seeds",
            "2",
            "--episodes",
            "2",
            "--solo-episodes",
            "20",
            "--max-steps",
            "30",
            "--k",
            "2",
            "-o",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "| ISR | cq+ds | 2 |" in printed
    for name in ("episodes.csv", "results.json", "summary.md", "ISR.png"):
        assert (out / name).stat().st_size > 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["schema"] == "mbds-experiment/1" and len(doc["runs"]) == 4
    assert (out / "ISR.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = (out / "episodes.csv").read_text().splitlines()
    assert len(lines) == 1 + 4 * 2


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--methods", "cq+zz"], "unknown method"),
        (["--map", "Atlantis"], "Atlantis"),
        (["--episodes", "0"], "must be >= 1"),
    ],
)
def test_experiment_cli_errors(tmp_path, capsys, argv, needle):
    try:
        rc = main(["experiment", "gridworld", "-o", str(tmp_path / "x"), "--quiet", *argv])
    except SystemExit as e:  # argparse's own errors exit from inside main
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_demo_tiny(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", "--episodes", "3", "--solo-episodes", "30", "--k", "2", "-o", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "no_collision: minimal safety automaton" in text
    assert "joint proposals: safe" in text
    assert "CQ+DS  collisions during learning     0" in text
    assert (out / "ISR.png").exists() and (out / "ISR.ltl").exists()


def test_results_read_back(tmp_path):
    from mbds_formal.marl.experiment import read_results, write_results

    runs = [run_one(_cfg(m, episodes=3, agents=2)) for m in ("cq", "cq+fs")]
    write_results(runs, tmp_path, figures=False)
    back = read_results(tmp_path)
    assert [r.config for r in back] == [r.config for r in runs]
    for a, b in zip(runs, back, strict=True):
        assert [(e.ret, e.steps, e.arrived) for e in a.episodes] == [
            (e.ret, e.steps, e.arrived) for e in b.episodes
        ]
        assert (a.collisions, a.best_steps, a.eval_steps) == (
            b.collisions,
            b.best_steps,
            b.eval_steps,
        )
    with pytest.raises(ExperimentError, match="cannot read"):
        read_results(tmp_path / "nothing")
