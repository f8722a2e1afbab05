"""The shape of the ROS side: a contract that a device driver can import cheaply, plant nodes that
depend on the contract and not on the tuner's nodes, and node files that hold a node and main()."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
NODE_FILES = [*sorted((ROOT / "rlks_ros" / "nodes").glob("*.py")), ROOT / "sim_nodes" / "gait_node.py"]


def test_importing_the_contract_pulls_in_no_simulator_learner_or_ros():
    code = ("import sys, rlks_ros.contract as c; c.FeatureSpec(); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('pybullet', 'gymnasium', 'torch', 'rclpy', 'numba', 'sim_nodes')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_sim_nodes_import_nothing_from_the_tuner_nodes():
    for path in sorted((ROOT / "sim_nodes").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                assert not name.startswith("rlks_ros.nodes"), f"{path.relative_to(ROOT)} imports {name}"


def test_node_files_are_thin():
    sizes = {p.relative_to(ROOT).as_posix(): len(p.read_text().splitlines()) for p in NODE_FILES}
    assert max(sizes.values()) < 350, sizes
