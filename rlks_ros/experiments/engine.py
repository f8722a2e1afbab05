"""Where the runs of a sweep execute: a local process pool, or Ray tasks (a local Ray started on
demand, or an existing cluster), with a record store that lets an interrupted sweep resume.

Every run is a job, ``fn(**job)`` -> one record; the same job gives the same record on either
backend (the records' wall-clock fields aside), since a run draws everything from its seed.
Records stream back as runs finish. With a store (``--resume``) each finished record is
appended to ``<out>/records.jsonl`` under a key that names the run (function, experiment,
method, alpha_0, target, run) and hashes the whole job (its config included), so a resumed
sweep redoes only what had not finished, and never reuses a run of other settings. A shared store
(``--shared-records``; `rlks experiment all` gives its studies one) does the same across sweeps:
a job that another study already ran, alike in every field, is run once.

Ray is an optional dependency (``pip install -e .[ray]``); it is imported only when asked for.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from rlks_ros.numerics import PORTABLE

__all__ = ["Engine", "BACKENDS", "default_workers", "job_key", "RecordStore", "execute", "TIMING_FIELDS",
           "RECORDS_FILE"]

BACKENDS = ("local", "ray")
RECORDS_FILE = "records.jsonl"
"""The record store's file in a sweep's output folder."""
TIMING_FIELDS = ("wall_time", "step_time_us", "learn_time_s", "plant_cycles")
"""Record fields that measure the machine or the process, not the run: the only ones that differ
between backends or repeats (``plant_cycles``, the gait cycles the run's process simulated for it,
is smaller where a worker had the source's cycles from an earlier run)."""


def default_workers() -> int:
    """The worker processes a sweep runs by default: one per core, at most 8."""
    return max(1, min(os.cpu_count() or 1, 8))


def _init_worker() -> None:
    import torch  # noqa: PLC0415 - in the worker process, before any run

    torch.set_num_threads(1)  # also under RLKS_NUMERICS=native (`rlks_ros.numerics` sets it otherwise)


def _call(fn: Callable[..., dict[str, Any]], job: dict[str, Any]) -> dict[str, Any]:
    _init_worker()
    return fn(**job)


def job_key(fn: Callable[..., Any], job: dict[str, Any]) -> str:
    """``fn|experiment|method|alpha0|target|run|<hash of the whole job>``."""
    head = [getattr(fn, "__module__", "?") + "." + getattr(fn, "__qualname__", "?")]
    head += [str(job.get(k)) for k in ("experiment", "method", "alpha0", "target", "run")]
    digest = hashlib.sha256(json.dumps(job, sort_keys=True, default=str).encode()).hexdigest()[:16]
    return "|".join(head + [digest])


class RecordStore:
    """Finished records of a sweep, one JSON line each: ``{"key": ..., "record": ...}``."""

    def __init__(self, path: str | Path, resume: bool) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.done: dict[str, dict[str, Any]] = {}
        if resume and self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut short by the interruption
                self.done[entry["key"]] = entry["record"]
        elif self.path.exists():
            self.path.unlink()

    def add(self, key: str, record: dict[str, Any]) -> None:
        self.done[key] = record
        with self.path.open("a") as f:
            f.write(json.dumps({"key": key, "record": record}, separators=(",", ":")) + "\n")
            f.flush()
            os.fsync(f.fileno())


@dataclass
class Engine:
    """How to run jobs: ``workers`` processes locally, or Ray (``address`` None: a local Ray with
    ``workers`` CPUs started on demand; else an existing cluster, e.g. ``ray://head:10001`` or
    ``auto``); ``store``: a `RecordStore` for resuming; ``shared``: one shared with other sweeps
    (looked up after ``store``, and every finished run added to both)."""

    workers: int = 1
    backend: str = "local"
    address: str | None = None
    store: RecordStore | None = None
    shared: RecordStore | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend = {self.backend!r} is not allowed: one of {BACKENDS}")
        if self.workers < 1:
            raise ValueError(f"workers = {self.workers!r} must be >= 1")


def _local(fn: Callable[..., dict[str, Any]], todo: Sequence[tuple[int, dict[str, Any]]],
           workers: int) -> Iterator[tuple[int, dict[str, Any]]]:
    if workers <= 1:
        _init_worker()
        for i, job in todo:
            yield i, fn(**job)
        return
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_init_worker)
    try:
        futures = {pool.submit(fn, **job): i for i, job in todo}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
    except BaseException:
        # Interrupted (Ctrl-C, SIGTERM) or a run failed: the queued runs are dropped and the running
        # ones stopped, instead of the pool finishing every submitted run before it returns. The
        # finished records are in the store, for --resume.
        workers_now = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in workers_now:
            proc.terminate()
        raise
    pool.shutdown()


def _ray(fn: Callable[..., dict[str, Any]], todo: Sequence[tuple[int, dict[str, Any]]],
         engine: Engine) -> Iterator[tuple[int, dict[str, Any]]]:
    try:
        import ray  # noqa: PLC0415 - the optional extra
    except ImportError as exc:
        raise ValueError("backend 'ray' needs Ray: pip install -e '.[ray]'") from exc
    if not ray.is_initialized():
        if engine.address:
            # every worker of the cluster, on any node, starts with the driver's kernel choice
            # (`rlks_ros.numerics`); a local Ray's workers inherit it from this process
            env = {k: v for k, v in os.environ.items() if k in PORTABLE or k == "RLKS_NUMERICS"}
            kwargs: dict[str, Any] = {"address": engine.address, "runtime_env": {"env_vars": env}}
        else:
            # Ray starts its workers at nice 15, where anything else running (another sweep, the
            # tests' other worker) leaves them a few per cent of a core; the local backend's
            # workers run at the caller's priority, and so do these
            kwargs = {"num_cpus": engine.workers, "include_dashboard": False,
                      "_system_config": {"worker_niceness": 0}}
        ray.init(**kwargs, log_to_driver=False, configure_logging=False)
    task = ray.remote(num_cpus=1)(_call)
    pending = {task.remote(fn, job): i for i, job in todo}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            yield pending.pop(ref), ray.get(ref)


def execute(fn: Callable[..., dict[str, Any]], jobs: Sequence[dict[str, Any]], engine: Engine,
            on_record: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """Every job's record, in job order; ``on_record(done_so_far)`` after each (resumed ones
    first)."""
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    keys = [job_key(fn, job) for job in jobs]
    todo = []
    done = 0
    stores = [s for s in (engine.store, engine.shared) if s is not None]
    first: dict[str, int] = {}  # a job given twice in one sweep runs once
    twins: list[tuple[int, int]] = []
    for i, key in enumerate(keys):
        found = next((s.done[key] for s in stores if key in s.done), None)
        if found is not None:
            results[i] = found
            if engine.store is not None and key not in engine.store.done:
                engine.store.add(key, found)
            done += 1
            if on_record is not None:
                on_record(done)
        elif key in first:
            twins.append((i, first[key]))
        else:
            first[key] = i
            todo.append((i, jobs[i]))
    stream = _ray(fn, todo, engine) if engine.backend == "ray" else _local(fn, todo, engine.workers)
    for i, record in stream:
        results[i] = record
        for s in stores:
            s.add(keys[i], record)
        done += 1
        if on_record is not None:
            on_record(done)
    for i, j in twins:
        results[i] = copy.deepcopy(results[j])
        done += 1
        if on_record is not None:
            on_record(done)
    return [r for r in results if r is not None]
