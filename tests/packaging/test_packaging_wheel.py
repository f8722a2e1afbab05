"""The built wheel carries every file the packages open at run time, and the contract loads from
it alone (not from the source tree an editable install points at)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("rlks_ros", "sim_nodes")


def _data_files() -> set[str]:
    """Every non-Python file of the packages in the source tree (documentation aside)."""
    out = set()
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*"):
            if p.is_file() and p.suffix not in (".py", ".pyc", ".md") and "__pycache__" not in p.parts:
                out.add(p.relative_to(ROOT).as_posix())
    return out


def test_the_wheel_holds_every_data_file_and_loads_the_contract(tmp_path):
    src = tmp_path / "src"  # a copy: setuptools builds in the tree, and an old build/ would hide a gap
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "--quiet", "--disable-pip-version-check", "-w", str(tmp_path), str(src)],
                   check=True, cwd=tmp_path, capture_output=True)
    wheel = next(tmp_path.glob("rlks_ros-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    data = _data_files()
    assert "rlks_ros/data/prescribed_impedance.json" in data
    assert not data - names, f"missing from {wheel.name}: {sorted(data - names)}"

    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = ("import rlks_ros.contract as c, sim_nodes.prosthesis.body; "
            f"assert c.PRESCRIBED_PATH.is_relative_to({str(site)!r}); print(c.prescribed_impedance().shape)")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    # -I would drop the venv's site-packages (numpy); -P keeps the working directory off the path
    run = subprocess.run([sys.executable, "-P", "-c", code], env=env, cwd=tmp_path, capture_output=True,
                         text=True)
    assert run.returncode == 0 and run.stdout.strip() == "(4, 3)", run.stderr[-2000:]
