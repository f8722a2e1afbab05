"""The tuner node on a real SingleThreadedExecutor with a stub plant: feature rejection,
knowledge (absent, slow, present), services pause/resume/reset, step mode approve/reject.

How bad feature messages reach the tuner although the conftest sets ROS_PYTHON_CHECK_FIELDS=1:
with the check on, rclpy refuses to *assign* a wrong-length array to a float64[4] field, so no
publisher in this process can build one. NaN and inf pass the check (its range test is false
for NaN and lets inf through), so those messages are built normally. For the wrong lengths the
test serializes a valid message, inserts or removes doubles in the CDR bytes of peak_angle (a
fixed-size array carries no length on the wire: the bytes behind it shift) and publishes the
bytes with ``Publisher.publish(bytes)`` (rclpy's raw publish). The tuner subscribes raw and
decodes itself (``rosutil.decode``): undecodable data, or data whose size differs from the
decoded message's, is dropped with its reason; the decoded message is then checked for array
lengths, finiteness and ranges.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rlks_msgs.msg import TunerStatus
from rlks_msgs.srv import QueryKnowledge
from test_ros_helpers import PRESCRIBED, StubPlant, features, synthetic_knowledge, wait, wrong_length_cdr

from rlks_ros.nodes.knowledge_server import KnowledgeServer
from rlks_ros.nodes.tuner import Tuner, TunerNodeConfig
from rlks_ros.rosutil import QUERY, start_lifecycle
from rlks_ros.tuning.safety import SafetyEnvelope


def setup(ros_context, executor, **cfg):
    cfg = {"mode": "rlks", "person": False, **cfg}  # the paper's shaping and loop unless a test says
    tuner = start_lifecycle(Tuner(TunerNodeConfig(**cfg), context=ros_context))
    plant = StubPlant(ros_context)
    executor.add_node(tuner)
    executor.add_node(plant.node)
    plant.publish_applied(PRESCRIBED)
    return tuner, plant


def test_bad_feature_messages_are_dropped_and_never_commanded(ros_context, executor, spin):
    tuner, plant = setup(ros_context, executor, alpha0=0.0)
    assert plant.exchange(spin, 0) is not None
    bad = {
        "nan": features(1, peak_angle=[0.28, math.nan, 1.08, 0.07]),
        "inf": features(1, duration_error=[0.0, math.inf, 0.0, 0.0]),
        "out of range angle": features(1, peak_angle=[0.28, 0.1, 4.0, 0.07]),
        "negative duration": features(1, duration=[0.12, -0.01, 0.16, 0.29]),
        "too long a phase": features(1, duration=[0.12, 2.5, 0.16, 0.29]),
        "6 peak angles": wrong_length_cdr(features(1), +2),
        "2 peak angles": wrong_length_cdr(features(1), -2),
        "truncated": wrong_length_cdr(features(1), 0)[:40],
    }
    n_cmd, n_status = len(plant.commands), len(plant.statuses)
    for i, (what, msg) in enumerate(bad.items()):
        plant.features_pub.publish(msg)
        assert spin(lambda i=i: tuner.dropped == i + 1, timeout=3.0), f"{what} not dropped"
    wait(spin, 0.2)
    assert len(plant.commands) == n_cmd and len(plant.statuses) == n_status
    assert tuner.dropped == len(bad)
    # the pipe still works
    assert plant.exchange(spin, 1) is not None


def test_without_knowledge_server_it_runs_and_says_so(ros_context, executor, spin):
    tuner, plant = setup(ros_context, executor, alpha0=0.8)
    for k in range(3):
        assert plant.exchange(spin, k) is not None
    st = plant.last_status(2)
    assert not st.knowledge_available and st.alpha == 0.0
    assert "no knowledge server" in st.message
    assert st.events & TunerStatus.EVENT_KNOWLEDGE_MISSING


def test_with_knowledge_server_alpha_and_knowledge_use_are_reported(ros_context, executor, spin):
    kn = synthetic_knowledge()
    server = KnowledgeServer(knowledge=kn, context=ros_context)
    executor.add_node(server)
    tuner, plant = setup(ros_context, executor, alpha0=0.8)
    assert spin(lambda: tuner.knowledge_version == kn.fingerprint(), timeout=5.0)
    # the tuner fetches the knowledge file once and evaluates Q' itself: no query per update
    assert spin(lambda: tuner.knowledge.local is not None, timeout=5.0)
    for k in range(4):
        assert plant.exchange(spin, k) is not None
    st = plant.last_status(3)
    assert st.knowledge_available and 0.0 < st.alpha < 0.8
    assert kn.fingerprint() in st.message
    assert server.queries == 0
    # the server goes away: the tuner keeps its knowledge
    executor.remove_node(server)
    server.destroy_node()
    for k in range(4, 7):
        assert plant.exchange(spin, k) is not None
    assert plant.last_status(6).knowledge_available
    # a server with other knowledge: the new version is fetched
    kn2 = synthetic_knowledge(7)
    server2 = KnowledgeServer(knowledge=kn2, context=ros_context, node_name="knowledge_server")
    executor.add_node(server2)
    assert spin(lambda: tuner.knowledge.local is not None and tuner.knowledge_version == kn2.fingerprint(),
                timeout=8.0)
    assert tuner.knowledge.local.fingerprint() == kn2.fingerprint()


class SlowServer(Node):
    def __init__(self, context, delay: float) -> None:
        super().__init__("slow_knowledge", context=context)
        self.delay = delay
        self.create_service(QueryKnowledge, QUERY, self._answer)

    def _answer(self, request, response):
        time.sleep(self.delay)
        response.values = [1.0] * request.batch
        response.success = True
        response.knowledge_version = "slow"
        return response


def test_a_slow_knowledge_server_is_not_waited_for(ros_context, executor, spin):
    slow = SlowServer(ros_context, delay=0.4)
    other = SingleThreadedExecutor(context=ros_context)  # the server spins on its own thread
    other.add_node(slow)
    thread = threading.Thread(target=other.spin, daemon=True)
    thread.start()
    try:
        tuner, plant = setup(ros_context, executor, alpha0=0.8, knowledge_timeout=0.05)
        assert spin(tuner.knowledge._query.service_is_ready, timeout=5.0)
        assert plant.exchange(spin, 0) is not None
        t0 = time.monotonic()
        assert plant.exchange(spin, 1) is not None
        assert time.monotonic() - t0 < 0.35  # did not wait for the 0.4 s answer
        st = plant.last_status(1)
        assert not st.knowledge_available and "slower than 0.05 s" in st.message
        wait(spin, 0.5)  # the late answer arrives and is ignored
        assert plant.exchange(spin, 2) is not None
    finally:
        other.shutdown()
        thread.join(2.0)
        slow.destroy_node()


def test_pause_resume_and_reset_services(ros_context, executor, spin):
    tuner, plant = setup(ros_context, executor, alpha0=0.0, max_step=0.1)
    envelope = SafetyEnvelope(PRESCRIBED)
    cmds = [plant.exchange(spin, k, err=0.05) for k in range(4)]
    assert all(c is not None for c in cmds)
    for a, b in zip(cmds, cmds[1:], strict=False):
        assert np.all(np.abs(b - a) <= envelope.max_delta + 1e-9) and envelope.contains(b)
    assert plant.call(spin, "pause").success
    held = [plant.exchange(spin, k) for k in (4, 5)]
    assert np.array_equal(held[0], cmds[-1]) and np.array_equal(held[1], cmds[-1])
    assert plant.last_status(5).paused and plant.last_status(5).events & TunerStatus.EVENT_PAUSED
    assert plant.call(spin, "resume").success
    assert plant.exchange(spin, 6) is not None and not plant.last_status(6).paused
    assert plant.call(spin, "reset").success
    cmd = plant.exchange(spin, 7)
    st = plant.last_status(7)
    assert st.events & TunerStatus.EVENT_RESET and st.trial == 1 and st.iteration == 0
    # back toward the initial impedance (the one the device had)
    assert np.abs(cmd - PRESCRIBED).max() <= np.abs(plant.command_for(6) - PRESCRIBED).max() + 1e-12


def test_step_mode_waits_for_approval(ros_context, executor, spin):
    tuner, plant = setup(ros_context, executor, alpha0=0.0, step_mode=True)
    plant.features_pub.publish(features(0, 0.05))
    assert spin(lambda: tuner.awaiting_approval, timeout=5.0)
    wait(spin, 0.1)
    assert not plant.commands
    st = plant.statuses[-1]
    assert st.awaiting_approval and "K=[" in st.message
    assert plant.call(spin, "approve").success
    assert spin(lambda: plant.command_for(0) is not None)
    approved = plant.command_for(0)
    plant.features_pub.publish(features(1, 0.05))
    assert spin(lambda: tuner.awaiting_approval, timeout=5.0)
    assert plant.call(spin, "reject").success
    assert spin(lambda: plant.command_for(1) is not None)
    assert np.array_equal(plant.command_for(1), approved)  # held
    assert plant.last_status(1).events & TunerStatus.EVENT_REJECTED
    assert not plant.call(spin, "approve").success  # nothing pending
    # step mode off at run time: commands flow again
    assert tuner.set_parameters([Parameter("step_mode", value=False)])[0].successful
    assert plant.exchange(spin, 2) is not None


def test_parameters_have_descriptors_and_ranges(ros_context):
    tuner = start_lifecycle(Tuner(context=ros_context, parameter_overrides=[Parameter("alpha0", value=0.5)]))
    try:
        assert tuner.cfg.alpha0 == 0.5
        d = tuner.describe_parameter("knowledge_timeout")
        assert not d.read_only and d.floating_point_range[0].to_value == 10.0 and "(s)" in d.description
        assert tuner.describe_parameter("seed").read_only
        assert not tuner.set_parameters([Parameter("knowledge_timeout", value=50.0)])[0].successful
        assert tuner.set_parameters([Parameter("knowledge_timeout", value=0.5)])[0].successful
    finally:
        tuner.destroy_node()


def test_commands_follow_the_impedance_the_device_reports(ros_context, executor, spin):
    tuner, plant = setup(ros_context, executor, alpha0=0.0)
    envelope = SafetyEnvelope(PRESCRIBED)
    c0 = plant.exchange(spin, 0)
    device = PRESCRIBED * 1.3  # the device did not apply c0 (say, a restarted plant)
    plant.publish_applied(device, cycle=1)
    wait(spin, 0.1)
    c1 = plant.exchange(spin, 1)
    assert plant.last_status(1).events & TunerStatus.EVENT_DEVICE_OVERRIDE
    assert np.all(np.abs(c1 - device) <= envelope.max_delta + 1e-9)
    assert np.abs(c1 - c0).max() > envelope.max_delta.max()  # relative to the device, not to c0


def test_a_default_qos_device_gets_one_command_per_valid_cycle(ros_context, executor, spin):
    """A driver that publishes the rclpy way, ``create_publisher(T, topic, 10)`` (reliable,
    volatile), is matched; a NaN cycle gets no command and a reason naming the field."""
    tuner = start_lifecycle(Tuner(TunerNodeConfig(mode="naive", person=False), context=ros_context))
    plant = StubPlant(ros_context, qos=10)
    executor.add_node(tuner)
    executor.add_node(plant.node)
    assert spin(lambda: plant.features_pub.get_subscription_count() >= 1, timeout=5.0)
    assert spin(lambda: plant.applied_pub.get_subscription_count() >= 1, timeout=5.0)
    plant.publish_applied(PRESCRIBED)
    valid = 0
    for k in range(6):
        if k == 3:
            plant.features_pub.publish(features(k, peak_angle=[0.28, math.nan, 1.08, 0.07]))
            assert spin(lambda: tuner.dropped == 1, timeout=3.0)
            assert "peak_angle" in tuner.last_drop
            continue
        cmd = plant.exchange(spin, k)
        assert cmd is not None and np.all(np.isfinite(cmd)), f"cycle {k}: no finite command"
        valid += 1
    wait(spin, 0.2)
    assert sorted(c.cycle for c in plant.commands) == [0, 1, 2, 4, 5] and valid == 5
    assert tuner.dropped == 1


def test_a_latched_device_message_is_handled_once(ros_context, executor, spin):
    """The latched publisher matches both of the tuner's subscriptions: each cycle still gives one
    command and no duplicate is reported."""
    tuner, plant = setup(ros_context, executor, alpha0=0.0)
    for k in range(4):
        assert plant.exchange(spin, k) is not None
    wait(spin, 0.3)
    assert sorted(c.cycle for c in plant.commands) == [0, 1, 2, 3]
    assert tuner.dropped == 0 and tuner.handled == 4


def test_the_tuner_is_a_lifecycle_node_that_commands_only_while_active(ros_context, executor, spin):
    """autostart false: unconfigured it has no topics (a cycle reaches nothing); configured but
    inactive, a cycle gets no command (and says why); once active it does; deactivated, none again;
    cleaned up, its topics and services are gone; configured and activated again, a fresh loop
    commands again. The services are the node's own (~/pause, ...)."""
    from rlks_ros.nodes.tuner import CycleState

    tuner = Tuner(TunerNodeConfig(mode="naive", person=False, autostart=False), context=ros_context)
    plant = StubPlant(ros_context)
    executor.add_node(tuner)
    executor.add_node(plant.node)
    plant.publish_applied(PRESCRIBED)
    assert plant.exchange(spin, 0, timeout=1.0) is None and tuner.loop is None and tuner.handled == 0
    assert not [s for s in tuner.services if "pause" in s.srv_name]
    tuner.trigger_configure()
    assert plant.exchange(spin, 1, timeout=1.0) is None and "not active" in tuner.last_drop
    tuner.trigger_activate()
    assert tuner.state is CycleState.READY
    assert plant.exchange(spin, 2) is not None
    tuner.trigger_deactivate()
    assert plant.exchange(spin, 3, timeout=1.0) is None
    tuner.trigger_cleanup()
    assert tuner.loop is None and not [s for s in tuner.services if "pause" in s.srv_name]
    assert tuner.count_publishers(tuner.resolve_topic_name("impedance_command")) == 0
    tuner.trigger_configure()
    tuner.trigger_activate()
    plant.publish_applied(PRESCRIBED)
    assert plant.exchange(spin, 4) is not None  # a fresh loop from the device's impedance
    assert tuner.loop.trial == 1 and tuner.handled >= 2
    names = {tuner.resolve_service_name(s.srv_name) for s in tuner.services}
    assert {"/tuner/pause", "/tuner/resume", "/tuner/reset", "/tuner/approve", "/tuner/reject"} <= names
    assert "/pause" not in names


def test_the_command_is_published_before_the_learner_updates(ros_context, executor, spin):
    """The fixed learner acts first: per cycle the node publishes the command, then the update on
    that cycle's transition runs (`TuningLoop.learn`), with the update still to do at that moment."""
    tuner, plant = setup(ros_context, executor, mode="naive")
    order: list[tuple[str, int]] = []
    publish, learn = tuner._cmd_pub.publish, tuner.loop.learn

    def publishing(msg):
        order.append(("command", int(msg.cycle)))
        publish(msg)

    def learning():
        order.append(("update", int(tuner.loop.tuner._pending is not None)))
        learn()
        assert tuner.loop.tuner._pending is None

    tuner._cmd_pub.publish, tuner.loop.learn = publishing, learning
    for k in range(4):
        assert plant.exchange(spin, k) is not None
    assert [kind for kind, _ in order] == ["command", "update"] * 4
    assert [c for kind, c in order if kind == "command"] == [0, 1, 2, 3]
    # cycle 0 starts the trial (no transition yet); every later one left its update for after the command
    assert [left for kind, left in order if kind == "update"] == [0, 1, 1, 1]
