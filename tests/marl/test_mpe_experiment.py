"""``mbds experiment mpe`` (issue 13, parts 3-5): tiny budgets through the command, the
files, determinism across reruns and ``--jobs``, zero collisions under a shield or filter
(counted by the env's physics), bad input, and the generated results document."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")

from mbds_formal.cli import main  # noqa: E402
from mbds_formal.errors import FormatError  # noqa: E402
from mbds_formal.marl.mpe_experiment import (  # noqa: E402
    MPE_SCHEMA,
    PAPER_TABLE1,
    claims,
    mpe_doc,
    read_mpe_results,
    same_policies,
)
from tests.cli.helpers import run  # noqa: E402

METHODS = "maddpg+ds,maddpg+safe,ddpg+ds,ddpg+safe,maddpg+cbf"
# 4 episodes of 6 steps, an update every 6 steps once 12 transitions are in: 3 updates
# (at steps 12, 18 and 24)
TINY = ["--agents", "4", "--episodes", "4", "--test-runs", "2", "--max-cycles", "6"]
TINY += ["--batch-size", "8", "--warmup", "12", "--update-every", "6", "--no-figures"]


def _numbers(doc: dict) -> list:
    """Every run's configuration and numbers, timings left out."""
    out = []
    for r in doc["runs"]:
        train = {k: v for k, v in r["train"].items() if "seconds" not in k and "_ms_" not in k}
        test = {k: v for k, v in r["test"].items() if k != "seconds"}
        out.append((r["config"], train, test))
    return out


def _episodes(path: Path) -> list[dict]:
    rows = list(csv.DictReader(path.open()))
    for r in rows:
        for k in list(r):
            if k.endswith("seconds"):
                del r[k]
    return rows


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    """Every method on both tasks at N = 4, seed 0, through the command (progress on):
    (folder, exit status, stdout, stderr)."""
    folder = tmp_path_factory.mktemp("mpe") / "res"
    argv = ["experiment", "mpe", "--task", "spread,adversary", "--methods", METHODS]
    argv += ["--seeds", "1", *TINY, "-o", str(folder)]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return folder, code, out.getvalue(), err.getvalue()


@pytest.fixture()
def smoke(ran):
    assert ran[1] == 0, ran[3]
    return ran[0]


def test_smoke_every_method_and_task(ran):
    smoke, code, out, err = ran
    assert code == 0, err
    assert "runs" in err and "episodes" in err and "10/10 runs" in err  # the progress bar
    assert "| spread | 4 | MADDPG+DS |" in out and "(b) DS earns more reward" in out

    doc = json.loads((smoke / "results.json").read_text())
    assert doc["schema"] == MPE_SCHEMA and len(doc["runs"]) == 10
    assert "mbds experiment mpe" in doc["meta"]["command"]
    seen = set()
    for r in doc["runs"]:
        c = r["config"]
        seen.add((c["task"], c["method"]))
        assert c["budget"] == "short" and c["agents"] == 4 and c["k"] == 2
        # the full learner config, overrides applied, the rest the preset's
        assert c["learner"]["batch_size"] == 8 and c["learner"]["min_buffer"] == 12
        assert c["learner"]["update_every"] == 6 and c["learner"]["lr"] == 0.01
        assert r["train"]["episodes"] == 4 and r["test"]["runs"] == 2
        assert r["train"]["updates"] == 3, r
        assert len(r["test"]["reward"]) == 2
    assert len(seen) == 10

    rows = list(csv.DictReader((smoke / "episodes.csv").open()))
    assert len(rows) == 10 * (4 + 2)
    assert {r["phase"] for r in rows} == {"train", "test"}
    for r in rows:
        assert int(r["steps"]) == 6
        if r["method"].endswith(("+ds", "+cbf")):
            # collisions are the env's own count (env.collisions() after every step)
            assert int(r["collisions"]) == 0, r
    assert (smoke / "summary.md").read_text().startswith("## Testing phase")

    results, meta = read_mpe_results(smoke)
    assert len(results) == 10 and meta["jobs"] == 1
    assert {len(r.train) for r in results} == {4} and {len(r.test) for r in results} == {2}


def test_rerun_and_jobs_give_the_same_numbers(smoke, capsys, tmp_path):
    first = json.loads((smoke / "results.json").read_text())
    sub = [c for c in _numbers(first) if c[0]["task"] == "spread"][:4]
    argv = ["experiment", "mpe", "--task", "spread", "--seeds", "1", *TINY, "--quiet"]
    argv += ["--methods", ",".join(c[0]["method"] for c in sub)]
    for jobs in (1, 2):
        out = tmp_path / f"j{jobs}"
        code, _, err = run(capsys, *argv, "--jobs", jobs, "-o", out)
        assert code == 0, err
        again = json.loads((out / "results.json").read_text())
        assert _numbers(again) == sub, jobs
        want = [
            r
            for r in _episodes(smoke / "episodes.csv")
            if r["task"] == "spread" and r["method"] in {c[0]["method"] for c in sub}
        ]
        assert _episodes(out / "episodes.csv") == want, jobs


def test_files_and_run_records_hold_the_same_numbers(smoke):
    """``mbds report`` reads the run records where a folder has them, and
    ``episodes.csv`` otherwise: both must give every float to the last digit (the
    timings too), or a rounding boundary makes the two documents differ."""
    from mbds_formal.marl.executor import load_records
    from mbds_formal.marl.mpe_experiment import record_codec

    outcomes, bad = load_records(smoke, record_codec())
    assert not bad and len(outcomes) == 10
    from_records = {o.result.config.key: o.result for o in outcomes}
    results, _ = read_mpe_results(smoke)
    for r in results:
        rec = from_records[r.config.key]
        assert r.train == rec.train and r.test == rec.test, r.config.key
        assert (r.train_seconds, r.test_seconds, r.seconds) == (
            rec.train_seconds,
            rec.test_seconds,
            rec.seconds,
        )


def test_read_refuses_a_truncated_file(smoke, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "results.json").write_text((smoke / "results.json").read_text())
    lines = (smoke / "episodes.csv").read_text().splitlines()
    (bad / "episodes.csv").write_text("\n".join(lines[:-3]) + "\n")
    with pytest.raises(FormatError, match="truncated"):
        read_mpe_results(bad)


def test_doc_and_report_from_the_files(smoke, capsys, tmp_path):
    results, meta = read_mpe_results(smoke)
    text = mpe_doc(results, meta, source=str(smoke), figures="figs")
    paper = PAPER_TABLE1[("spread", 4, "maddpg+safe")]
    assert f"{paper[0]:g} ± {paper[1]:g}" in text  # the paper's cell beside ours
    assert "(c) the MADDPG+DS − MADDPG+CBF gap widens with N" in text
    assert "![spread N=4](figs/spread-N4.png)" in text
    assert "## What the shielded policies do in testing" in text
    cs = claims(results)
    assert {c.claim[:3] for c in cs} == {"(a)", "(b)"}  # one N: no (c) or (d)
    assert all(c.verdict == "holds" for c in cs if c.claim.startswith("(a)"))
    doc = tmp_path / "mpe.md"
    code, out, err = run(capsys, "report", smoke, "--doc", doc)
    assert code == 0, err
    assert doc.read_text() == mpe_doc(results, meta, source=str(smoke), figures="mpe")
    assert (tmp_path / "mpe" / "spread-N4.png").read_bytes()[:4] == b"\x89PNG"
    assert "| adversary | 4 | MADDPG+CBF |" in out


def test_same_policies_compares_run_by_run(smoke):
    results, _ = read_mpe_results(smoke)
    spread = [r for r in results if r.config.task == "spread"]
    ma = next(r for r in spread if r.config.method == "maddpg+ds")
    dd = next(r for r in spread if r.config.method == "ddpg+ds")
    for a, b in zip(ma.test, dd.test, strict=True):
        b.reward = a.reward
    assert "of 1 seeds" in same_policies(spread)
    assert "| 1 of 1 seeds |" in same_policies(spread)
    dd.test[-1].reward += 0.5
    assert "| 0 of 1 seeds |" in same_policies(spread)


def test_claims_detect_collisions_and_gaps(smoke):
    """A claim that does not hold is reported so: a shielded run with a collision."""
    results, _ = read_mpe_results(smoke)
    ds = next(r for r in results if r.config.method == "maddpg+ds")
    ds.test[0].collisions = 3
    verdicts = {c.setting: c.verdict for c in claims(results) if c.claim.startswith("(a)")}
    assert verdicts[f"{ds.config.task} N=4 MADDPG+DS"] == "does not hold"


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--task", "tag"], "unknown task 'tag'"),
        (["--methods", "maddpg+xx"], "unknown method 'maddpg+xx'"),
        (["--agents", "1"], "N >= 2"),
        (["--agents", "4,x"], "not an integer"),
        (["--penalty", "-1"], "p must be"),
    ],
)
def test_bad_input_is_one_line(capsys, tmp_path, extra, needle):
    code, out, err = run(capsys, "experiment", "mpe", *extra, "-o", tmp_path / "o")
    assert code == 2 and needle in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_torch_missing_says_how_to_install(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    code, _, err = run(capsys, "experiment", "mpe", "-o", tmp_path / "o")
    assert code == 2 and "pip install 'mbds-formal[learn]'" in err
    assert len(err.strip().splitlines()) == 1


def test_the_committed_doc_is_rederived_from_its_data():
    """docs/results/mpe.md is what `mbds report docs/results/mpe --doc ... --beyond
    docs/results/mpe24` makes of the committed results (every number and verdict)."""
    from tests.conftest import REPO

    root = REPO / "docs" / "results"
    results, meta = read_mpe_results(root / "mpe")
    beyond = None
    if (root / "mpe24" / "results.json").is_file():
        more, more_meta = read_mpe_results(root / "mpe24")
        beyond = (more, more_meta, "docs/results/mpe24")
    text = mpe_doc(results, meta, source="docs/results/mpe", figures="mpe", beyond=beyond)
    assert text == (root / "mpe.md").read_text(encoding="utf-8")
