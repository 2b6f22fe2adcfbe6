"""``mbds experiment mbds``: the model-based experiment end to end on a tiny budget.

The safety rate is recomputed here from ``episodes.csv`` (the env's collisions per step,
written by the deep loop), not read from the summary; the runs name their world model
and its hash; bad input is refused before anything is written.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")

TINY = [
    "--task", "spread", "--agents", "3", "--methods", "maddpg+mbds,maddpg+safe",
    "--seeds", "2", "--episodes", "1", "--test-runs", "2",
    "--batch-size", "16", "--warmup", "32", "--update-every", "10", "--quiet",
    "--coverage-transitions", "3000",
]  # fmt: skip


def _mbds(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mbds_formal.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    from mbds_formal.models.collect import collect
    from mbds_formal.models.train import train
    from mbds_formal.models.world import ModelConfig

    folder = tmp_path_factory.mktemp("model")
    data = collect("spread", 3, 6000, brake=False, seed=2)
    lm, _ = train(data, ModelConfig(max_epochs=6, seed=0), delta=0.05, min_gap=0.01)
    return lm.save(folder / "spread.pt")


def test_the_experiment_runs_and_its_numbers_come_from_the_episodes(model, tmp_path) -> None:
    out = tmp_path / "res"
    r = _mbds(
        "experiment", "mbds", *TINY, "--model", f"spread={model}", "-o", str(out), cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["meta"]["experiment"] == "mbds"
    from mbds_formal.models.files import weights_sha256

    for run in doc["runs"]:
        c = run["config"]
        assert c["brake"] is False
        if c["method"].endswith("+mbds"):
            assert c["model"] == str(model) and c["model_sha256"] == weights_sha256(model)
        else:
            assert c["model"] == "" and c["model_sha256"] == ""
    # the safety rate, recomputed from episodes.csv
    rates: dict[tuple[str, int], float] = {}
    with open(out / "episodes.csv", newline="") as f:
        rows = [row for row in csv.DictReader(f) if row["phase"] == "test"]
    for method in ("maddpg+mbds", "maddpg+safe"):
        for seed in (0, 1):
            mine = [r for r in rows if r["method"] == method and int(r["seed"]) == seed]
            assert len(mine) == 2
            steps = sum(int(r["steps"]) for r in mine)
            hit = sum(int(r["collision_steps"]) for r in mine)
            assert 0 <= hit <= steps and all(
                int(r["collision_steps"]) <= int(r["collisions"]) for r in mine
            )
            rates[(method, seed)] = 1 - hit / steps
    from mbds_formal.marl.mbds_experiment import safety_rate, table_rows
    from mbds_formal.marl.mpe_experiment import read_mpe_results

    results, meta = read_mpe_results(out)
    for res in results:
        assert safety_rate(res) == pytest.approx(rates[(res.config.method, res.config.seed)])
    for row in table_rows(results):
        xs = [rates[(row["method"], s)] for s in (0, 1)]
        assert row["safety"][0] == pytest.approx(sum(xs) / 2)
    assert (out / "safety.png").stat().st_size > 0
    # the report rebuilds the doc from the folder
    r = _mbds("report", str(out), "--doc", str(tmp_path / "mbds.md"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "mbds.md").read_text()
    assert "safety rate" in text and (tmp_path / "mbds" / "safety.png").is_file()
    # the model's coverage on fresh rollouts at the sweep's N, recomputed here
    from mbds_formal.models.check import coverage
    from mbds_formal.models.files import load_model

    (rec,) = meta["coverage"]
    again = coverage(load_model(model), "spread", 3, 3000)
    assert rec == again.to_json() and rec["agents"] == 3 and rec["transitions"] >= 3000
    assert f"| spread | 3 | {again.n} of {again.transitions} | {again.rate:.4f}" in text


@pytest.mark.parametrize(
    "args, words",
    [
        (["--model", "spreadx"], "TASK=FILE"),
        (["--model", "adversary=m.pt"], "TASK=FILE"),
        (["--delta", "1.5"], "(0, 1)"),
        (["--confidence", "1"], "(0, 1)"),
        (["--coverage-transitions", "-5"], ">= 0"),
        (["--methods", "maddpg+cbf"], "maddpg+cbf"),
        (["--model", "spread=missing.pt"], "missing.pt"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, args, words) -> None:
    out = tmp_path / "res"
    base = [a for a in TINY]
    if "--methods" in args:
        i = base.index("--methods")
        del base[i : i + 2]
    r = _mbds("experiment", "mbds", *base, *args, "-o", str(out), cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in r.stderr
    assert not (out / "results.json").exists() and not (out / "runs").exists()


def test_model_flags_are_refused_on_the_table_1_experiment(tmp_path) -> None:
    r = _mbds(
        "experiment", "mpe", "--model", "spread=m.pt", "-o", str(tmp_path / "o"), cwd=tmp_path
    )
    assert r.returncode == 2 and "mbds experiment mbds" in r.stderr


@pytest.mark.parametrize("name", ["mbds", "mbds-p0"])
def test_the_committed_results_doc_is_what_the_report_writes(tmp_path, name) -> None:
    """docs/results/mbds.md (penalty 1) and mbds-p0.md (penalty 0) are re-derived from
    their folders (results.json and episodes.csv) by ``mbds report``: every number and
    verdict in them comes from there."""
    from tests.conftest import REPO

    folder = REPO / "docs" / "results" / name
    doc = tmp_path / f"{name}.md"
    r = _mbds("report", f"docs/results/{name}", "--doc", str(doc), cwd=REPO)
    assert r.returncode == 0, r.stderr
    want = (REPO / "docs" / "results" / f"{name}.md").read_text()
    got = doc.read_text().replace(f"--doc {doc}`", f"--doc docs/results/{name}.md`")
    assert got == want
    assert (folder / "safety.png").is_file()
