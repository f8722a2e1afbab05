"""The Open Source Leg adapter (`rlks_ros.nodes.osl`) on opensourceleg's offline Dephy actuator and
load cell: each phase's commanded K, B and theta_e reach the actuator's calls, a non-finite or
out-of-range command never does, and its stream is what the gait-cycle node takes."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, KneePhase
from sensor_msgs.msg import JointState
from test_ros_helpers import domain_id

import rlks_ros
from rlks_ros.contract import FeatureSpec, Phase, prescribed_impedance
from rlks_ros.nodes.gait_cycles import GaitCycleConfig, GaitCycles
from rlks_ros.nodes.osl import OslConfig, OslKnee, _library
from rlks_ros.rosutil import (
    APPLIED,
    COMMAND,
    FEATURES,
    KNEE_LOAD,
    KNEE_PHASE,
    KNEE_STATE,
    KNEE_STREAM_QOS,
    LATCHED_SUB_QOS,
    STREAM_QOS,
    fill_impedance,
    start_lifecycle,
)
from sim_nodes.stream_driver import knee_cycle

ROOT = Path(__file__).resolve().parents[2]
WEIGHT_N = 700.0
RATE = 500
PERIOD_NS = 1_000_000_000 // RATE


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory):
    """The library's log file of this process (opensourceleg keeps one logger per process)."""
    return tmp_path_factory.mktemp("osl_log")


class Rig:
    """An offline knee whose sensors play a toy gait, spies on its actuator calls, and a peer node
    that sends commands and takes the stream (and a gait-cycle node on it)."""

    def __init__(self, context, executor, spin, log_dir, gait_cycles=False):
        self.node = OslKnee(OslConfig(offline=True, weight_n=WEIGHT_N, rate_hz=RATE, log_dir=str(log_dir)),
                            context=context)
        self.spin = spin
        assert self.node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        act, cell = self.node.actuator, self.node.loadcell
        self.theta = self.omega = self.load = 0.0
        # the offline actuator and load cell are classes of their own instance: their readings play the gait
        type(act).motor_position = property(lambda a: self.theta * a.gear_ratio)
        type(act).motor_velocity = property(lambda a: self.omega * a.gear_ratio)
        type(cell).fz = property(lambda c: -self.load * WEIGHT_N)  # the OSL's load cell: Fz < 0 loaded
        self.calls: list[tuple] = []
        for name in ("set_control_mode", "set_output_impedance", "set_output_position", "stop"):
            self._spy(act, name)
        self.peer = Node("peer", context=context)
        self.cmd = self.peer.create_publisher(ImpedanceCommand, COMMAND, STREAM_QOS)
        self.got: dict[str, list] = {KNEE_STATE: [], KNEE_LOAD: [], KNEE_PHASE: [], APPLIED: [], FEATURES: []}
        for t, topic in ((JointState, KNEE_STATE), (WrenchStamped, KNEE_LOAD), (KneePhase, KNEE_PHASE)):
            self.peer.create_subscription(t, topic, self.got[topic].append, KNEE_STREAM_QOS)
        self.peer.create_subscription(ImpedanceCommand, APPLIED, self.got[APPLIED].append, LATCHED_SUB_QOS)
        self.peer.create_subscription(GaitFeatures, FEATURES, self.got[FEATURES].append, LATCHED_SUB_QOS)
        self.cycles = start_lifecycle(GaitCycles(GaitCycleConfig(weight_n=WEIGHT_N, rate_hz=float(RATE),
                                                                 phase=True), context=context)) \
            if gait_cycles else None
        for n in (self.node, self.peer, self.cycles):
            if n is not None:
                executor.add_node(n)
        assert spin(lambda: self.peer.count_subscribers(COMMAND) and self.peer.count_publishers(KNEE_PHASE))
        self.k = 0

    def _spy(self, act, name):
        real = getattr(act, name)

        def spy(*args, **kwargs):
            self.calls.append((name, self.node.rules.phase, args, kwargs))
            return real(*args, **kwargs)

        setattr(act, name, spy)

    def walk(self, cycles=1):
        """Stream whole toy cycles at the loop rate (synthetic stamps), each from its heel strike."""
        for _ in range(cycles):
            for theta, omega, load in zip(*knee_cycle(FeatureSpec().targets, RATE), strict=True):
                self.theta, self.omega, self.load = theta, omega, load
                assert self.node.step(stamp_ns=10**12 + self.k * PERIOD_NS)
                self.k += 1
            assert self.spin(lambda: len(self.got[KNEE_PHASE]) == self.k
                             and (self.cycles is None or self.cycles.received[2] == self.k))

    def send(self, impedance, accepted=None, rejected=None):
        before = (self.node.accepted, self.node.rejected)
        self.cmd.publish(fill_impedance(ImpedanceCommand(cycle=0), impedance))
        assert self.spin(lambda: (self.node.accepted, self.node.rejected) != before)
        return self.node.accepted - before[0] == 1

    def entries(self):
        """Each phase entry's (phase, K, B, theta_e) as the actuator got them, in order."""
        out, calls = [], [c for c in self.calls if c[0] != "stop"]
        for mode, imp, pos in zip(calls[::3], calls[1::3], calls[2::3], strict=True):
            assert (mode[0], imp[0], pos[0]) == ("set_control_mode", "set_output_impedance",
                                                 "set_output_position")
            assert mode[2] == (self.node.osl.CONTROL_MODES.IMPEDANCE,) and mode[1] == imp[1] == pos[1]
            out.append((imp[1], imp[3]["k"], imp[3]["b"], pos[3]["value"]))
        return out


@pytest.fixture
def rig(request, ros_context, executor, spin, log_dir):
    """The rig, active; ``@pytest.mark.parametrize("rig", [True], indirect=True)``: with the gait-cycle
    node."""
    r = Rig(ros_context, executor, spin, log_dir, gait_cycles=getattr(request, "param", False))
    assert r.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    return r


def _per_cycle(entries):
    """The entries cut at heel strikes (STF): {cycle: {phase: (K, B, theta_e)}}, cycle 0 the start."""
    out, cycle = {0: {}}, 0
    for phase, k, b, th in entries:
        if phase == Phase.STF:
            cycle += 1
            out[cycle] = {}
        out[cycle][phase] = (k, b, th)
    return out


def test_each_phase_gets_its_commanded_impedance_from_the_next_cycle_on(rig):
    p = prescribed_impedance()
    rig.walk(2)
    assert rig.got[APPLIED] and list(rig.got[APPLIED][-1].stiffness) == list(p[:, 0])
    c1 = p * np.array([1.05, 0.95, 1.08])  # inside the rate limit (10 % of |prescribed|)
    assert rig.send(c1)
    rig.walk(2)
    cycles = _per_cycle(rig.entries())
    assert list(cycles[0]) == [Phase.SWE]  # the start: the impedance mode with SWE's impedance
    for c in (1, 2, 3, 4):
        assert list(cycles[c]) == [Phase.STF, Phase.STE, Phase.SWF, Phase.SWE], c
    for c, want in ((0, p), (1, p), (2, p), (3, c1), (4, c1)):  # c1 from the heel strike after it came
        for phase, got in cycles[c].items():
            assert got == pytest.approx(tuple(want[phase]), abs=0.0), (c, phase)
    # the phase the knee ran, published per sample with the stream's stamps
    phases = [m.phase for m in rig.got[KNEE_PHASE]]
    assert set(phases) == {0, 1, 2, 3} and phases[0] == Phase.SWE
    state, load = rig.got[KNEE_STATE][-1], rig.got[KNEE_LOAD][-1]
    assert state.name == ["knee"] and state.position[0] == pytest.approx(rig.theta)
    assert load.header.stamp == state.header.stamp == rig.got[KNEE_PHASE][-1].header.stamp
    assert max(m.wrench.force.z for m in rig.got[KNEE_LOAD]) == pytest.approx(WEIGHT_N)  # N, positive loaded


def test_a_non_finite_or_out_of_range_command_never_reaches_the_actuator(rig):
    p = prescribed_impedance()
    env = rig.node.envelope
    rig.walk(1)
    for bad in (np.nan, np.inf, -np.inf):
        cmd = p.copy()
        cmd[Phase.STE, 1] = bad
        assert not rig.send(cmd)
    assert rig.node.rejected == 3
    far = p * np.array([10.0, -3.0, 1.0])  # K 10x, B negative
    far[:, 2] = -5.0  # theta_e far out
    assert rig.send(far)  # taken as the envelope's command: bounded and rate-limited
    rig.walk(2)
    sent = np.array([e[1:] for e in rig.entries()])
    assert np.all(np.isfinite(sent))
    phases = [e[0] for e in rig.entries()]
    assert np.all(sent >= env.lower[phases]) and np.all(sent <= env.upper[phases])
    assert np.all(np.abs(sent - p[phases]) <= env.max_delta[phases] * (1 + 1e-12))  # one step from p
    cycles = _per_cycle(rig.entries())
    stepped = env.apply(p, far).command
    for phase, got in cycles[2].items():  # the cycle after the command
        assert got == pytest.approx(tuple(stepped[phase]), abs=0.0)
        assert not np.any(np.isclose(got, far[phase]))


@pytest.mark.parametrize("rig", [True], indirect=True, ids=["gait-cycle-node"])
def test_its_stream_gives_the_gait_cycle_node_checked_cycles(rig):
    """knee_state, knee_load and knee_phase as the gait-cycle node takes them (phase true, the weight
    in N): every cycle valid, none failed, its features the toy knee's (its curve is not shaped
    around the rules' hold times: durations within 20 ms, the same every run)."""
    rig.walk(6)
    assert rig.spin(lambda: len(rig.got[FEATURES]) >= 3)
    spec = FeatureSpec()
    for m in rig.got[FEATURES]:
        assert not m.invalid and not m.fell, (m.invalid_reason, m.failure_reason)
        got = np.stack([m.peak_angle, m.duration], axis=1)
        assert np.all(np.abs(got - spec.targets) <= [math.radians(0.5), 0.03]), got - spec.targets
    assert rig.cycles.pairing.dropped == 0 and rig.cycles.segmenter.dropped == 0


def test_the_loop_runs_in_real_time_and_deactivation_stops_the_actuator(rig, log_dir):
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    n = rig.node.run(seconds=0.3)
    assert {s: signal.getsignal(s) for s in before} == before  # the library loop's handlers removed
    assert 0.5 * 0.3 * RATE <= n <= 0.3 * RATE + 2
    assert rig.spin(lambda: len(rig.got[KNEE_STATE]) == n)
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in rig.got[KNEE_STATE]]
    assert np.all(np.diff(stamps) > 0) and (stamps[-1] - stamps[0]) * 1e-9 == pytest.approx(0.3, abs=0.1)
    rig.node.trigger_deactivate()
    assert rig.calls[-1][0] == "stop" and not rig.node.step()
    assert rig.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert rig.node.step() and len(rig.got[APPLIED]) == 1  # the start impedance is announced once
    assert list(log_dir.glob("*.log")) and not list(ROOT.glob("logger_*.log"))


def test_bad_parameters_are_refused_naming_the_parameter(ros_context):
    for cfg, match in ((dict(offline=True), "weight_n"), (dict(weight_n=WEIGHT_N), "loadcell_matrix"),
                       (dict(offline=True, weight_n=WEIGHT_N, load_sign=0.5), "load_sign"),
                       (dict(offline=True, weight_n=WEIGHT_N, prescribed_impedance=(1.0,) * 11),
                        "prescribed_impedance has 11 values")):
        with pytest.raises(ValueError, match=match):
            OslKnee(OslConfig(**cfg), context=ros_context)


def test_without_the_library_the_error_names_the_extra(monkeypatch):
    for name in ["opensourceleg", *sys.modules]:
        if name.split(".")[0] == "opensourceleg":
            monkeypatch.setitem(sys.modules, name, None)  # an import of it fails
    with pytest.raises(ImportError, match=r"optional extra.*\[osl\].*--no-deps opensourceleg==3\.5\.0"):
        _library()


def test_the_module_imports_the_library_only_when_a_node_is_made():
    code = ("import sys, rlks_ros.nodes.osl; print(sorted({m.split('.')[0] for m in sys.modules} & "
            "{'opensourceleg', 'flexsea', 'pybullet', 'sim_nodes', 'torch', 'gymnasium', 'numba'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout


def _start_rlks_osl(tmp_path, name):
    exe = Path(sys.executable).parent / "rlks-osl"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "rlks_ros.app.entry", "osl"]
    params = Path(rlks_ros.__file__).parent / "params" / "osl.yaml"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(tmp_path / "ros_log"), PYTHONUNBUFFERED="1")
    with open(tmp_path / f"{name}.out", "w") as out:
        return subprocess.Popen(cmd + ["--ros-args", "--params-file", str(params), "-p", "offline:=true",
                                       "-p", f"weight_n:={WEIGHT_N}", "-r", f"__node:={name}"], env=env,
                                cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT)


def _ended(proc, timeout=10):
    try:
        return proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_rlks_osl_runs_offline_as_its_own_process_and_stops_on_sigterm(ros_context, executor, spin, tmp_path):
    """The entry point with the shipped parameter file: its loop streams in real time, and SIGTERM
    stops it with exit code 0, at any moment of its start-up too (never an abort or a traceback);
    the library's log file goes to the ROS log directory, not the working directory."""
    peer = Node("peer", context=ros_context)
    states: list[JointState] = []
    peer.create_subscription(JointState, KNEE_STATE, states.append, KNEE_STREAM_QOS)
    executor.add_node(peer)
    moments = {"osl0": 0.3, "osl1": 0.9, "osl2": 2.0}  # s: the imports, the node's start, the loop
    early = {name: _start_rlks_osl(tmp_path, name) for name in moments}
    proc, t0 = _start_rlks_osl(tmp_path, "osl"), time.monotonic()
    for name, at in moments.items():
        time.sleep(max(0.0, t0 + at - time.monotonic()))
        early[name].send_signal(signal.SIGTERM)
    try:
        assert spin(lambda: len(states) >= 200, timeout=30.0), (tmp_path / "osl.out").read_text()
        proc.send_signal(signal.SIGTERM)
    finally:
        assert _ended(proc) == 0
    log = (tmp_path / "osl.out").read_text()
    assert "Open Source Leg knee on the offline actuator at 500 Hz" in log and "Traceback" not in log, log
    for name, p in early.items():
        code, text = _ended(p), (tmp_path / f"{name}.out").read_text()
        assert code == 0 or (code == -signal.SIGTERM and not text.strip()), (name, code, text)
        assert not any(w in text for w in ("Traceback", "terminate called", "RCLError")), (name, text)
    assert list((tmp_path / "ros_log").glob("*.log")) and not list(tmp_path.glob("*.log"))
