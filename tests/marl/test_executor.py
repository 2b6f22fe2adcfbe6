"""Sweeps on the executors (issue 15): records per run, resume, faults, Ray against the
local executor, and bad input.

The Ray tests share one local Ray (``num_cpus=2``, started once for the module) and the
tiniest gridworld sweep: ISR, 2 agents, ``cq`` and ``cq+ds``, 2 seeds, 3 episodes.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import sys
import time
from pathlib import Path

import pytest

from mbds_formal.errors import ExperimentError, FormatError
from mbds_formal.marl.executor import (
    CRASH_HOOK,
    RECORD_SCHEMA,
    Executor,
    load_records,
    read_record,
    run_id,
    run_sweep,
)
from mbds_formal.marl.experiment import RunConfig, run_one, sweep
from mbds_formal.marl.results import record_codec, write_results
from tests.cli.helpers import run

TINY = ["--map", "ISR", "--agents", "2", "--methods", "cq,cq+ds", "--seeds", "2"]
TINY += ["--episodes", "3", "--solo-episodes", "20", "--max-steps", "30", "--k", "2"]
TINY += ["--no-figures", "--quiet"]


def _configs() -> list[RunConfig]:
    return [
        RunConfig(
            map="ISR",
            agents=2,
            method=m,
            seed=s,
            episodes=3,
            max_steps=30,
            solo_episodes=20,
            k=2,
        )
        for m in ("cq", "cq+ds")
        for s in (0, 1)
    ]


def _untimed(doc: object) -> object:
    """A results document without its timings (seconds, ms per step) and without the
    executor's name."""
    if isinstance(doc, dict):
        timing = ("seconds", "_ms_")
        return {
            k: _untimed(v)
            for k, v in doc.items()
            if not any(t in k for t in timing) and k != "executor"
        }
    if isinstance(doc, list):
        return [_untimed(x) for x in doc]
    return doc


def _results(folder: Path) -> object:
    return _untimed(json.loads((folder / "results.json").read_text()))


def _episodes(folder: Path) -> list[list[str]]:
    """episodes.csv without its timing columns (``seconds``, ``shield_seconds``)."""
    rows = [line.split(",") for line in (folder / "episodes.csv").read_text().splitlines()]
    keep = [i for i, name in enumerate(rows[0]) if not name.endswith("seconds")]
    return [[r[i] for i in keep] for r in rows]


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory) -> Path:
    """The tiny sweep on the local executor, in this process, through the command."""
    folder = tmp_path_factory.mktemp("local") / "res"
    from mbds_formal.cli import main

    assert main(["experiment", "gridworld", *TINY, "-o", str(folder)]) == 0
    return folder


# ---------------------------------------------------------------- records and ids
def test_run_ids_hash_every_setting_and_the_schema():
    codec = record_codec()
    a, b = _configs()[:2]
    assert run_id(codec, a) == run_id(codec, RunConfig(**vars(a)))
    assert len({run_id(codec, c) for c in _configs()}) == 4
    assert run_id(codec, a) != run_id(codec, RunConfig(**{**vars(a), "penalty": -9.0}))
    other = type(codec)(**{**vars(codec), "schema": "mbds-experiment/4"})
    assert run_id(other, a) != run_id(codec, a)


def test_records_are_written_as_runs_finish_and_read_back(tmp_path, local_sweep):
    records = sorted((local_sweep / "runs").glob("*.json"))
    assert len(records) == 4
    codec = record_codec()
    for p in records:
        doc = json.loads(p.read_text())
        assert doc["schema"] == RECORD_SCHEMA and doc["status"] == "ok"
        assert doc["results_schema"] == "mbds-experiment/3"
        o = read_record(p, codec)
        assert o.run_id == p.stem == run_id(codec, o.config)
        assert len(o.result.episodes) == 3
    outcomes, bad = load_records(local_sweep, codec)
    assert not bad and [o.config for o in outcomes] == _configs()  # the codec's order
    # results rebuilt from the records are the results the command wrote
    write_results([o.result for o in outcomes], tmp_path, figures=False)
    assert _results(tmp_path) == _results(local_sweep)
    assert _episodes(tmp_path) == _episodes(local_sweep)


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda t: t[: len(t) // 2], "not valid JSON"),
        (lambda t: t.replace('"seed": 0', '"seed": 7', 1), "is not its configuration's"),
        (lambda t: t.replace(RECORD_SCHEMA, "mbds-run/0"), "not a run record"),
        (lambda t: t.replace('"status": "ok"', '"status": "maybe"'), "neither"),
        (lambda t: t.replace('"episodes": [', '"episodes": [[0, 1.0],', 1), "a bad result"),
    ],
)
def test_bad_records_are_refused_naming_the_file(tmp_path, local_sweep, edit, needle):
    src = sorted((local_sweep / "runs").glob("*.json"))[0]
    p = tmp_path / src.name
    p.write_text(edit(src.read_text()))
    with pytest.raises(FormatError, match=needle) as e:
        read_record(p, record_codec())
    assert str(p) in str(e.value)


# ---------------------------------------------------------------- resume
def test_resume_runs_only_the_missing_runs_and_equals_an_uninterrupted_sweep(
    tmp_path, capsys, local_sweep
):
    folder = tmp_path / "res"
    cfgs = _configs()
    first = sweep(cfgs[:3], folder, progress=False)  # "interrupted" after three runs
    assert len(first.results) == 3
    kept = {p.name: p.read_text() for p in (folder / "runs").glob("*.json")}
    victim = sorted(kept)[0]
    (folder / "runs" / victim).write_text(kept[victim][:100])  # a partial record
    code, _, err = run(capsys, "experiment", "gridworld", *TINY, "-o", folder, "--resume")
    assert code == 0, err
    assert "4 runs on local, in one process: 2 ran now, 2 resumed" in err, err
    assert "ran again:" in err and "its record is unreadable" in err
    for name, text in kept.items():  # the two good records were not run again
        if name != victim:
            assert (folder / "runs" / name).read_text() == text
    assert _results(folder) == _results(local_sweep)
    assert _episodes(folder) == _episodes(local_sweep)


def test_a_folder_with_records_needs_resume_and_the_same_settings(tmp_path, capsys):
    folder = tmp_path / "res"
    sweep(_configs()[:1], folder, progress=False)
    before = sorted(p.name for p in folder.rglob("*"))
    code, _, err = run(capsys, "experiment", "gridworld", *TINY, "-o", folder)
    assert code == 2 and "--resume" in err and len(err.strip().splitlines()) == 1, err
    code, _, err = run(
        capsys, "experiment", "gridworld", *TINY, "--episodes", "4", "-o", folder, "--resume"
    )
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "ISR cq seed 0 with other settings (episodes 3, not 4)" in err, err
    assert sorted(p.name for p in folder.rglob("*")) == before  # nothing written


def test_report_reads_the_records_of_an_unfinished_sweep(tmp_path, capsys, local_sweep):
    folder = tmp_path / "res"
    sweep(_configs(), folder, progress=False)  # records only: no results.json yet
    assert not (folder / "results.json").exists()
    code, out, err = run(capsys, "report", folder)
    assert code == 0, err
    assert "4 run records" in err and "4 finished, 0 failed, 0 unreadable" in err
    _, want, _ = run(capsys, "report", local_sweep)
    strip = [line.rsplit("|", 2)[0] for line in out.splitlines()]  # the s/run column aside
    assert strip == [line.rsplit("|", 2)[0] for line in want.splitlines()]


# ---------------------------------------------------------------- faults, locally
def test_a_raising_run_is_recorded_as_failed_and_the_rest_complete(tmp_path):
    cfgs = _configs()
    bad = RunConfig(**{**vars(cfgs[0]), "method": "cq+zz"})  # run_one raises
    folder = tmp_path / "res"
    report = sweep([*cfgs, bad], folder, executor=Executor(jobs=2), progress=False)
    assert len(report.results) == 4
    (f,) = report.failures
    assert f.config == bad and f.error_type == "ExperimentError" and "cq+zz" in f.error
    assert "1 of 5 runs failed" in report.summary() and "ISR cq+zz seed 0" in report.summary()
    doc = json.loads((folder / "runs" / f"{f.run_id}.json").read_text())
    assert doc["status"] == "failed" and doc["error"]["type"] == "ExperimentError"
    assert "Traceback" in doc["error"]["traceback"]
    with pytest.raises(ExperimentError, match="1 of 5 runs failed: ISR cq\\+zz seed 0"):
        from mbds_formal.marl.experiment import run_experiment

        run_experiment([*cfgs, bad], jobs=1, progress=False)


def test_local_worker_that_dies_is_run_again(tmp_path, monkeypatch, local_sweep):
    marker = tmp_path / "hook"
    marker.mkdir()
    monkeypatch.setenv(CRASH_HOOK, str(marker))
    folder = tmp_path / "res"
    report = sweep(_configs(), folder, executor=Executor(jobs=2), progress=False)
    assert (marker / "crashed").exists()  # a worker process did exit
    assert not report.failures and len(report.results) == 4
    write_results(report.results, folder, figures=False)
    assert _results(folder) == _results(local_sweep)


def test_the_crash_hook_never_fires_in_the_driver(tmp_path, monkeypatch):
    monkeypatch.setenv(CRASH_HOOK, str(tmp_path))
    report = run_sweep(_configs()[:1], run_one, record_codec(), None)
    assert len(report.results) == 1 and not (tmp_path / "crashed").exists()


# ---------------------------------------------------------------- bad input, no Ray needed
def test_unreachable_address_fails_fast_and_writes_nothing(tmp_path, capsys):
    folder = tmp_path / "res"
    port = _closed_port()
    t0 = time.perf_counter()
    argv = ["experiment", "gridworld", *TINY, "--executor", "ray", "--address"]
    code, out, err = run(capsys, *argv, f"127.0.0.1:{port}", "-o", folder)
    assert time.perf_counter() - t0 < 5.0
    assert code == 2 and not out and len(err.strip().splitlines()) == 1, err
    assert f"cannot reach a Ray cluster at 127.0.0.1:{port}" in err and "ray start --head" in err
    assert not folder.exists()


def test_address_auto_without_a_cluster_says_how_to_start_one(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path / "no-ray"))
    folder = tmp_path / "res"
    argv = ["experiment", "gridworld", *TINY, "--executor", "ray", "--address", "auto"]
    code, _, err = run(capsys, *argv, "-o", folder)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "no Ray cluster found" in err and "ray start --head" in err
    assert not folder.exists()


@pytest.mark.parametrize("executor", ["local", "ray"])
def test_output_that_is_a_file_is_one_line(tmp_path, capsys, executor):
    out = tmp_path / "taken"
    out.write_text("mine\n")
    code, _, err = run(capsys, "experiment", "gridworld", *TINY, "--executor", executor, "-o", out)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "exists and is not a folder" in err
    assert out.read_text() == "mine\n" and sorted(tmp_path.iterdir()) == [out]


def test_ray_missing_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    folder = tmp_path / "res"
    code, _, err = run(capsys, "experiment", "gridworld", *TINY, "--executor", "ray", "-o", folder)
    assert code == 2 and "pip install 'mbds-formal[ray]'" in err
    assert len(err.strip().splitlines()) == 1 and not folder.exists()


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--executor", "ray", "--jobs", "2"], "leave --jobs out"),
        (["--cpus-per-run", "2"], "--cpus-per-run is for --executor ray"),
        (["--address", "auto"], "use it with --executor ray"),
        (["--executor", "ray", "--address", "nowhere"], "expected auto or HOST:PORT"),
    ],
)
def test_flags_of_the_other_executor_are_refused(tmp_path, capsys, extra, needle):
    folder = tmp_path / "res"
    code, _, err = run(capsys, "experiment", "gridworld", *TINY, *extra, "-o", folder)
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not folder.exists()


# ---------------------------------------------------------------- on Ray
@pytest.fixture(scope="module")
def ray_local():
    """One local Ray with 2 CPUs for every Ray test of the module (the executor uses the
    Ray this process has, and leaves it running)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
    yield ray
    ray.shutdown()


def test_ray_gives_the_local_executors_results(ray_local, tmp_path, capsys, local_sweep):
    folder = tmp_path / "res"
    code, out, err = run(
        capsys, "experiment", "gridworld", *TINY, "--executor", "ray", "-o", folder
    )
    assert code == 0, err
    assert "4 runs on ray (a local Ray), 1 CPU per run: 4 ran now" in err
    assert ray_local.is_initialized()  # the Ray it found is left running
    doc = json.loads((folder / "results.json").read_text())
    assert doc["executor"].startswith("ray")
    assert _results(folder) == _results(local_sweep)
    assert _episodes(folder) == _episodes(local_sweep)


def test_ray_retries_a_worker_that_dies(ray_local, tmp_path, monkeypatch, local_sweep):
    marker = tmp_path / "hook"
    marker.mkdir()
    monkeypatch.setenv(CRASH_HOOK, str(marker))
    folder = tmp_path / "res"
    report = sweep(_configs(), folder, executor=Executor(kind="ray"), progress=False)
    assert (marker / "crashed").exists()  # one worker exited; Ray ran its task again
    assert not report.failures and len(report.results) == 4
    write_results(report.results, folder, figures=False)
    assert _results(folder) == _results(local_sweep)


def test_ray_records_a_raising_run_as_failed(ray_local, tmp_path):
    cfgs = _configs()
    bad = RunConfig(**{**vars(cfgs[1]), "method": "iql+zz"})
    report = sweep([bad, *cfgs], tmp_path / "res", executor=Executor(kind="ray"), progress=False)
    assert [o.failed for o in report.outcomes] == [True, False, False, False, False]
    assert report.failures[0].error_type == "ExperimentError"
    assert "1 of 5 runs failed" in report.summary()


def test_ray_resume_counts_the_finished_runs(ray_local, tmp_path, capsys, local_sweep):
    folder = tmp_path / "res"
    sweep(_configs()[2:], folder, progress=False)
    argv = ["experiment", "gridworld", *TINY, "--executor", "ray", "--resume", "-o", folder]
    code, _, err = run(capsys, *argv)
    assert code == 0 and "2 ran now, 2 resumed" in err, err
    assert _results(folder) == _results(local_sweep)


def test_unreachable_address_is_said_even_with_a_ray_running(ray_local, tmp_path):
    ex = Executor(kind="ray", address=f"127.0.0.1:{_closed_port()}")
    with pytest.raises(ExperimentError, match="cannot reach a Ray cluster"):
        sweep(_configs(), tmp_path / "res", executor=ex, progress=False)
    assert not (tmp_path / "res").exists()


def test_ray_is_quiet_on_stderr(ray_local, tmp_path, capfd):
    os.environ.pop(CRASH_HOOK, None)
    sweep(_configs()[:2], tmp_path / "res", executor=Executor(kind="ray"), progress=False)
    assert capfd.readouterr().err == ""


MPE = ["--task", "spread", "--agents", "4", "--methods", "maddpg+ds,ddpg", "--seeds", "1"]
MPE += ["--episodes", "3", "--test-runs", "2", "--max-cycles", "6", "--batch-size", "8"]
MPE += ["--warmup", "12", "--update-every", "6", "--no-figures", "--quiet"]


def test_mpe_on_ray_equals_local_and_reports_from_its_records(ray_local, tmp_path, capsys):
    pytest.importorskip("torch")
    code, _, err = run(capsys, "experiment", "mpe", *MPE, "-o", tmp_path / "local")
    assert code == 0, err
    code, _, err = run(
        capsys, "experiment", "mpe", *MPE, "--executor", "ray", "-o", tmp_path / "ray"
    )
    assert code == 0, err

    def numbers(folder: Path) -> object:
        doc = json.loads((folder / "results.json").read_text())
        return _untimed({k: v for k, v in doc.items() if k != "meta"})

    assert numbers(tmp_path / "ray") == numbers(tmp_path / "local")
    assert _episodes(tmp_path / "ray") == _episodes(tmp_path / "local")
    meta = json.loads((tmp_path / "ray" / "results.json").read_text())["meta"]
    assert meta["executor"].startswith("ray") and "--executor ray" in meta["command"]
    (tmp_path / "ray" / "results.json").unlink()  # the records alone still report
    code, out, err = run(capsys, "report", tmp_path / "ray")
    assert code == 0 and "2 finished, 0 failed" in err and "| spread | 4 | MADDPG+DS |" in out
