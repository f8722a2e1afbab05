"""The shape of the ROS side: a contract that a device driver can import cheaply, plants that
import nothing of the tuner but the contract (and the ROS plumbing for the gait node), a knowledge
server without a simulator, and node files that hold one node and its main()."""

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


def _imports(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            out.append(node.module or "")
    return out


def test_sim_nodes_import_only_the_contract_of_rlks_ros():
    contract = {"rlks_ros.contract", "rlks_ros.gait.features", "rlks_ros.gait.phases", "rlks_ros.gait.stream"}
    for path in sorted((ROOT / "sim_nodes").rglob("*.py")):
        allowed = contract | ({"rlks_ros.rosutil"} if path.name == "gait_node.py" else set())
        for name in _imports(path):
            if name.split(".")[0] == "rlks_ros":
                assert name in allowed, f"{path.relative_to(ROOT)} imports {name}"


def test_the_gait_cycle_node_imports_no_simulator_and_no_learner():
    code = ("import sys, rlks_ros.nodes.gait_cycles; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('pybullet', 'sim_nodes', 'torch', 'gymnasium', 'numba')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout


def test_the_knowledge_server_and_the_tuner_import_no_simulator_and_no_torch():
    """torch (seconds a process) loads with the first learner or MLP model, not with a node that
    may never build one (the product's tuner plans with a linear model); the command line's parser
    loads no scipy."""
    banned = {"import rlks_ros.nodes.knowledge_server": ("pybullet", "sim_nodes", "torch"),
              "import rlks_ros.nodes.tuner": ("pybullet", "sim_nodes", "torch"),
              "from rlks_ros.app.cli import build_parser; build_parser()": ("pybullet", "sim_nodes", "torch",
                                                                            "scipy")}
    for stmt, names in banned.items():
        code = f"import sys; {stmt}; print(sorted(m for m in sys.modules if m.split('.')[0] in {names!r}))"
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        assert out.stdout.strip().splitlines()[-1] == "[]", (stmt, out.stdout)


NODE_BASES = ("Node", "LifecycleNode", "ReleasingNode")
"""rclpy's node classes and the lifecycle node of `rlks_ros.rosutil`."""


def test_node_files_hold_one_node_and_main():
    for path in NODE_FILES:
        tree = ast.parse(path.read_text())
        classes = [n.name for n in tree.body if isinstance(n, ast.ClassDef)
                   and any(getattr(b, "id", "") in NODE_BASES for b in n.bases)]
        funcs = [n.name for n in tree.body if isinstance(n, ast.FunctionDef)]
        if path.name in ("knowledge_client.py", "tuner_params.py", "__init__.py"):
            assert not classes, path  # a node's parts, not a node
        else:
            assert len(classes) == 1 and "main" in funcs, (path.name, classes, funcs)
