"""Replaying a recorded session: republish it, or feed it to a fresh tuner (``--retune``).

``rlks replay BAG`` (:func:`replay`) republishes every message on its recorded topic, as raw CDR,
with the recorded timing (log-time differences; ``--rate`` scales, ``--fast`` publishes as fast
as the executor allows). Latched topics (recorded with a transient_local publisher) are offered
transient_local again, so a tuner (whose plant subscriptions ask for transient_local) matches.

``rlks replay BAG --retune`` (:func:`retune`) runs the recorded gait_features through a fresh
:class:`~rlks_ros.tuning.loop.TuningLoop` built from the bag's ``rlks_session`` metadata (the
loop's settings: learner, task, safety limits, seed; the prescribed impedance) and compares its
commands with the recorded impedance_command messages. Determinism: the loop is the tuner
node's own; knowledge answers come from the knowledge file attached to the bag
(``knowledge.npz``) through the server's own function (``values_by_agent``), and only for the
cycles whose recorded tuner_status says knowledge was used (an answer that was late or missing in
the session is missing in the replay too); the status messages' ``events`` bits replay the
operator's actions (EVENT_RESET, EVENT_PAUSED, EVENT_REJECTED) and EVENT_DEVICE_OVERRIDE a
resynchronisation to the device's applied impedance. Same bag => bit-identical commands;
otherwise the report names the first differing cycle.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, TunerStatus

from rlks_ros.app.session import attached_knowledge
from rlks_ros.bag import get_message_class, offered_qos, read_channels, read_messages, read_metadata
from rlks_ros.nodes.tuner_params import TunerNodeConfig
from rlks_ros.rosutil import APPLIED, COMMAND, FEATURES, STATUS, decode, impedance_from_msg
from rlks_ros.tuning.controller import CycleHandler, Event
from rlks_ros.tuning.library import coupled_for_loop
from rlks_ros.tuning.loop import Decision, LoopConfig, TuningLoop, answer_query, features_from_msg

__all__ = ["read_metadata", "read_channels", "replay", "retune", "RetuneReport"]


def _durability(channel_meta: dict[str, str]) -> str:
    profiles = offered_qos(channel_meta.get("offered_qos_profiles", ""))
    return str(profiles[0].get("durability", "volatile")) if profiles else "volatile"


# --------------------------------------------------------------------------------------------
# Republishing


def replay(path: str | Path, *, fast: bool = False, rate: float = 1.0,
           topics: Iterable[str] | None = None, context: Any = None, domain_id: int | None = None,
           discovery_wait: float = 0.5, out: Callable[[str], None] | None = None) -> int:
    """Republish the bag's messages; returns how many were published."""


    if not rate > 0:
        raise ValueError(f"rate = {rate!r}: must be > 0")
    wanted = set(topics) if topics else None
    msgs = [m for m in read_messages(path, decode="none") if wanted is None or m.topic in wanted]
    channels = read_channels(path)
    own = context is None
    if own:
        context = Context()
        rclpy.init(context=context, domain_id=domain_id)
    ex = SingleThreadedExecutor(context=context)
    node = rclpy.create_node("rlks_replay", context=context)
    ex.add_node(node)
    count = 0
    try:
        pubs = {}
        for m in msgs:
            if m.topic not in pubs:
                latched = _durability(channels.get(m.topic, {})) == "transient_local"
                qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                             else DurabilityPolicy.VOLATILE))
                pubs[m.topic] = node.create_publisher(get_message_class(m.type_name), m.topic, qos)
        end = time.monotonic() + discovery_wait
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
        t0_wall = time.monotonic()
        t0_log = msgs[0].log_time_ns if msgs else 0
        for m in msgs:
            if not fast:
                due = t0_wall + (m.log_time_ns - t0_log) / 1e9 / rate
                while (remaining := due - time.monotonic()) > 0:
                    ex.spin_once(timeout_sec=min(remaining, 0.05))
            pubs[m.topic].publish(m.data)
            count += 1
            if fast:
                ex.spin_once(timeout_sec=0)
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
    finally:
        ex.shutdown()
        node.destroy_node()
        if own:
            rclpy.try_shutdown(context=context)
    if out is not None:
        span = (msgs[-1].log_time_ns - msgs[0].log_time_ns) / 1e9 if msgs else 0.0
        out(f"replayed {count} messages on {len(set(m.topic for m in msgs))} topic(s), recorded span "
            f"{span:.2f} s{' (fast)' if fast else ''}\n")
    return count


# --------------------------------------------------------------------------------------------
# Re-tuning


@dataclass
class RetuneReport:
    bag: str
    cycles: int
    """Cycles whose recorded command was compared."""
    identical: bool
    max_abs_diff: float
    """Largest |retuned - recorded| over every parameter and cycle (physical units)."""
    max_rel_diff: float
    """The same, divided by |prescribed| per parameter."""
    first_mismatch: int | None = None
    missing: list[int] = field(default_factory=list)
    """Cycles with a recorded command but no retuned one, or the reverse."""
    knowledge_version: str = ""
    knowledge_cycles: int = 0
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:

        return asdict(self)

    def format(self) -> str:
        verdict = "IDENTICAL" if self.identical else "DIFFERENT"
        text = (f"retune of {self.bag}: {self.cycles} commands compared: {verdict}; max |diff| "
                f"{self.max_abs_diff:.3g} (relative to |prescribed|: {self.max_rel_diff:.3g}); "
                f"knowledge {self.knowledge_version or 'none'} used in {self.knowledge_cycles} cycles")
        if self.first_mismatch is not None:
            text += f"; first differing cycle {self.first_mismatch}"
        if self.missing:
            text += f"; unmatched cycles {self.missing[:10]}"
        for n in self.notes:
            text += f"\n  note: {n}"
        return text + "\n"


def _by_suffix(topic: str, namespace: str, name: str) -> bool:
    return topic == f"{namespace.rstrip('/')}/{name}"


def retune(path: str | Path, knowledge: Any = None) -> RetuneReport:
    """Feed the bag's gait_features to a fresh tuner and compare commands (module docstring).

    ``knowledge`` overrides the knowledge embedded in the bag (needed only for bags without it).
    """


    meta = read_metadata(path)
    if "rlks_session" not in meta:
        raise ValueError(f"{path}: no 'rlks_session' metadata (not a bag of `rlks session`)")
    sess = meta["rlks_session"]
    tcfg = json.loads(sess["tuner"])
    tcfg["prescribed_impedance"] = tuple(tcfg.get("prescribed_impedance") or ())
    cfg = TunerNodeConfig(**tcfg)
    ns = sess.get("namespace", "")
    notes: list[str] = []
    if knowledge is None:
        knowledge = attached_knowledge(path, sess.get("knowledge_version", ""))
    version = knowledge.fingerprint() if knowledge is not None else ""
    if sess.get("knowledge_version") and version != sess["knowledge_version"]:
        notes.append(f"knowledge {version} differs from the session's {sess['knowledge_version']}")

    plant: list[tuple[str, Any]] = []  # features and applied impedances in file order
    statuses: dict[int, list[Any]] = {}
    commands: dict[int, np.ndarray] = {}
    for m in read_messages(path, decode="none"):
        try:
            if _by_suffix(m.topic, ns, FEATURES):
                plant.append(("features", decode(m.data, GaitFeatures)))
            elif _by_suffix(m.topic, ns, APPLIED):
                msg = decode(m.data, ImpedanceCommand)
                plant.append(("applied", (int(msg.cycle), impedance_from_msg(msg))))
            elif _by_suffix(m.topic, ns, STATUS):
                st = decode(m.data, TunerStatus)
                statuses.setdefault(int(st.cycle), []).append(st)
            elif _by_suffix(m.topic, ns, COMMAND):
                msg = decode(m.data, ImpedanceCommand)
                commands[int(msg.cycle)] = impedance_from_msg(msg)
        except ValueError as exc:
            if _by_suffix(m.topic, ns, FEATURES):
                notes.append(f"a gait_features message is invalid and skipped, as the tuner did: {exc}")
    first_applied = next((v[1] for kind, v in plant if kind == "applied"), None)
    if first_applied is None:
        raise ValueError(f"{path}: no applied_impedance message: the initial impedance is unknown")

    # the applied impedance of each cycle, whatever the order the recorder took the two topics
    # in (a restarted plant repeats cycle numbers: the n-th features of a cycle get its n-th)
    device: dict[int, list[np.ndarray]] = {}
    for kind, msg in plant:
        if kind == "applied":
            device.setdefault(msg[0], []).append(msg[1])
    seen: dict[int, int] = {}

    if "loop" not in sess:
        raise ValueError(f"{path}: no recorded loop settings ('loop' in rlks_session): recorded by an "
                         "older version; re-record the session")
    loop_cfg = LoopConfig.from_dict(json.loads(sess["loop"]))
    if loop_cfg != cfg.loop_config(loop_cfg.task):
        notes.append("the tuner's defaults changed since the recording: using the recorded settings")
    coupled: dict[str, Any] = {}
    if cfg.uses_model:
        coupled = coupled_for_loop(knowledge)
        if not any(v is not None for v in coupled.values()):
            raise ValueError(f"{path}: mode {cfg.mode} needs the coupled source model, and the bag "
                             "holds none: pass it with --knowledge")
    loop = TuningLoop(cfg.prescribed(), loop_cfg, uses_knowledge=cfg.queries_knowledge, **coupled)
    loop.set_initial(first_applied)
    cycles = CycleHandler(loop)  # the node's handling of each cycle, driven by the recorded events
    retuned: dict[int, np.ndarray] = {}
    last_cycle = None
    k_cycles = 0
    for kind, msg in plant:
        if kind == "applied":
            continue
        try:
            sample = features_from_msg(msg)
        except ValueError:
            continue
        if sample.cycle == last_cycle:
            continue
        sts = [s for s in statuses.get(sample.cycle, []) if not s.awaiting_approval]
        if not sts:
            continue  # the tuner did not handle this cycle (dropped, or the session ended)
        last_cycle = sample.cycle
        final = sts[-1]
        events = 0
        for s in statuses.get(sample.cycle, []):
            events |= int(s.events)
        nth = seen.get(sample.cycle, 0)
        seen[sample.cycle] = nth + 1
        applied = None
        if events & Event.DEVICE_OVERRIDE and nth < len(device.get(sample.cycle, [])):
            applied = device[sample.cycle][nth]
        cycles.reset_requested = bool(events & Event.RESET)
        cycles.paused = bool(final.events & Event.PAUSED)
        begun, _ = cycles.begin(sample, applied)
        if isinstance(begun, Decision):  # paused: held
            decision = begun
        else:
            step = begun
            values = None
            if step.query is not None and final.knowledge_available:
                if knowledge is None:
                    raise ValueError(f"{path}: cycle {sample.cycle} used knowledge, and the bag "
                                     "holds none: pass it with --knowledge")
                values = answer_query(knowledge, step)
                k_cycles += 1
            elif step.query is None and final.knowledge_available and not cfg.uses_model:
                notes.append(f"cycle {sample.cycle}: recorded with knowledge, the retune asks none")
            decision = cycles.finish(step, values)
            if cfg.uses_model and decision.knowledge_used:
                k_cycles += 1
            if events & Event.REJECTED:
                decision = cycles.reject(decision)
            cycles.loop.learn()  # as the node: after the command
        retuned[sample.cycle] = decision.command

    scale = np.abs(cfg.prescribed())
    scale[scale == 0] = 1.0
    common = sorted(set(retuned) & set(commands))
    missing = sorted(set(retuned) ^ set(commands))
    max_abs = max_rel = 0.0
    first = None
    for k in common:
        d = np.abs(retuned[k] - commands[k])
        max_abs = max(max_abs, float(d.max()))
        max_rel = max(max_rel, float((d / scale).max()))
        if first is None and not np.array_equal(retuned[k], commands[k]):
            first = k
    if missing:
        notes.append(f"{len(missing)} cycle(s) without a counterpart (e.g. the session stopped between "
                     "a command and its status)")
    return RetuneReport(str(path), len(common), first is None and bool(common), max_abs, max_rel,
                        first, missing, version, k_cycles, notes)
