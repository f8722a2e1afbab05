"""The records do not depend on the kernels a CPU would pick: the reproduction checks pass with
torch, MKL and OpenBLAS told to use other kernels and thread counts, because `rlks_ros.numerics`
sets the portable choice before they load (and that environment would have changed them)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rlks_ros import numerics

ROOT = Path(__file__).resolve().parents[2]
OTHER = {"ATEN_CPU_CAPABILITY": "default", "MKL_CBWR": "AUTO", "OPENBLAS_CORETYPE": "Sandybridge",
         "OMP_NUM_THREADS": "2", "MKL_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "2"}
"""Another kernel choice, as another CPU would make it (one every x86-64 CPU can run)."""

pytestmark = pytest.mark.skipif(not numerics.pinned(), reason="the portable kernels need x86-64 with AVX2")


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(OTHER, **extra)
    return env


def _fingerprint(env: dict[str, str]) -> dict:
    code = "import rlks_ros, json; from rlks_ros import numerics; print(json.dumps(numerics.fingerprint()))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_portable_choice_overrides_the_environment():
    pinned = _fingerprint(_env())
    assert pinned["portable"] and pinned["problems"] == []
    assert pinned["torch_cpu_capability"] == "AVX2" and pinned["torch_threads"] == 1
    assert all(lib["architecture"].lower() == "haswell" and lib["num_threads"] == 1
               for lib in pinned["openblas"]) and pinned["openblas"]
    native = _fingerprint(_env(RLKS_NUMERICS="native"))  # what the other choice would have run
    assert not native["portable"] and native["torch_cpu_capability"] == "DEFAULT"
    assert native["torch_threads"] == 2 and native["problems"]


def test_reproduction_checks_pass_under_another_kernel_choice():
    tests = ("tests/experiments/test_experiments_reproduce.py::test_prosthesis_run_reproduces[ks-init]",
             "tests/experiments/test_experiments_reproduce.py::test_pretrained_runs_reproduce_from_one_pretraining",
             "tests/experiments/test_experiments_reproduce.py::test_cartpole_runs_reproduce[naive]")
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests],
                         env=_env(), cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:]


def test_results_record_the_kernels_that_made_them():
    meta = json.loads((ROOT / "results" / "prosthesis" / "results.meta.json").read_text())
    fp = meta["numerics"]
    assert fp["portable"] and fp["problems"] == [] and fp["torch_cpu_capability"] == "AVX2"
    assert set(fp["versions"]) >= {"numpy", "torch", "scipy", "numba", "pybullet"}
