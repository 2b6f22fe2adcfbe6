"""``mbds bench sweep``: both executors run the same sweep and agree."""

from __future__ import annotations

import pytest

pytest.importorskip("ray")


def test_bench_sweep_runs_both_executors_and_they_agree() -> None:
    from mbds_formal.bench.sweep import bench_sweep, sweep_table

    rows = bench_sweep(seeds=1, episodes=3, jobs=2, repeats=1, progress=False)
    assert [r.executor for r in rows] == ["local", "ray"]
    assert all(r.same for r in rows)
    assert all(r.wall > 0 and r.run_seconds > 0 for r in rows)
    table = sweep_table(rows, seeds=1, episodes=3)
    assert "| ray | 1 |" in table and "Ray minus the local pool" in table
