"""The sweep engine: the same jobs give the same records on the local pool and on a local
2-worker Ray; results stream into a record store, and an interrupted sweep resumes without
redoing finished runs."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rlks_ros.experiments.common import load_results
from rlks_ros.experiments.engine import TIMING_FIELDS, Engine, RecordStore, execute, job_key

CALLS: list[int] = []


def square(x: int, run: int = 0) -> dict:
    CALLS.append(x)
    return {"x": x, "y": x * x, "run": run, "wall_time": 0.1 * x}


def _strip(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in records]


def test_job_keys_name_the_run_and_change_with_the_settings():
    a = job_key(square, {"method": "naive", "target": 0.3, "run": 1, "config": {"g": 0.9}})
    b = job_key(square, {"method": "naive", "target": 0.3, "run": 1, "config": {"g": 0.95}})
    assert a.split("|")[1:6] == ["None", "naive", "None", "0.3", "1"] and a != b
    assert a == job_key(square, {"run": 1, "config": {"g": 0.9}, "target": 0.3, "method": "naive"})


def test_a_job_two_sweeps_share_runs_once_and_a_job_given_twice_runs_once(tmp_path):
    shared = tmp_path / "shared.jsonl"
    first = [{"x": x, "run": x} for x in range(3)]
    CALLS.clear()
    execute(square, first, Engine(store=RecordStore(tmp_path / "a.jsonl", resume=False),
                                  shared=RecordStore(shared, resume=True)))
    assert CALLS == [0, 1, 2]
    # the second sweep asks for two of them again (one twice) and one that differs in a field
    second = [{"x": 2, "run": 2}, {"x": 3, "run": 3}, {"x": 1, "run": 1}, {"x": 3, "run": 3},
              {"x": 1, "run": 5}]
    CALLS.clear()
    seen = []
    own = RecordStore(tmp_path / "b.jsonl", resume=False)
    out = execute(square, second, Engine(store=own, shared=RecordStore(shared, resume=True)), seen.append)
    assert CALLS == [3, 1] and seen == list(range(1, 6))
    assert [(r["x"], r["run"]) for r in out] == [(2, 2), (3, 3), (1, 1), (3, 3), (1, 5)]
    assert out[1] == out[3] and out[1] is not out[3]
    # the sweep's own store holds every record it returned (a resume of it needs no shared store)
    assert len(RecordStore(tmp_path / "b.jsonl", resume=True).done) == 4


def test_an_interrupted_sweep_resumes_without_redoing_finished_runs(tmp_path):
    jobs = [{"x": x, "run": x} for x in range(6)]
    store = RecordStore(tmp_path / "records.jsonl", resume=False)
    for job in jobs[:4]:
        store.add(job_key(square, job), square(**job))
    with (tmp_path / "records.jsonl").open("a") as f:
        f.write('{"key": "cut sh')  # the line the interruption cut
    CALLS.clear()
    seen = []
    resumed = Engine(store=RecordStore(tmp_path / "records.jsonl", resume=True))
    out = execute(square, jobs, resumed, seen.append)
    assert CALLS == [4, 5] and [r["y"] for r in out] == [0, 1, 4, 9, 16, 25] and seen == list(range(1, 7))
    # without --resume the store starts empty: everything runs again
    CALLS.clear()
    execute(square, jobs, Engine(store=RecordStore(tmp_path / "records.jsonl", resume=False)))
    assert CALLS == list(range(6))
    with pytest.raises(ValueError, match="backend = 'spark'"):
        Engine(backend="spark")


def test_local_and_ray_give_the_same_records(tmp_path):
    pytest.importorskip("ray")
    common = ["experiment", "gridworld", "--quick", "--runs", "1", "--targets", "size", "--methods",
              "naive,rlks,ks-init", "--alphas", "0.8"]
    outs = {}
    for backend, jobs in (("local", "1"), ("ray", "2")):  # the local pool is tested with the sweeps below
        out = tmp_path / backend
        cmd = [sys.executable, "-m", "rlks_ros.app.cli", *common, "--jobs", jobs, "--backend", backend,
               "--out", str(out)]
        subprocess.run(cmd, check=True, capture_output=True, timeout=300)
        outs[backend] = load_results(out)
        assert not (out / "records.jsonl").exists()  # finished: nothing left to resume
    assert len(outs["local"]) == 1 + 2 * 3  # naive once, rlks and ks-init with each of 3 sources
    assert _strip(outs["local"]) == _strip(outs["ray"])
    as_text = {k: json.dumps(_strip(v), sort_keys=True) for k, v in outs.items()}
    assert as_text["local"] == as_text["ray"]


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def test_sigterm_stops_a_sweep_and_its_workers_at_once(tmp_path):
    """SIGTERM to a running sweep: it exits 0 within seconds, its worker processes are gone, the
    queued runs are not run, and the finished ones are in the record store for --resume."""
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "rlks_ros.app.cli", "experiment", "prosthesis", "--runs", "3", "--jobs", "2",
           "--methods", "naive,pretrained", "--no-trajectories", "--out", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    store = out / "records.jsonl"
    t0 = time.monotonic()
    while not (store.exists() and store.read_text().count("\n") >= 1) and time.monotonic() - t0 < 120:
        time.sleep(0.2)
    assert store.exists(), "no run finished in 120 s"
    workers = _children(p.pid)
    assert workers
    p.send_signal(signal.SIGTERM)
    t1 = time.monotonic()
    _, err = p.communicate(timeout=30)
    assert p.returncode == 0 and "Traceback" not in err, err
    assert time.monotonic() - t1 < 10
    time.sleep(1.0)
    assert not [w for w in workers if Path(f"/proc/{w}").exists() and "spawn_main" in
                Path(f"/proc/{w}/cmdline").read_bytes().decode(errors="replace")]
    assert store.read_text().count("\n") < 30  # 3 runs x 5 targets x 2 methods were queued
