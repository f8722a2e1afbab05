"""The documentation's generated tables are the committed records' (`rlks report results --docs`),
and the README stays an entry point (about 300 lines; the analyses are in docs/)."""

from __future__ import annotations

from pathlib import Path

from rlks_ros.experiments import docs

ROOT = Path(__file__).resolve().parents[2]
FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_every_generated_table_matches_the_committed_records():
    n = sum(len(docs.blocks(f.read_text())) for f in FILES)
    assert n >= 20  # the tables are generated, not copied
    assert docs.stale(FILES, ROOT / "results") == []


def test_a_stale_table_is_found_and_rewritten(tmp_path):
    title = "prosthesis: all targets pooled (results/prosthesis/results.json)"
    f = tmp_path / "x.md"
    f.write_text(f"text\n<!-- report: {title} -->\n| stale |\n<!-- /report -->\nmore\n")
    assert docs.stale([f], ROOT / "results") == [f"{f}: {title}"]
    assert docs.update([f], ROOT / "results") == [f] and docs.stale([f], ROOT / "results") == []
    assert f.read_text().startswith("text\n") and f.read_text().endswith("more\n")


def test_the_readme_is_an_entry_point():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 300, len(lines)
