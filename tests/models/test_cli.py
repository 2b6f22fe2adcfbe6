"""``mbds model collect|train|check``: a small run, and bad input (one line, exit 2,
no traceback, no output file)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from tests.cli.helpers import run

pytest.importorskip("torch")


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("model_cli")
    data, model = d / "data.npz", d / "model.pt"
    from mbds_formal.cli import main

    assert (
        main(
            [
                "model",
                "collect",
                "--env",
                "adversary",
                "--agents",
                "3",
                "--transitions",
                "6000",
                "--seed",
                "4",
                "-o",
                str(data),
                "--quiet",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "model",
                "train",
                str(data),
                "-o",
                str(model),
                "--delta",
                "0.05",
                "--epochs",
                "8",
                "--quiet",
            ]
        )
        == 0
    )
    return {"data": data, "model": model, "dir": d}


def test_collect_train_check(files, capsys):
    code, out, err = run(
        capsys,
        "model",
        "check",
        files["model"],
        "--env",
        "adversary",
        "--agents",
        "3",
        "--transitions",
        "3000",
        "--quiet",
    )
    assert code == 0, err
    assert "coverage:" in out and "Clopper-Pearson" in out and "PASS" in out
    side = json.loads(files["model"].with_suffix(".pt.json").read_text())
    assert side["calibration"]["delta"] == 0.05
    assert side["resolution"] == {
        "position_resolution": 0.05,
        "velocity_resolution": 0.25,
        "velocity_rest_cells": 6,
    }


def _one_line(code: int, err: str) -> None:
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err


def test_check_with_the_training_seed_is_refused(files, capsys):
    code, _, err = run(
        capsys,
        "model",
        "check",
        files["model"],
        "--env",
        "adversary",
        "--agents",
        "3",
        "--seed",
        "4",
    )
    _one_line(code, err)
    assert "not fresh" in err


def test_mismatched_env_is_refused(files, capsys):
    code, _, err = run(
        capsys, "model", "check", files["model"], "--env", "spread", "--agents", "3", "--no-brake"
    )
    _one_line(code, err)
    assert "trained on adversary with the brake" in err and "--no-brake" in err


def test_corrupted_model_is_refused(files, capsys, tmp_path: Path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(files["model"].read_bytes()[:-30])
    bad.with_suffix(".pt.json").write_text(files["model"].with_suffix(".pt.json").read_text())
    code, _, err = run(capsys, "model", "check", bad, "--env", "adversary", "--agents", "3")
    _one_line(code, err)
    assert str(bad) in err and "SHA-256" in err


def _bad_npz(path: Path, src: Path) -> None:
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["v_next"] = arrays["v_next"][:, :1].copy()
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path.write_bytes(buf.getvalue())


@pytest.mark.parametrize(
    "case",
    ["wrong-shapes", "delta-zero", "delta-big", "output-folder", "missing-data", "no-folder"],
)
def test_bad_train_inputs(files, capsys, tmp_path: Path, case: str):
    data, out = files["data"], tmp_path / "m.pt"
    extra: list[str] = []
    words = ""
    if case == "wrong-shapes":
        data = tmp_path / "bad.npz"
        _bad_npz(data, files["data"])
        words = "array 'v_next' has shape (6000, 1)"
    elif case == "delta-zero":
        extra, words = ["--delta", "0"], "not in (0, 1)"
    elif case == "delta-big":
        extra, words = ["--delta", "1.2"], "not in (0, 1)"
    elif case == "output-folder":
        out = tmp_path / "folder"
        out.mkdir()
        words = "is a folder"
    elif case == "missing-data":
        data, words = tmp_path / "nothing.npz", "no such file"
    elif case == "no-folder":
        out, words = tmp_path / "nowhere" / "m.pt", "folder does not exist"
    code, _, err = run(capsys, "model", "train", data, "-o", out, "--quiet", *extra)
    _one_line(code, err)
    assert words in err, err
    if case != "output-folder":
        assert not out.exists()
    assert not out.with_suffix(".pt.json").exists()
    assert not [p for p in tmp_path.rglob(".*")], "a temporary file was left behind"


def test_collect_onto_a_folder_is_refused(capsys, tmp_path: Path):
    code, _, err = run(
        capsys,
        "model",
        "collect",
        "--env",
        "spread",
        "--agents",
        "2",
        "--transitions",
        "10",
        "-o",
        tmp_path,
        "--quiet",
    )
    _one_line(code, err)
    assert "is a folder" in err


def test_too_few_calibration_points_is_one_line(files, capsys, tmp_path: Path):
    out = tmp_path / "m.pt"
    code, _, err = run(
        capsys,
        "model",
        "train",
        files["data"],
        "-o",
        out,
        "--delta",
        "0.0001",
        "--epochs",
        "1",
        "--quiet",
    )
    _one_line(code, err)
    assert "too few for delta" in err and not out.exists()
