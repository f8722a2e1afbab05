"""`rlks replay --retune` reproduces a run with failures, rate-limited returns, a device
resynchronisation, a pause and a reset, recorded from the tuner node with a scripted plant."""

from __future__ import annotations

import numpy as np
from rlks_msgs.msg import TunerStatus
from test_ros_helpers import PRESCRIBED, StubPlant, features, synthetic_knowledge

from rlks_ros import bag
from rlks_ros.app.replay import retune
from rlks_ros.app.session import SESSION_TOPICS, write_session_metadata
from rlks_ros.contract import FeatureSpec
from rlks_ros.nodes.knowledge_server import KnowledgeServer
from rlks_ros.nodes.recorder import Recorder, RecorderConfig
from rlks_ros.nodes.tuner import Tuner, TunerNodeConfig
from rlks_ros.rosutil import LATCHED_TOPICS, start_lifecycle


def test_retune_reproduces_failures_returns_pause_and_reset(tmp_path, ros_context, executor, spin):
    kn = synthetic_knowledge(4)
    path = tmp_path / "scripted.mcap"
    recorder = Recorder(path, list(SESSION_TOPICS), context=ros_context,
                        config=RecorderConfig(transient_local_topics=LATCHED_TOPICS))
    cfg = TunerNodeConfig(mode="rlks", person=False, alpha0=0.8, seed=3, max_step=0.03,
                          prescribed_impedance=tuple(PRESCRIBED.reshape(-1)))
    write_session_metadata(recorder, cfg, kn)
    server = KnowledgeServer(knowledge=kn, context=ros_context)
    tuner = start_lifecycle(Tuner(cfg, context=ros_context))
    plant = StubPlant(ros_context)
    for node in (recorder, server, tuner, plant.node):
        executor.add_node(node)
    assert spin(lambda: tuner.knowledge_version == kn.fingerprint(), timeout=5.0)

    bounds = FeatureSpec().failure_bounds
    rng = np.random.default_rng(7)
    impedance = PRESCRIBED.copy()
    for k in range(34):
        if k == 21:
            assert plant.call(spin, "pause").success
        if k == 23:
            assert plant.call(spin, "resume").success
        if k == 27:
            assert plant.call(spin, "reset").success
        if k == 8:
            impedance = PRESCRIBED * 1.25  # the device runs another impedance than commanded
        plant.publish_applied(impedance, cycle=k)
        err = rng.uniform(-0.3, 0.3, (4, 2)) * bounds
        if k == 10:
            err[2, 0] = 1.2 * bounds[2, 0]  # beyond the failure bound
        msg = features(k, peak_angle_error=err[:, 0].tolist(), duration_error=err[:, 1].tolist(),
                       fell=k == 5, failure_reason="fall" if k == 5 else "")
        plant.features_pub.publish(msg)
        assert spin(lambda k=k: plant.command_for(k) is not None and plant.last_status(k) is not None,
                    timeout=5.0), f"no command for cycle {k}"
        impedance = plant.command_for(k)
    spin(lambda: recorder.message_count >= 4 * 34, timeout=5.0)
    executor.remove_node(recorder)
    recorder.destroy_node()

    statuses = [m.message for m in bag.read_messages(path, "/tuner_status")]
    text = " | ".join(s.message for s in statuses)
    for tag in ("returning to the restart impedance", "failure (fall)", "trial 3 starts"):
        assert tag in text, tag
    events = 0
    for s in statuses:
        events |= s.events
    for bit in (TunerStatus.EVENT_DEVICE_OVERRIDE, TunerStatus.EVENT_PAUSED, TunerStatus.EVENT_RESET,
                TunerStatus.EVENT_FAILURE):
        assert events & bit, bit
    assert sum("returning" in s.message for s in statuses) >= 3  # rate-limited, several steps
    assert any(s.knowledge_available for s in statuses)

    report = retune(path)
    assert report.identical, report.format()
    assert report.cycles == 34 and report.max_abs_diff == 0.0 and not report.missing
