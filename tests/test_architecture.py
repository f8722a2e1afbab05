"""The layers of ARCHITECTURE.md, held against the code's imports (every import statement, also
those inside functions): a part imports only parts on lower layers, so the graph has no cycles and
at most as many floors as there are layers."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

LAYERS = {
    "rlks_ros.contract": 1, "rlks_ros.numerics": 1, "rlks_ros.interrupts": 1, "rlks_ros.modes": 1,
    "rlks_ros.params": 1, "rlks_ros.core": 1, "rlks_ros.bag": 1,
    "rlks_ros.rosutil": 2, "rlks_ros.tuning": 2, "rlks_ros.gait": 2,
    "sim_nodes": 3, "rlks_ros.knowledge": 3,
    "rlks_ros.tasks": 4, "rlks_ros.nodes": 4,
    "rlks_ros.experiments": 5,
    "rlks_ros.app": 6,
}
"""Each part (a module or a package of the tree) and its layer (ARCHITECTURE.md)."""


def _part(module: str) -> str | None:
    for name in sorted(LAYERS, key=len, reverse=True):
        if module == name or module.startswith(name + "."):
            return name
    return None


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            out.add(module)
            out |= {f"{module}.{a.name}" for a in node.names}  # `from pkg import submodule`
    return out


def _edges() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {}
    for pkg in ("rlks_ros", "sim_nodes"):
        for path in (ROOT / pkg).rglob("*.py"):
            src = _part(_module_name(path))
            if src is None:
                continue  # the package faces (rlks_ros/__init__.py)
            for module in _imports(path):
                dst = _part(module)
                if dst is not None and dst != src:
                    edges.setdefault(src, set()).add(dst)
    return edges


def test_every_part_has_a_layer():
    paths = [p for pkg in ("rlks_ros", "sim_nodes") for p in (ROOT / pkg).rglob("*.py")]
    unknown = sorted(_module_name(p) for p in paths
                     if _part(_module_name(p)) is None and _module_name(p) != "rlks_ros")
    assert not unknown, f"modules without a layer in ARCHITECTURE.md: {unknown}"


def test_imports_go_down_the_layers_only():
    wrong = [f"{src} (layer {LAYERS[src]}) imports {dst} (layer {LAYERS[dst]})"
             for src, dsts in _edges().items() for dst in dsts if LAYERS[dst] >= LAYERS[src]]
    assert not wrong, "\n".join(wrong)


def test_the_graph_has_at_most_seven_floors():
    edges = _edges()
    floor: dict[str, int] = {}

    def height(part: str, seen: tuple[str, ...] = ()) -> int:
        assert part not in seen, f"import cycle: {' -> '.join((*seen, part))}"
        if part not in floor:
            floor[part] = 1 + max((height(d, (*seen, part)) for d in edges.get(part, ())), default=0)
        return floor[part]

    assert max(height(p) for p in LAYERS) <= 7, floor
