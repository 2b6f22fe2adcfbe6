"""The experiment runner, ``mbds experiment`` and ``mbds demo`` at tiny budgets."""

from __future__ import annotations

import json

import pytest

from mbds_formal.cli import main
from mbds_formal.errors import ExperimentError, FormatError
from mbds_formal.marl.experiment import RunConfig, assign_targets, parse_methods, run_one
from mbds_formal.marl.results import (
    EpisodeRecord,
    RunResult,
    compare,
    comparison_table,
    read_results,
    summarize,
    welch,
    write_results,
)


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
    assert doc["schema"] == "mbds-experiment/3" and len(doc["runs"]) == 4
    assert "p (Welch)" in printed and "| ISR | cq+ds vs cq | max return |" in printed
    assert {c["a"] for c in doc["comparisons"]} == {"cq+ds"}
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
    runs = [run_one(_cfg(m, episodes=3, agents=2)) for m in ("cq", "cq+fs")]
    write_results(runs, tmp_path, figures=False)
    back = read_results(tmp_path)
    assert [r.config for r in back] == [r.config for r in runs]
    for a, b in zip(runs, back, strict=True):
        # every episode to the last digit, timings included: the run records keep every
        # digit, and a report made from them or from the files must say the same
        assert a.episodes == b.episodes
        assert (a.collisions, a.best_steps, a.eval_steps) == (
            b.collisions,
            b.best_steps,
            b.eval_steps,
        )
    with pytest.raises(FormatError, match="cannot read"):
        read_results(tmp_path / "nothing")
    # without episodes.csv the totals of results.json answer, and summarize the same
    alone = read_results(tmp_path, episodes=False)
    assert all(not r.episodes for r in alone)
    assert summarize(alone) == summarize(runs)
    assert [(r.collisions, r.interventions, r.best_steps, r.final_steps) for r in alone] == [
        (r.collisions, r.interventions, r.best_steps, r.final_steps) for r in runs
    ]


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
    runs = [run_one(_cfg("cq+fs", episodes=2, agents=2))]
    write_results(runs, tmp_path, figures=False)
    doc = json.loads((tmp_path / "results.json").read_text())
    doc["schema"] = "mbds-experiment/1"
    for run in doc["runs"]:  # the names of schema 1
        del run["goals"], run["config"]["targets"]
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


def test_results_of_schema_2_still_read(tmp_path):
    runs = [run_one(_cfg("cq", episodes=2, agents=2))]
    write_results(runs, tmp_path, figures=False)
    doc = json.loads((tmp_path / "results.json").read_text())
    doc["schema"] = "mbds-experiment/2"
    for run in doc["runs"]:  # schema 2 had no targets and no goals
        del run["goals"], run["config"]["targets"]
    (tmp_path / "results.json").write_text(json.dumps(doc))
    csv_lines = (tmp_path / "episodes.csv").read_text().splitlines()
    (tmp_path / "episodes.csv").write_text(  # nor the targets column
        "\n".join(line.rsplit(",", 1)[0] for line in csv_lines) + "\n"
    )
    (back,) = read_results(tmp_path)
    assert back.config == runs[0].config and back.config.targets == "fixed"
    assert back.goals == () and len(back.episodes) == 2


def _corrupt(folder, name, text):
    (folder / name).write_text(text)


@pytest.mark.parametrize(
    "name, edit, needle",
    [
        ("results.json", lambda t: t[: len(t) // 2], "not valid JSON"),
        ("results.json", lambda t: t.replace("mbds-experiment/3", "other/9"), "schema 'other/9'"),
        ("results.json", lambda t: "[1, 2]", "not an mbds experiment file"),
        ("results.json", lambda t: t.replace('"max_return"', '"max_ret"', 1), "'max_return'"),
        ("results.json", lambda t: t.replace('"k": 2', '"k": 2, "kk": 1', 1), "kk"),
        ("results.json", lambda t: t.replace('"steps": ', '"steps": "x", "s": ', 1), "wrong type"),
        ("episodes.csv", lambda t: "\n".join(t.splitlines()[:-1]) + "\n", "1 of its 2 episodes"),
        ("episodes.csv", lambda t: t[: t.rindex(",")], "columns"),
        ("episodes.csv", lambda t: t.replace("ISR,cq,3,1", "ISR,cq,3,x", 1), "not a number"),
        ("episodes.csv", lambda t: t.replace("ISR,cq,3,1", "ISR,cq,9,1", 1), "seed 9"),
        ("episodes.csv", lambda t: "a,b\n", "header"),
    ],
)
def test_bad_results_files_raise_format_errors_naming_the_file(tmp_path, name, edit, needle):
    write_results([run_one(_cfg("cq", episodes=2, agents=2))], tmp_path, figures=False)
    path = tmp_path / name
    _corrupt(tmp_path, name, edit(path.read_text()))
    with pytest.raises(FormatError) as info:
        read_results(tmp_path)
    assert needle in str(info.value) and str(path) in str(info.value)


def test_binary_results_files_point_at_the_byte(tmp_path):
    write_results([run_one(_cfg("cq", episodes=2, agents=2))], tmp_path, figures=False)
    for name in ("episodes.csv", "results.json"):
        (tmp_path / name).write_bytes(b"map,\n\xff\xfe")
        with pytest.raises(FormatError, match=f"{name}:2:1: .*must be UTF-8 text"):
            read_results(tmp_path)


def test_missing_episodes_file_says_what_to_do(tmp_path):
    write_results([run_one(_cfg("cq", episodes=2, agents=2))], tmp_path, figures=False)
    (tmp_path / "episodes.csv").unlink()
    with pytest.raises(FormatError, match="episodes=False"):
        read_results(tmp_path)
    assert len(read_results(tmp_path, episodes=False)) == 1


# ---------------------------------------------------------------- significance
def _fake(method: str, seed: int, ret: float, steps: int | None, mp: str = "ISR") -> RunResult:
    """A run with one episode: return ``ret``, arrived in ``steps`` (never if None)."""
    r = RunResult(config=RunConfig(map=mp, method=method, seed=seed, episodes=1))
    r.episodes.append(EpisodeRecord(0, ret, 0, steps or 100, steps is not None, 0, 0.1))
    return r


def test_welch_is_scipys_and_guards_degenerate_samples():
    from scipy.stats import ttest_ind

    a, b = [1.0, 2.0, 4.0], [2.0, 5.0, 7.0, 9.0]
    p, t, note = welch(a, b)
    ref = ttest_ind(a, b, equal_var=False)
    assert p == pytest.approx(ref.pvalue) and t == pytest.approx(ref.statistic) and note == ""
    assert welch([1.0], [1.0, 2.0])[:2] == (None, None)
    assert "fewer than 2 runs" in welch([1.0], [1.0, 2.0])[2]
    assert welch([0.0, 0.0], [0.0, 0.0, 0.0])[0] is None
    assert "no variance on either side" in welch([3.0, 3.0], [5.0, 5.0])[2]
    p, _, _ = welch([0.0, 0.0, 0.0], [10.0, 12.0, 14.0])  # one constant side is fine
    assert p is not None and p < 0.05


def test_comparisons_cover_the_docs_pairs_with_verdicts():
    runs = []
    for s in range(4):
        runs.append(_fake("cq", s, 300.0 + s, 10 + s % 2))
        runs.append(_fake("cq+fs", s, 350.0 + s, 12 + s % 2))
        runs.append(_fake("cq+ds", s, 370.0 + s, 10 + (s + 1) % 2))
        runs.append(_fake("cq+cs", s, 370.0 + s, 10 + (s + 1) % 2))
    comps = compare(runs)
    pairs = list(dict.fromkeys((c.a, c.b) for c in comps))
    assert pairs == [
        ("cq+fs", "cq"),
        ("cq+ds", "cq"),
        ("cq+cs", "cq"),
        ("cq+ds", "cq+fs"),
        ("cq+ds", "cq+cs"),
    ]
    by = {(c.a, c.b, c.metric): c for c in comps}
    assert by[("cq+ds", "cq", "max_return")].verdict == "cq+ds > cq"
    assert by[("cq+ds", "cq", "max_return")].p < 0.05
    assert by[("cq+ds", "cq", "best_steps")].verdict == "within noise"
    same = by[("cq+ds", "cq+cs", "max_return")]  # identical samples
    assert same.verdict == "within noise" and same.p == pytest.approx(1.0)
    zero = by[("cq+ds", "cq+fs", "collisions")]  # 0 against 0 in every run
    assert zero.p is None and zero.verdict == "n/a" and "no variance" in zero.note
    table = comparison_table(comps)
    assert "| ISR | cq+ds vs cq | max return | 371.5 (4) | 301.5 (4) | < 0.001 | cq+ds > cq |" in (
        table
    )
    assert "n/a: no variance on either side" in table and "nan" not in table.lower()


def test_comparisons_with_one_seed_or_no_arrivals_say_na():
    runs = [_fake("cq", 0, 1.0, None), _fake("cq+ds", 0, 2.0, 9)]
    (c,) = [c for c in compare(runs) if c.metric == "best_steps"]
    assert c.p is None and (c.n_a, c.n_b) == (1, 0) and "fewer than 2 runs" in c.note
    assert "nan" not in comparison_table(compare(runs)).lower()


# ---------------------------------------------------------------- targets
def test_random_targets_are_seeded_distinct_and_off_the_starts():
    from mbds_formal.envs.gridworld_maps import load_map

    for name in ("ISR", "MIT", "Pentagon", "SUNY"):
        grid = load_map(name)
        draws = {assign_targets(grid, 4, seed) for seed in range(12)}
        assert len(draws) > 1  # the seed matters
        for goals in draws:
            assert sorted(goals) == sorted(grid.goals)  # the published targets, once each
            assert all(g != s for g, s in zip(goals, grid.starts, strict=True))
        assert assign_targets(grid, 4, 5) == assign_targets(grid, 4, 5)
    with pytest.raises(ExperimentError, match="4 targets and 4 starts for 5 agents"):
        assign_targets(load_map("ISR"), 5, 0)


def test_run_with_random_targets_records_them(tmp_path):
    from mbds_formal.envs.gridworld_maps import load_map

    fixed = run_one(_cfg("cq", episodes=2))
    assert fixed.goals == load_map("ISR").goals
    seed = next(s for s in range(20) if assign_targets(load_map("ISR"), 4, s) != fixed.goals)
    rnd = run_one(_cfg("cq", episodes=2, targets="random", seed=seed))
    assert rnd.goals == assign_targets(load_map("ISR"), 4, seed) != fixed.goals
    write_results([fixed, rnd], tmp_path, figures=False)
    back = read_results(tmp_path)
    assert [r.goals for r in back] == [fixed.goals, rnd.goals]
    assert [r.config.targets for r in back] == ["fixed", "random"]
    rows = summarize(back)
    assert [r["map"] for r in rows] == ["ISR", "ISR (random targets)"]
    with pytest.raises(ExperimentError, match="unknown targets"):
        run_one(_cfg("cq", targets="shuffled"))


def test_experiment_cli_random_targets(tmp_path, capsys):
    out = tmp_path / "res"
    argv = ["experiment", "gridworld", "--agents", "2", "--methods", "cq", "--seeds", "1"]
    argv += ["--episodes", "1", "--solo-episodes", "5", "--max-steps", "20"]
    rc = main([*argv, "--targets", "random", "-o", str(out), "--quiet", "--no-figures"])
    assert rc == 0
    assert "| ISR (random targets) | cq | 1 |" in capsys.readouterr().out
    (run,) = json.loads((out / "results.json").read_text())["runs"]
    assert run["config"]["targets"] == "random" and len(run["goals"]) == 2
    rc = main([*argv, "--agents", "5", "--targets", "random", "-o", str(out), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "4 targets and 4 starts for 5 agents" in err and len(err.strip().splitlines()) == 1


def test_plots_reads_results_without_the_runner():
    import subprocess
    import sys

    code = (
        "import sys, mbds_formal.marl.plots, mbds_formal.marl.results; "
        "print('mbds_formal.marl.experiment' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"
