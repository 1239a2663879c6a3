"""`make bench` records its runs in benchmarks/RESULTS.md: newest first, dated, with commit and load."""

from __future__ import annotations

import sys
from datetime import UTC, datetime
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import run_all  # noqa: E402  (benchmarks/ is not a package)

STARTED = datetime(2026, 12, 17, 9, 5, tzinfo=UTC)


def _section(commit: str, output: str, rc: int = 0) -> str:
    return run_all.run_section(
        STARTED, commit, "1.00 / 0.80 / 0.50", "2.00 / 1.10 / 0.60", 11.6, [("bench_models.py", rc, output)]
    )


def test_a_run_says_when_where_and_under_what_load_and_keeps_each_output_verbatim():
    text = _section("abc1234 + uncommitted changes", "FNN 5.9x\n  1S-LSTM 3.4x\n", rc=1)
    assert text.startswith("## 2026-12-17 09:05 UTC, commit abc1234 + uncommitted changes\n")
    assert "1.00 / 0.80 / 0.50 before, 2.00 / 1.10 / 0.60 after" in text and "11.6 min" in text
    assert "### bench_models.py (exit 1: target missed or error)" in text
    assert "```text\nFNN 5.9x\n  1S-LSTM 3.4x\n```" in text


def test_runs_are_added_newest_first_below_the_header_and_older_ones_stay(tmp_path):
    path = tmp_path / "RESULTS.md"
    run_all.record(_section("1111111", "first"), path)
    assert path.read_text().startswith(run_all.HEADER)
    run_all.record(_section("2222222", "second"), path)
    text = path.read_text()
    assert text.count(run_all.RUNS_MARKER) == 1
    assert text.index("commit 2222222") < text.index("commit 1111111")
    assert "first" in text and "second" in text
    assert list(tmp_path.iterdir()) == [path]  # written atomically: no temporary file left beside it


def test_a_results_file_without_the_marker_is_left_alone_with_a_clear_error(tmp_path):
    path = tmp_path / "RESULTS.md"
    path.write_text("# someone's notes\n")
    with pytest.raises(SystemExit, match="RESULTS.md: the line .* is missing"):
        run_all.record(_section("1111111", "x"), path)
    assert path.read_text() == "# someone's notes\n"


def test_the_committed_results_have_a_place_for_the_next_run_and_the_readme_links_them():
    results = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    assert results.startswith(run_all.HEADER)
    assert "benchmarks/RESULTS.md" in (ROOT / "README.md").read_text()


def test_the_commit_is_a_short_hash_marked_when_the_tree_differs_from_it():
    commit = run_all._commit()
    head = commit.split(" ", 1)[0]
    assert commit.startswith("unknown") or (len(head) >= 7 and all(c in "0123456789abcdef" for c in head))
