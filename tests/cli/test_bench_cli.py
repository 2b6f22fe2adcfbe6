"""``mbds bench``: the LTL benchmark at a tiny size, and section replacement in docs."""

from __future__ import annotations

from mbds_formal.bench.ltl import format_markdown, generated_family, run_ltl_bench, summary
from mbds_formal.commands.bench import replace_section


def test_ltl_bench_rows_agree_with_mona():
    fams = [f for f in generated_family(max_x=2, max_gx=2, max_k=2, agents=[2, 3])]
    rows = run_ltl_bench(fams, mona=True, repeats=1, mona_repeats=1)
    assert [r["name"] for r in rows] == [n for n, _ in fams]
    table = format_markdown(rows)
    assert table.count("\n") == len(rows) + 2
    if rows[0]["mona_states"] is not None:  # MONA present (CI installs it)
        assert all(r["same_size"] for r in rows), rows
        assert "equal minimal sizes on 8/8" in summary(rows)


def test_replace_section_keeps_other_sections(tmp_path):
    doc = tmp_path / "b.md"
    doc.write_text("# Benchmarks\n\nintro\n\n## A\n\nold a\n\n## B\n\nold b\n")
    replace_section(str(doc), "A", "new a")
    text = doc.read_text()
    assert "new a" in text and "old a" not in text and "old b" in text and "intro" in text
    replace_section(str(doc), "C", "c body")
    assert doc.read_text().rstrip().endswith("c body")


def test_shield_bench_reports_every_row_as_it_completes():
    from mbds_formal.bench.shields import run_shield_bench

    seen: list[tuple[str, int]] = []
    res = run_shield_bench(
        size=8,
        agents=(2,),
        k=1,
        steps=2,
        timeout=30,
        ks=(1,),
        group_sizes=(1, 2),
        schemes=("dynamic", "central"),
        query_agents=(2,),
        specs=[],
        on_row=lambda table, row, total: seen.append((table, total)),
    )
    rows = sum(len(v) for v in res.values())
    assert len(seen) == rows == 6 and {t for _, t in seen} == {6}
    assert [t for t, _ in seen] == ["query", "recompute", "recompute", *["scaling"] * 3]


def test_bench_ltl_says_what_is_missing_for_the_mona_column(monkeypatch):
    """No silent fallback: asked for the MONA column without MONA, the bench says so."""
    import shutil

    import pytest

    from mbds_formal.bench import ltl as bench_ltl
    from mbds_formal.errors import BackendError
    from mbds_formal.ltl.parser import parse_formula

    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(BackendError, match="mona binary is not on PATH.*--no-mona"):
        bench_ltl.run_ltl_bench([("g", parse_formula("G a"))], mona=True)
    rows = bench_ltl.run_ltl_bench([("g", parse_formula("G a"))], mona=False, repeats=1)
    assert rows[0]["mona_states"] is None
