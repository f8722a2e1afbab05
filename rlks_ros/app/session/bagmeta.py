"""What a session's bag carries besides its messages, written before the first message (so a
killed session's bag has it too): the topics in their per-cycle order, the ``rlks_session``
metadata record (the session's config, the tuner's parameters, the loop's settings, the gait sim's,
the namespace, the knowledge version) and the ``knowledge.npz`` attachment, so ``rlks replay
--retune`` answers exactly what the server answered."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path
from typing import Any

from rlks_ros.bag import read_attachments
from rlks_ros.core.knowledge import knowledge_from_bytes, knowledge_to_bytes

SESSION_TOPICS = (  # in the order the plant and the tuner publish them per cycle
    ("applied_impedance", "rlks_msgs/msg/ImpedanceCommand"),
    ("gait_features", "rlks_msgs/msg/GaitFeatures"),
    ("impedance_command", "rlks_msgs/msg/ImpedanceCommand"),
    ("tuner_status", "rlks_msgs/msg/TunerStatus"),
)
STREAM_TOPICS = (  # the knee's stream, with SessionConfig.stream
    ("knee_state", "sensor_msgs/msg/JointState"),
    ("knee_load", "geometry_msgs/msg/WrenchStamped"),
)


KNOWLEDGE_ATTACHMENT = "knowledge.npz"
"""Name of the MCAP attachment holding the session's knowledge file."""


def attached_knowledge(path: str | Path, version: str = "") -> Any:
    """The knowledge a session attached to its bag (None if it has none); ``version``: the
    fingerprint the session recorded, checked."""
    data = read_attachments(path).get(KNOWLEDGE_ATTACHMENT)
    return None if data is None else knowledge_from_bytes(data, version)


def write_session_metadata(recorder: Any, tuner_cfg: Any, knowledge: Any = None, *, namespace: str = "",
                           config: dict[str, Any] | None = None, gait_sim: dict[str, Any] | None = None,
                           task: Any = None) -> None:
    """The ``rlks_session`` metadata record and, with knowledge, the ``knowledge.npz`` attachment
    that make a bag re-tunable (module docstring); ``recorder``: a Recorder node or an McapBagWriter."""
    recorder.add_metadata("rlks_session", {
        "config": json.dumps(config or {}, sort_keys=True),
        "tuner": json.dumps(tuner_cfg.to_dict(), sort_keys=True),
        "loop": json.dumps(tuner_cfg.loop_config(task).to_dict(), sort_keys=True),
        "gait_sim": json.dumps(gait_sim or {}, sort_keys=True),
        "namespace": namespace,
        "knowledge_version": knowledge.fingerprint() if knowledge is not None else "",
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    })
    if knowledge is not None:
        recorder.add_attachment(KNOWLEDGE_ATTACHMENT, knowledge_to_bytes(knowledge), "application/x-npz")


# --------------------------------------------------------------------------------------------
# Monitor: progress line, stop criterion, step-mode prompts


"""Gets the prompt text, returns True (approve), False (reject) or None (stop the session)."""
