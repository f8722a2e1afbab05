"""Tables in the documentation that `rlks report` makes: kept equal to the committed records.

A markdown file holds a generated table between two comments that name its `report_sections`
title::

    <!-- report: prosthesis: all targets pooled (results/prosthesis/results.json) -->
    | method | ... |
    <!-- /report -->

`update` rewrites every such block from the results (``rlks report results --docs README.md
docs/*.md``); `stale` lists the blocks that differ (``--check``; a test runs it on the committed
files). Every other word of the documentation is written by hand.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

from .report import report_sections

__all__ = ["BLOCK", "blocks", "update", "stale"]

BLOCK = re.compile(r"<!-- report: (?P<title>.+?) -->\n(?P<table>.*?)<!-- /report -->", re.S)


def blocks(text: str) -> list[tuple[str, str]]:
    """(title, table) of every generated block of a markdown text."""
    return [(m["title"], m["table"].strip()) for m in BLOCK.finditer(text)]


def _sections(results: str | Path) -> dict[str, str]:
    p = Path(results)
    files = sorted(p.rglob("results*.json")) if p.is_dir() else [p]
    stamp = tuple((str(f), f.stat().st_mtime_ns, f.stat().st_size) for f in files)
    return _sections_of(str(p.resolve()), str(p), stamp)


@lru_cache(maxsize=4)
def _sections_of(where: str, given: str, stamp: tuple) -> dict[str, str]:
    """The report's tables of one results tree (``where``, as ``given``), made once while its files
    are unchanged (``stamp``: every results file with its modification time and size)."""
    del where, stamp  # the cache key only
    return dict(report_sections(given))


def _render(text: str, sections: dict[str, str], where: str) -> str:
    def fill(m: re.Match[str]) -> str:
        title = m["title"]
        if title not in sections:
            raise ValueError(f"{where}: no report table titled {title!r} (rlks report lists the titles)")
        return f"<!-- report: {title} -->\n{sections[title]}\n<!-- /report -->"

    return BLOCK.sub(fill, text)


def update(files: Iterable[str | Path], results: str | Path = "results") -> list[Path]:
    """Rewrite the generated blocks of ``files`` from ``results``; returns the files changed."""
    sections = _sections(results)
    changed = []
    for f in map(Path, files):
        text = f.read_text()
        new = _render(text, sections, str(f))
        if new != text:
            f.write_text(new)
            changed.append(f)
    return changed


def stale(files: Iterable[str | Path], results: str | Path = "results") -> list[str]:
    """'file: title' of every generated block that the results would make differently."""
    sections = _sections(results)
    out = []
    for f in map(Path, files):
        for title, table in blocks(f.read_text()):
            if sections.get(title, "").strip() != table:
                out.append(f"{f}: {title}" + ("" if title in sections else " (no such report table)"))
    return out
