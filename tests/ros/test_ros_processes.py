"""The nodes as separate processes over loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, the
test-only domain id): gait sim + tuner in a namespace without a knowledge server, and a session
killed with SIGKILL whose bag is still readable (and re-tunes to the same commands)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rclpy.node import Node
from rlks_msgs.msg import ImpedanceCommand, TunerStatus
from test_ros_helpers import domain_id, synthetic_knowledge

import rlks_ros
from rlks_ros import bag
from rlks_ros.app.replay import read_metadata, retune
from rlks_ros.modes import PRODUCT_MODE
from rlks_ros.rosutil import STREAM_QOS

BIN = Path(sys.executable).parent
PARAMS = Path(rlks_ros.__file__).parent / "params"


def _command(script: str, module: str) -> list[str]:
    exe = BIN / script
    return [str(exe)] if exe.exists() else [sys.executable, "-m", module]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    return env


@pytest.fixture
def processes(tmp_path):
    started: list[tuple[subprocess.Popen, Path]] = []

    def start(cmd: list[str], name: str) -> subprocess.Popen:
        log = tmp_path / f"{name}.log"
        with open(log, "w") as f:
            p = subprocess.Popen(cmd, env=_env(), stdout=f, stderr=subprocess.STDOUT, cwd=tmp_path)
        started.append((p, log))
        return p

    yield start
    for p, _log in started:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p, log in started:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            print(f"{log.name} did not stop on SIGINT:\n{log.read_text()[-2000:]}")


def test_gait_sim_and_tuner_as_separate_processes_in_a_namespace(processes, ros_context, executor, spin,
                                                                   tmp_path):
    ns = "/subject1"
    tuner = processes(_command("rlks-tuner", "rlks_ros.nodes.tuner")
                      + ["--ros-args", "--params-file", str(PARAMS / "tuner.yaml"), "-p", "mode:=rlks",
                         "-p", "person:=false", "-r", f"__ns:={ns}"],  # no knowledge server here
                      "tuner")
    gait = processes(_command("rlks-gait-sim", "sim_nodes.gait_node")
                     + ["--ros-args", "--params-file", str(PARAMS / "gait_sim.yaml"),
                        "-p", "real_time_factor:=20.0", "-r", f"__ns:={ns}"], "gait")
    listener = Node("process_listener", context=ros_context)
    statuses: list[TunerStatus] = []
    commands: list[ImpedanceCommand] = []
    root: list[TunerStatus] = []
    listener.create_subscription(TunerStatus, f"{ns}/tuner_status", statuses.append, STREAM_QOS)
    listener.create_subscription(ImpedanceCommand, f"{ns}/impedance_command", commands.append, STREAM_QOS)
    listener.create_subscription(TunerStatus, "/tuner_status", root.append, STREAM_QOS)
    executor.add_node(listener)
    def answered() -> bool:  # five statuses, and the commands of the last handled cycles seen: the
        # command topic can match a little after the status topic on a loaded machine
        return len(statuses) >= 5 and {s.cycle for s in statuses[-3:-1]} <= {c.cycle for c in commands}

    ok = spin(lambda: answered() or tuner.poll() is not None or gait.poll() is not None, timeout=40.0)
    logs = {p.name: p.read_text()[-3000:] for p in tmp_path.glob("*.log")}
    assert ok and len(statuses) >= 5, logs
    assert not root  # nothing outside the namespace
    cycles = [s.cycle for s in statuses]
    assert cycles == sorted(cycles) and len(set(cycles)) == len(cycles)
    later = [s for s in statuses if s.iteration > 0]
    assert later and all(not s.knowledge_available and "no knowledge server" in s.message for s in later)
    assert set(cycles[-3:-1]) <= {c.cycle for c in commands}  # each handled cycle got its command
    # both shut down cleanly on Ctrl-C
    for p in (gait, tuner):
        p.send_signal(signal.SIGINT)
    for p in (gait, tuner):
        assert p.wait(timeout=10) == 0, logs


def test_a_killed_session_leaves_a_readable_bag(processes, tmp_path):
    kn = synthetic_knowledge(5).save(tmp_path / "k.npz")
    path = tmp_path / "killed.mcap"
    p = processes([sys.executable, "-m", "rlks_ros.app.cli", "session", "--mode", "rlks", "--cycles",
                   "100000", "--knowledge", str(kn), "--bag", str(path), "--quiet", "--no-stop-on-success"],
                  "session")
    deadline = time.monotonic() + 40
    seen = 0
    while time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.3)
        if path.exists():
            try:
                seen = sum(t["message_count"] for t in bag.info(path)["topics"])
            except Exception:  # noqa: BLE001 - the file is being written
                continue
            if seen >= 120:
                break
    assert p.poll() is None and seen >= 120, (tmp_path / "session.log").read_text()[-3000:]
    os.kill(p.pid, signal.SIGKILL)
    p.wait(timeout=5)
    summary = bag.info(path)
    assert not summary["complete"] and summary["message_count"] >= seen
    topics = {t["topic"] for t in summary["topics"]}
    assert topics == {"/gait_features", "/impedance_command", "/applied_impedance", "/tuner_status"}
    msgs = list(bag.read_messages(path))
    assert len(msgs) == summary["message_count"]
    assert "rlks_session" in read_metadata(path) and "knowledge.npz" in bag.read_attachments(path)
    report = retune(path)
    assert report.identical and report.cycles >= 25, report.format()


MOMENTS = [0.05 * 1.306**k for k in range(20)]
"""20 moments from 0.05 s to about 8 s after the start, denser early (the imports): over every
process's start-up and into its work, on a loaded machine."""


@pytest.mark.parametrize("rounds", [
    pytest.param(range(0, 20, 4), id="5-moments"),
    pytest.param(range(20), id="20-moments", marks=pytest.mark.full)])
def test_sigterm_during_start_up_never_aborts(tmp_path, rounds):
    """SIGTERM to fresh processes of each node and of a session (the product's mode: torch fits
    the knowledge at start-up) at moments over their start-up, four at a time while another
    process keeps a core busy: every exit is clean (0, or killed by the signal before the handler
    exists and before the process printed anything), never an abort, a traceback or
    "terminate called". The suite runs every fourth moment, each kind at a different one
    (``pytest -m full``: all 20 for every kind)."""
    kinds = {
        "tuner": _command("rlks-tuner", "rlks_ros.nodes.tuner"),
        "gait_sim": _command("rlks-gait-sim", "sim_nodes.gait_node"),
        "knowledge_server": _command("rlks-knowledge-server", "rlks_ros.nodes.knowledge_server"),
        "session": _command("rlks", "rlks_ros.app.cli") + [
            "session", "--cycles", "100000", "--no-stop-on-success", "--quiet"],
    }
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    failures = []
    try:
        for i in rounds:
            at = [MOMENTS[(i + k) % len(MOMENTS)] for k in range(len(kinds))]  # each kind its own
            started = []
            for name, cmd in kinds.items():
                log = tmp_path / f"{name}_{i}.log"
                extra = ["--bag", str(tmp_path / f"term{i}.mcap")] if name == "session" else []
                with open(log, "w") as f:
                    started.append((name, log, subprocess.Popen(
                        cmd + extra, env=_env(), stdout=f, stderr=subprocess.STDOUT, cwd=tmp_path)))
            t0 = time.monotonic()
            for k in sorted(range(len(started)), key=lambda k: at[k]):
                time.sleep(max(0.0, t0 + at[k] - time.monotonic()))
                started[k][2].send_signal(signal.SIGTERM)
            for (name, log, p), delay in zip(started, at, strict=True):
                try:
                    code = p.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    p.kill()
                    code = "no exit within 60 s"
                text = log.read_text()
                early = code == -signal.SIGTERM and not text.strip()
                bad = [w for w in ("Traceback", "terminate called", "RCLError", "core dumped") if w in text]
                if not (code == 0 or early) or bad:
                    failures.append(f"{name} at {delay:.2f} s: exit {code} {bad}\n{text[-1500:]}")
    finally:
        busy.kill()
        busy.wait()
    assert not failures, "\n\n".join(failures)


def test_launch_runs_two_subjects_as_processes(processes, tmp_path):
    """`rlks launch` with two namespaces: eight processes, two readable bags, each tuner reaching
    success (the product's mode, from a coupled-model file given in a params file, the paper's
    loop); each bag holds every command and status from cycle 0 (the tuner's first command waits
    until the recorder is matched to its publishers)."""
    from rlks_ros.app.knowledge import load_or_build

    bags = tmp_path / "bags"
    model = load_or_build("", 0.10, 50, 0, coupled=True).save(tmp_path / "coupled.npz")
    params = tmp_path / "tuners.yaml"
    params.write_text(f"/**/tuner:\n  ros__parameters:\n    mode: {PRODUCT_MODE}\n    person: false\n"
                      f"    knowledge_file: {model}\n")
    p = processes([sys.executable, "-m", "rlks_ros.app.cli", "launch", "--namespace", "/s1", "--namespace",
                   "/s2", "--cycles", "60", "--bag-dir", str(bags), "--params-file", str(params)], "launch")
    code = p.wait(timeout=180)
    log = (tmp_path / "launch.log").read_text()
    assert code == 0, log[-3000:]
    assert "s1: the gait sim has ended" in log and "s2: the gait sim has ended" in log
    for s in ("s1", "s2"):
        summary = bag.info(bags / f"{s}.mcap")
        assert summary["complete"], s
        counts = {t["topic"]: t["message_count"] for t in summary["topics"]}
        assert counts[f"/{s}/gait_features"] == 60, counts
        statuses = [m.message for m in bag.read_messages(bags / f"{s}.mcap", f"/{s}/tuner_status")]
        commands = [m.message for m in bag.read_messages(bags / f"{s}.mcap", f"/{s}/impedance_command")]
        # complete from cycle 0: one command and one status per cycle
        assert [c.cycle for c in commands] == list(range(60)), [c.cycle for c in commands][:5]
        assert [st.cycle for st in statuses] == list(range(60)), [st.cycle for st in statuses][:5]
        assert any(st.success for st in statuses), f"{s}: no success in 60 cycles"


def test_a_launch_stopped_by_sigterm_exits_0_with_its_bag_closed(processes, tmp_path):
    bags = tmp_path / "bags"
    p = processes([sys.executable, "-m", "rlks_ros.app.cli", "launch", "--namespace", "/s3",
                   "--bag-dir", str(bags)], "launch_term")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (bags / "s3.mcap").exists():
        time.sleep(0.2)
    time.sleep(3.0)
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=30) == 0, (tmp_path / "launch_term.log").read_text()[-3000:]
    assert bag.info(bags / "s3.mcap")["complete"]
    assert "Traceback" not in (tmp_path / "launch_term.log").read_text()


def test_launch_runs_the_stream_path(processes, tmp_path):
    """`rlks launch --stream`: the gait sim streams the knee's joint state and load, a gait-cycle
    node per subject makes the features, and the bag holds the stream, the features and the
    commands; the cycles the node's phase rules spend getting in step are walked without a command."""
    bags = tmp_path / "bags"
    p = processes([sys.executable, "-m", "rlks_ros.app.cli", "launch", "--stream", "--cycles", "8",
                   "--bag-dir", str(bags)], "launch_stream")
    code = p.wait(timeout=180)
    log = (tmp_path / "launch_stream.log").read_text()
    assert code == 0, log[-3000:]
    assert "[subject1/gait_cycles]" in log and "Traceback" not in log
    summary = bag.info(bags / "subject1.mcap")
    assert summary["complete"]
    counts = {t["topic"]: t["message_count"] for t in summary["topics"]}
    n = counts["/subject1/gait_features"]
    assert 5 <= n <= 7, counts  # 8 cycles walked, the first one or two while the phase rules get in step
    assert counts["/subject1/impedance_command"] == n and counts["/subject1/tuner_status"] == n
    assert counts["/subject1/knee_state"] >= 400 * 8 and counts["/subject1/knee_load"] >= 400 * 8
    features = [m.message for m in bag.read_messages(bags / "subject1.mcap", "/subject1/gait_features")]
    assert [f.cycle for f in features] == list(range(n)) and not any(f.invalid for f in features)
    # the source the tuner planned with, in every status: the coupled F_s the launch built (0.1)
    statuses = [m.message for m in bag.read_messages(bags / "subject1.mcap", "/subject1/tuner_status")]
    assert {s.source for s in statuses} == {"0.1"}


def test_a_launch_builds_only_the_knowledge_its_tuners_ask_the_server_for(tmp_path):
    """`rlks launch` without --knowledge: the per-phase Q' for a tuner in mode rlks (or pbrs), the
    coupled F_s for one in a coupled mode that has no knowledge_file of its own (the default, mode
    model), both when namespaces differ, neither for tuners that bring their own F_s."""
    from rlks_ros.app.launch import LaunchConfig, tuner_knowledge_needs

    def needs(text: str | None) -> tuple[bool, bool]:
        files = ()
        if text is not None:
            (tmp_path / "p.yaml").write_text(text)
            files = (str(tmp_path / "p.yaml"),)
        return tuner_knowledge_needs(LaunchConfig(params_files=files, bag_dir=str(tmp_path)))

    assert needs(None) == (False, True)
    assert needs("/**/tuner:\n  ros__parameters:\n    mode: rlks\n") == (True, False)
    assert needs("/**:\n  ros__parameters:\n    mode: naive\n") == (False, False)
    model = tmp_path / "own.npz"
    assert needs(f"/**/tuner:\n  ros__parameters:\n    mode: ks-init\n    knowledge_file: {model}\n") == (
        False, False)
    assert needs("/s1/tuner:\n  ros__parameters:\n    mode: pbrs\n") == (True, True)
