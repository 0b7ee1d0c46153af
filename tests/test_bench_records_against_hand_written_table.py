"""The benchmark records (bench/record.py) and their rendering (bench/results.py): every row
of the README's speed table carries its baseline and its commit, checked against a table
written out by hand."""

from __future__ import annotations

import json

import pytest

from bench import record, results


def test_record_stamps_commit_and_replaces_a_key(tmp_path):
    path = tmp_path / "records.json"
    record.record("a.one", "first", "1 s", path=path)
    record.record("a.one", "first again", "2 s", baseline="other, 4 s", ratio="×2", path=path)
    rows = json.loads(path.read_text(encoding="utf-8"))
    assert list(rows) == ["a.one"]
    row = rows["a.one"]
    assert row["measured"] == "2 s" and row["baseline"] == "other, 4 s"
    assert row["commit"] and row["commit"] != "unknown"  # the tests run in a git checkout
    assert row["measured_utc"][:2] == "20" and "cores" in row["machine"]


def _row(what, measured, commit, **extra):
    base = {"baseline": "", "ratio": "", "target": "", "met": None}
    return {
        **base,
        "what": what,
        "measured": measured,
        "commit": commit,
        "measured_utc": "2026-12-24 10:00",
        "machine": "x, 2 cores",
        "load_average": 1.5,
        **extra,
    }


def test_table_against_hand_written_markdown():
    rows = {
        "b": _row("B | piped", "3 ms", "abc", baseline="old, 9 ms", ratio="×3"),
        "a": _row("A", "1 s", "def", target="≤ 2 s", met=True),
    }
    assert results.benchmark_table(rows, ["a", "missing", "b"]).splitlines()[2:] == [
        "| A | 1 s | ≤ 2 s ✓ | — | — | `def`, 2026-12-24, 1.5 |",
        "| B \\| piped | 3 ms | — | old, 9 ms | ×3 | `abc`, 2026-12-24, 1.5 |",
    ]


def test_readme_table_replaced_between_markers_only():
    rows = {key: _row(key, "1 s", "c0ffee") for key in results.README_BENCHMARKS[:2]}
    text = "intro\n<!-- benchmarks -->\nold table\n<!-- end: benchmarks -->\nafter\n"
    new = results.update_readme(text, rows)
    assert new.startswith("intro\n<!-- benchmarks -->\n| what |")
    assert new.endswith("\n<!-- end: benchmarks -->\nafter\n")
    assert "old table" not in new and new.count("`c0ffee`") == 2
    assert results.update_readme(new, rows) == new  # again: the same page
    empty = results.update_readme("<!-- benchmarks -->\n<!-- end: benchmarks -->\n", rows)
    assert empty.count("`c0ffee`") == 2
    with pytest.raises(SystemExit, match="benchmarks"):
        results.update_readme("no markers", rows)
