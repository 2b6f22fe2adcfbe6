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
    assert doc["schema"] == "mbds-experiment/2" and len(doc["runs"]) == 4
    for run in doc["runs"]:  # the two intervention counts are named apart (issue 18)
        assert "interventions" not in run and "shield_counters" not in run
        counters = run["shield_counters_learning_and_eval"]
        if counters:  # shielded: the scheme's counter covers learning and the greedy episode
            total = run["interventions_learning"] + run["eval"]["interventions"]
            assert counters["interventions"] == total, run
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
    assert "no_collision: 6 instance(s), minimal safety automata" in text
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


def test_eta_waits_for_each_method_then_uses_its_cost():
    from mbds_formal.marl.experiment import _Progress

    cfgs = [_cfg(m, seed=s) for m in ("cq", "cq+cs") for s in range(3)]
    bar = _Progress(cfgs, enabled=False, jobs=1)
    bar.update(cfgs[0], 2.0)
    assert bar.eta() is None  # no cq+cs run yet: an ETA from cq alone would mislead
    bar.update(cfgs[3], 100.0)
    assert bar.eta() == pytest.approx(2 * 2.0 + 2 * 100.0)
    bar.update(cfgs[1], 4.0)
    assert bar.eta() == pytest.approx(1 * 3.0 + 2 * 100.0)
    two = _Progress(cfgs, enabled=False, jobs=2)
    for c, s in ((cfgs[0], 2.0), (cfgs[3], 100.0)):
        two.update(c, s)
    assert two.eta() == pytest.approx((2 * 2.0 + 2 * 100.0) / 2)


def test_results_of_schema_1_still_read(tmp_path):
    from mbds_formal.marl.experiment import read_results, write_results

    runs = [run_one(_cfg("cq+fs", episodes=2, agents=2))]
    write_results(runs, tmp_path, figures=False)
    doc = json.loads((tmp_path / "results.json").read_text())
    doc["schema"] = "mbds-experiment/1"
    for run in doc["runs"]:  # the names of schema 1
        run["interventions"] = run.pop("interventions_learning")
        run["shield_counters"] = run.pop("shield_counters_learning_and_eval")
        del run["eval"]["interventions"]
    (tmp_path / "results.json").write_text(json.dumps(doc))
    back = read_results(tmp_path)
    assert back[0].shield_counters == runs[0].shield_counters
    assert back[0].interventions == runs[0].interventions


def test_figure_labels_axes_and_says_what_the_curves_are():
    import matplotlib.pyplot as plt

    from mbds_formal.marl.plots import learning_plot

    runs = [run_one(_cfg(m, seed=s, episodes=2, agents=2)) for m in ("cq", "cq+ds") for s in (0, 1)]
    fig = learning_plot(runs, "ISR")
    try:
        title = fig._suptitle.get_text()
        assert "ISR" in title and "CQ, CQ+DS" in title and "2 seeds per method" in title
        axes = fig.get_axes()
        assert all(ax.get_ylabel() for ax in axes)
        assert "running best" in axes[0].get_title() and "cumulative" in axes[1].get_title()
        caption = " ".join(t.get_text() for t in fig.texts)
        assert "±1 standard deviation over seeds" in caption
    finally:
        plt.close(fig)
