"""A small, pickle-free file format for everything the project saves (knowledge, models, agents).

One `.npz` file: named float/int arrays plus a JSON header under the key ``__meta__`` that
carries the object's kind, the format version and its scalar settings. Loading never executes
code (``allow_pickle=False``), so a knowledge file from elsewhere is safe to open.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_VERSION = 1
_META_KEY = "__meta__"


def save_npz(path: str | Path, kind: str, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Path:
    """Write `arrays` and a JSON header ``{"kind", "format_version", **meta}`` to `path`."""
    path = Path(path)
    if _META_KEY in arrays:
        raise ValueError(f"array name {_META_KEY!r} is reserved")
    header = {"kind": kind, "format_version": FORMAT_VERSION, **meta}
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        np.savez(f, **{_META_KEY: np.array(json.dumps(header))}, **arrays)
    return path


def load_npz(path: str | Path,
             expect_kind: str | None = None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a file written by `save_npz`; returns (header, arrays)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"knowledge/model file {str(path)!r} does not exist")
    with np.load(path, allow_pickle=False) as data:
        if _META_KEY not in data:
            raise ValueError(f"{str(path)!r} is not an rlks file: it has no {_META_KEY!r} header")
        header = json.loads(str(data[_META_KEY]))
        arrays = {k: data[k] for k in data.files if k != _META_KEY}
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        raise ValueError(
            f"{str(path)!r}: format_version = {version!r} is not supported (expected {FORMAT_VERSION})"
        )
    if expect_kind is not None and header.get("kind") != expect_kind:
        raise ValueError(f"{str(path)!r}: kind = {header.get('kind')!r}, expected {expect_kind!r}")
    return header, arrays
