"""One loop: the experiment's path (loop + plant in process) and the node path (gait sim node,
tuner node and knowledge server over ROS, in a session) give the same impedance sequence."""

from __future__ import annotations

import io

import numpy as np
from test_ros_helpers import domain_id, synthetic_knowledge

from rlks_ros import bag
from rlks_ros.app.session import SessionConfig, run_session
from rlks_ros.contract import prescribed_impedance
from rlks_ros.experiments.prosthesis import tune_subject
from rlks_ros.nodes.tuner import TunerNodeConfig
from rlks_ros.rosutil import impedance_from_msg
from rlks_ros.tuning.loop import TuningLoop


def test_experiment_path_and_node_path_send_identical_commands(tmp_path):
    kn = synthetic_knowledge(5)
    path = tmp_path / "node_path.mcap"
    cycles = 40
    cfg = SessionConfig(mode="rlks", target_weight=0.09, cycles=cycles, seed=3, init_noise=0.2, bag=str(path),
                        stop_on_success=False, knowledge_timeout=10.0, variability=1.0, person=True)
    run_session(cfg, domain_id=domain_id(), knowledge=kn, out=io.StringIO().write, progress=False)
    applied = [impedance_from_msg(m.message) for m in bag.read_messages(path, "/applied_impedance")]
    node_commands = [impedance_from_msg(m.message) for m in bag.read_messages(path, "/impedance_command")]
    statuses = [m.message for m in bag.read_messages(path, "/tuner_status")]
    assert len(node_commands) == cycles and any(s.knowledge_available for s in statuses)

    # the experiment's path: the same loop settings, seed, start, plant and knowledge, no ROS
    node_cfg = TunerNodeConfig(mode=cfg.mode, alpha0=cfg.alpha0, seed=cfg.seed, person=True)
    loop = TuningLoop(prescribed_impedance(), node_cfg.loop_config(), uses_knowledge=True)
    rec = tune_subject(loop, cfg.target_weight, np.random.default_rng(0), 0.0, cycles, kn,
                       fixed_start=applied[0], record=True, variability=cfg.variability, stride_seed=cfg.seed)
    exp_commands = [np.asarray(c) for c in rec["commands"]]
    assert len(exp_commands) >= 10, len(exp_commands)
    for k, (a, b) in enumerate(zip(exp_commands, node_commands, strict=False)):
        assert np.array_equal(a, b), f"command {k} differs"
    if rec["success"]:  # the node path saw the same success at the same cycle
        first = next(s.cycle for s in statuses if s.success)
        assert first + 1 == rec["samples"]
