"""Before any test module imports numpy or torch: `rlks_ros` sets the portable kernel choice
(`rlks_ros/numerics.py`), so every test computes with the kernels the committed records were made
with, on any x86-64 CPU with AVX2.

Every test process talks ROS on a domain of its own, so two test runs on one machine, or the
workers of one run (`pytest -n`, pytest-xdist), do not meet (below). Whatever a test starts without
naming a domain (sessions, child processes) inherits it as ``ROS_DOMAIN_ID``."""

import atexit
import os
import shutil
import tempfile

import rlks_ros  # noqa: F401

MAX_WORKERS = 4
"""Workers with domains of their own (`make test` asks for at most this many)."""

# The run's domain: RLKS_TEST_DOMAIN_ID if set, else one from this process's id. pytest-xdist's
# controller loads this file first, so its workers (PYTEST_XDIST_WORKER gw0, gw1, ...) inherit the
# run's domain and each takes one of its own from it: 1..96, distinct for up to MAX_WORKERS workers.
os.environ.setdefault("RLKS_TEST_DOMAIN_ID", str(40 + os.getpid() % 50))
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw"):
    _run = int(os.environ["RLKS_TEST_DOMAIN_ID"])
    os.environ["RLKS_TEST_DOMAIN_ID"] = str(1 + (_run * MAX_WORKERS + int(_worker[2:]) % MAX_WORKERS) % 96)
os.environ["ROS_DOMAIN_ID"] = os.environ["RLKS_TEST_DOMAIN_ID"]

# Knowledge built by simulation (`rlks_ros.app.knowledge.load_or_build`) is kept for the run in a
# folder of its own, shared by the workers (who inherit it from the controller) and the processes
# the tests start, and removed at the end: not the user's cache, and each run builds afresh.
if not _worker:
    os.environ["RLKS_CACHE_DIR"] = tempfile.mkdtemp(prefix="rlks-test-cache-")
    atexit.register(shutil.rmtree, os.environ["RLKS_CACHE_DIR"], True)
