"""The rlks_msgs interfaces: names, field sizes, and size checks under ROS_PYTHON_CHECK_FIELDS."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, TunerStatus
from rlks_msgs.srv import GetKnowledgeInfo, QueryKnowledge


def test_check_fields_is_on():
    assert os.environ["ROS_PYTHON_CHECK_FIELDS"] == "1"
    with pytest.raises(AssertionError):
        GaitFeatures(cycle=-1)


def test_phase_constants_in_order():
    assert (GaitFeatures.STF, GaitFeatures.STE, GaitFeatures.SWF, GaitFeatures.SWE) == (0, 1, 2, 3)
    assert GaitFeatures.NUM_PHASES == 4


@pytest.mark.parametrize(
    ("cls", "arrays"),
    [
        (GaitFeatures, {"peak_angle": 4, "duration": 4, "peak_angle_error": 4,
                        "duration_error": 4}),
        (ImpedanceCommand, {"stiffness": 4, "damping": 4, "equilibrium_angle": 4}),
        (TunerStatus, {"cost": 4, "in_tolerance": 4, "clipped": 12, "mean_error": 8, "mean_error_se": 8}),
    ],
)
def test_fixed_arrays_have_their_sizes_and_reject_others(cls, arrays):
    msg = cls()
    types = cls.get_fields_and_field_types()
    assert types["header"] == "std_msgs/Header"
    for name, size in arrays.items():
        assert len(getattr(msg, name)) == size, name
        assert types[name].endswith(f"[{size}]"), (name, types[name])
        value = [True] * size if types[name].startswith("boolean") else [0.5] * size
        setattr(msg, name, value)  # the right size is accepted
        bad = value[:-1]
        with pytest.raises(AssertionError):
            setattr(msg, name, bad)
        with pytest.raises(AssertionError):
            cls(**{name: value + value[:1]})


def test_field_names_and_types():
    gait = GaitFeatures.get_fields_and_field_types()
    assert list(gait) == [
        "header", "cycle", "peak_angle", "duration", "peak_angle_error", "duration_error",
        "fell", "failure_reason", "invalid", "invalid_reason", "body_weight",
    ]
    assert gait["cycle"] == "uint32" and gait["fell"] == "boolean" and gait["invalid"] == "boolean"
    cmd = ImpedanceCommand.get_fields_and_field_types()
    assert list(cmd) == ["header", "cycle", "stiffness", "damping", "equilibrium_angle"]
    status = TunerStatus.get_fields_and_field_types()
    for name, kind in {
        "cycle": "uint32", "iteration": "uint32", "trial": "uint32", "alpha": "double",
        "success": "boolean", "knowledge_available": "boolean", "paused": "boolean",
        "awaiting_approval": "boolean", "events": "uint16", "message": "string",
    }.items():
        assert status[name] == kind, name
    # no field that an online tuner could only fill with NaN
    assert not {"similarity", "similarity_threshold", "benefit"} & set(status)
    bits = [TunerStatus.EVENT_RESET, TunerStatus.EVENT_REJECTED, TunerStatus.EVENT_PAUSED,
            TunerStatus.EVENT_DEVICE_OVERRIDE, TunerStatus.EVENT_APPROVED,
            TunerStatus.EVENT_KNOWLEDGE_MISSING, TunerStatus.EVENT_FAILURE, TunerStatus.EVENT_INVALID]
    assert TunerStatus.EVENT_NONE == 0 and sum(bits) == 255 and len(set(bits)) == len(bits)


def test_query_knowledge_service():
    req = QueryKnowledge.Request(
        batch=2, state_dim=2, action_dim=3, states=[0.1, 0.2, 0.3, 0.4],
        actions=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], phases=[0, 3],
    )
    again = deserialize_message(serialize_message(req), QueryKnowledge.Request)
    assert again == req
    assert list(again.states) == [0.1, 0.2, 0.3, 0.4]
    assert bytes(again.phases) == bytes([0, 3])
    res = QueryKnowledge.Response(values=[1.5, 2.5], knowledge_version="v1", success=True)
    assert deserialize_message(serialize_message(res), QueryKnowledge.Response) == res
    info = GetKnowledgeInfo.Response(available=True, state_dim=2, action_dim=3, num_phases=4)
    assert deserialize_message(serialize_message(info), GetKnowledgeInfo.Response) == info
    assert set(GetKnowledgeInfo.Request.get_fields_and_field_types()) == set()


def test_imports_in_a_clean_environment():
    """Installed into the venv prefix, the package needs no environment variables."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("AMENT_", "ROS_", "_ROS_", "LD_LIBRARY", "PYTHONPATH"))}
    res = subprocess.run(
        [sys.executable, "-c", "from rlks_msgs.msg import GaitFeatures; print(GaitFeatures())"],
        env=env, capture_output=True, text=True, timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert "rlks_msgs.msg.GaitFeatures(" in res.stdout
