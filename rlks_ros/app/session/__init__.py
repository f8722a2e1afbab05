"""A tuning session: every node in one process on ONE SingleThreadedExecutor, recorded to MCAP.

``rlks session`` (see :func:`run_session`): recorder (started first), knowledge server, tuner,
gait sim, and a small monitor node (progress line, stop criterion, step-mode prompts), all in one
rclpy context. Embedded default: knowledge from the source subject (body weight 0.10, built by
simulation), target subject 0.08, RL-KS with alpha0 0.8; it runs until the tuner reports success
(7 of the last 10 cycles with every phase in tolerance) or the cycle budget (200) is spent, and
records gait_features, impedance_command, applied_impedance and tuner_status to
``bags/session_<UTC time>.mcap``. The bag also holds a metadata record and an attachment, written before
the first message (so a killed session's bag has them too):

- ``rlks_session``: ``config`` (the session), ``tuner`` (the tuner node's parameters, with the
  prescribed impedance written out), ``loop`` (the tuning loop's settings: the learner's networks,
  learning rates and exploration, the task's cost, success rule and feature spec, the safety
  limits, the seed), ``gait_sim``, ``namespace``, ``knowledge_version``, ``created``;
- the attachment ``knowledge.npz``: the knowledge file itself, so ``rlks replay --retune``
  answers exactly what the server answered.

The recorder flushes every 0.5 s, so ``kill -9`` leaves a bag readable up to its last flush.

``bench_ros`` measures the tuner node's features-in to command-out latency (stub plant, knowledge
server present) and the gait cycles per second of a whole session (real_time_factor 0).
"""

from .bagmeta import KNOWLEDGE_ATTACHMENT, SESSION_TOPICS, attached_knowledge, write_session_metadata
from .config import SessionConfig, SessionResult, bag_path
from .run import format_summary, run_session

__all__ = ["SessionConfig", "SessionResult", "run_session", "bag_path", "format_summary",
           "attached_knowledge", "KNOWLEDGE_ATTACHMENT", "write_session_metadata", "SESSION_TOPICS"]
