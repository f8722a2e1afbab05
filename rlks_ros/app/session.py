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

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rich.console import Console
from rich.live import Live
from rich.table import Table
from rlks_msgs.msg import GaitFeatures, TunerStatus
from std_srvs.srv import Trigger

from rlks_ros.app.knowledge import load_or_build
from rlks_ros.app.live import LAYOUT_PATH, LiveView
from rlks_ros.app.session_plot import plot_session
from rlks_ros.bag import read_attachments
from rlks_ros.contract import PHASE_NAMES, prescribed_impedance
from rlks_ros.core.knowledge import knowledge_from_bytes, knowledge_to_bytes
from rlks_ros.interrupts import deferred, install_sigterm, stop_requested
from rlks_ros.knowledge.sources import describe_knowledge
from rlks_ros.modes import PRODUCT_MODE, Use, resolve
from rlks_ros.nodes.knowledge_server import KnowledgeServer
from rlks_ros.nodes.recorder import Recorder, RecorderConfig
from rlks_ros.nodes.tuner import Tuner, TunerNodeConfig
from rlks_ros.rosutil import (
    DISCOVERY,
    FEATURES,
    LATCHED_TOPICS,
    STATUS,
    STREAM_QOS,
    set_discovery,
    start_lifecycle,
)
from sim_nodes.gait_node import GaitSim, GaitSimConfig

__all__ = ["SessionConfig", "SessionResult", "run_session", "bag_path",
           "attached_knowledge", "KNOWLEDGE_ATTACHMENT", "write_session_metadata", "SESSION_TOPICS"]

SESSION_TOPICS = (  # in the order the plant and the tuner publish them per cycle
    ("applied_impedance", "rlks_msgs/msg/ImpedanceCommand"),
    ("gait_features", "rlks_msgs/msg/GaitFeatures"),
    ("impedance_command", "rlks_msgs/msg/ImpedanceCommand"),
    ("tuner_status", "rlks_msgs/msg/TunerStatus"),
)


@dataclass(frozen=True)
class SessionConfig:
    """What ``rlks session`` runs (its options)."""

    target_weight: float = 0.08
    source_weight: float = 0.10
    mode: str = PRODUCT_MODE
    """How the knowledge is used (`tuning.learner.MODES`; default: the product's, chosen on the
    source subject and the validation weight)."""
    alpha0: float = 0.8
    cycles: int = 200
    seed: int = 0
    knowledge: str = ""
    """Knowledge npz, or a source session's MCAP bag; empty: simulate the source subject."""
    knowledge_samples: int = 50
    real_time_factor: float = 0.0
    init_noise: float = 0.1
    namespace: str = ""
    bag: str = ""
    """Bag path, or a name for bags/<name>.mcap; empty: bags/session_<UTC time>.mcap."""
    step: bool = False
    knowledge_timeout: float = 0.2
    safety_band: float = 0.5
    max_step: float = 0.1
    stop_on_success: bool = True
    live: int | None = None
    """Port of the live view (`live.LiveView`, a Foxglove WebSocket server on 127.0.0.1); None: off."""
    picture: bool = True
    """Draw the session's PNG beside the bag at the end (`rlks bag plot` draws it from any bag)."""
    discovery: str = "localhost"
    """ROS discovery range of the session's own context: 'localhost' (only this machine) or
    'subnet' (the network segment; anyone on the same domain can then publish into it)."""

    def __post_init__(self) -> None:
        for name, lo, hi in (("target_weight", 0.05, 0.15), ("source_weight", 0.05, 0.15),
                             ("alpha0", 0.0, 0.999), ("real_time_factor", 0.0, 100.0),
                             ("init_noise", 0.0, 0.5), ("knowledge_timeout", 0.001, 10.0)):
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ValueError(f"{name} = {v!r} is not allowed: use {lo} .. {hi}")
        if self.cycles < 1:
            raise ValueError(f"cycles = {self.cycles!r}: give at least 1")
        resolve(self.mode, "node")  # ValueError naming the modes allowed
        if self.discovery not in DISCOVERY:
            raise ValueError(f"discovery = {self.discovery!r} is not allowed: one of {tuple(DISCOVERY)}")
        if self.namespace and not self.namespace.startswith("/"):
            object.__setattr__(self, "namespace", "/" + self.namespace)


@dataclass
class SessionResult:
    bag: Path
    cycles: int
    """Gait cycles the tuner handled."""
    success: bool
    cycles_to_success: int | None
    final_errors: np.ndarray | None
    """(4, 2) [peak rad, duration s] of the last cycle."""
    wall_s: float
    """Time from the first to the last handled cycle."""
    cycles_per_s: float
    knowledge_version: str
    trials: int
    knowledge_cycles: int
    """Cycles whose update used knowledge."""
    interrupted: bool = False
    message_counts: dict[str, int] = field(default_factory=dict)
    mode: str = ""
    """How the knowledge was used (the tuner's mode)."""
    sim_cpu_ms_per_cycle: float = float("nan")
    """CPU time of one gait cycle in the walker (the plant's share of a cycle)."""
    picture: Path | None = None
    """The session's PNG beside the bag (`session_plot.plot_session`), when drawn."""

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["bag"] = str(self.bag)
        d["final_errors"] = None if self.final_errors is None else self.final_errors.tolist()
        return d


def bag_path(name: str, folder: str | Path = "bags") -> Path:
    """``--bag``: a path (with a folder or the .mcap suffix) as given, else ``bags/<name>.mcap``."""
    if not name:
        name = "session_" + _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    p = Path(name)
    if p.suffix != ".mcap":
        p = p.with_name(p.name + ".mcap")
    return p if (len(p.parts) > 1 or name.endswith(".mcap")) else Path(folder) / p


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


Approver = Callable[[str], "bool | None"]
"""Gets the prompt text, returns True (approve), False (reject) or None (stop the session)."""


def terminal_approver(prompt: str) -> bool | None:
    """Ask at the terminal: y = approve, n = reject, q or end of input = stop."""
    while True:
        try:
            answer = input(prompt + " apply? [y/n/q] ").strip().lower()
        except EOFError:
            return None
        if answer in ("y", "yes"):
            return True
        if answer in ("n", "no"):
            return False
        if answer in ("q", "quit"):
            return None


def _progress_line(st: Any, feats: Any | None) -> str:
    tol = sum(bool(v) for v in st.in_tolerance)
    line = f"cycle {st.cycle:4d} | trial {st.trial:2d}"
    if feats is not None:
        pe = " ".join(f"{np.rad2deg(v):+5.1f}" for v in feats.peak_angle_error)
        de = " ".join(f"{1e3 * v:+4.0f}" for v in feats.duration_error)
        line += f" | peak err [{pe}] deg | dur err [{de}] ms"
    line += (f" | in tol {tol}/4 | alpha {st.alpha:.3f} | knowledge "
             f"{'yes' if st.knowledge_available else 'no'}")
    if st.success:
        line += " | SUCCESS"
    return line


def _progress_table(st: Any, feats: Any | None, cfg: SessionConfig) -> Table:
    """The live progress on a terminal (rich): one row per phase, the run's state in the title."""
    title = (f"cycle {st.cycle} of at most {cfg.cycles} | trial {st.trial} | alpha {st.alpha:.3f} | "
             f"knowledge {'yes' if st.knowledge_available else 'no'}"
             + (" | [bold green]SUCCESS[/]" if st.success else ""))
    table = Table(title=title, title_justify="left")
    for col in ("phase", "peak error (deg)", "duration error (ms)", "in tolerance", "cost"):
        table.add_column(col, justify="right")
    for p, name in enumerate(PHASE_NAMES):
        pe = f"{np.rad2deg(feats.peak_angle_error[p]):+.2f}" if feats is not None else "-"
        de = f"{1e3 * feats.duration_error[p]:+.0f}" if feats is not None else "-"
        ok = "[green]yes[/]" if st.in_tolerance[p] else "[red]no[/]"
        table.add_row(name, pe, de, ok, f"{st.cost[p]:.3f}")
    return table


class _Monitor:
    """Watches tuner_status and gait_features; decides when the session is done."""

    def __init__(self, node: Any, cfg: SessionConfig, out: Callable[[str], None],
                 progress: bool, approver: Approver | None,
                 on_done: Callable[[], None] | None = None) -> None:

        self.node, self.cfg, self.out, self.progress = node, cfg, out, progress
        self.tty = bool(getattr(sys.stdout, "isatty", lambda: False)())
        self._live = (Live(console=Console(), refresh_per_second=8, transient=True)
                      if progress and self.tty and approver is None and out is _write else None)
        self.live_used = self._live is not None
        if self._live is not None:
            self._live.start()
        self.features: dict[int, Any] = {}
        self.handled = 0
        self.knowledge_cycles = 0
        self.trials = 1
        self.success_cycle: int | None = None
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.last_status: Any = None
        self._stop_reason = ""
        self.on_done = on_done
        node.create_subscription(TunerStatus, STATUS, self._on_status, STREAM_QOS)
        node.create_subscription(GaitFeatures, FEATURES, self._on_features, STREAM_QOS)
        self.approver = approver
        self._prompts: queue.Queue[str | None] = queue.Queue()
        self._answers: queue.Queue[bool | None] = queue.Queue()
        if approver is not None:
            self._approve = node.create_client(Trigger, "tuner/approve")  # the tuner's ~/approve
            self._reject = node.create_client(Trigger, "tuner/reject")
            self._thread = threading.Thread(target=self._ask_loop, daemon=True, name="step-prompt")
            self._thread.start()
            node.create_timer(0.05, self._poll_answers)

    def _on_features(self, msg: Any) -> None:
        self.features[int(msg.cycle)] = msg
        for k in [k for k in self.features if k < msg.cycle - 20]:
            del self.features[k]

    @property
    def stop_reason(self) -> str:
        return self._stop_reason

    @stop_reason.setter
    def stop_reason(self, reason: str) -> None:
        if reason and not self._stop_reason:
            self._stop_reason = reason
            if self.on_done is not None:
                self.on_done()

    def _on_status(self, st: Any) -> None:
        if self.done:
            return  # cycles after the stop decision are recorded, not counted
        if st.awaiting_approval:
            if self.approver is not None:
                self._newline()
                self._prompts.put(f"cycle {st.cycle}: {st.message}")
            return
        now = time.monotonic()
        self.first_t = self.first_t if self.first_t is not None else now
        self.last_t = now
        self.handled += 1
        self.knowledge_cycles += bool(st.knowledge_available)
        self.trials = max(self.trials, int(st.trial))
        self.last_status = st
        if st.success and self.success_cycle is None:
            self.success_cycle = int(st.cycle)
        if self.progress:
            line = _progress_line(st, self.features.get(int(st.cycle)))
            if self.approver is not None:  # prompts interleave: one line per cycle
                self.out("\n" + line + "\n")
            elif self._live is not None:
                self._live.update(_progress_table(st, self.features.get(int(st.cycle)), self.cfg))
            elif st.cycle % 10 == 0 or st.success:
                self.out(line + "\n")
        if self.success_cycle is not None and self.cfg.stop_on_success:
            self.stop_reason = "success"
        elif self.handled >= self.cfg.cycles:
            self.stop_reason = "cycle budget spent"

    def _newline(self) -> None:
        if self.progress and self.tty and self._live is None:
            self.out("\n")

    def _ask_loop(self) -> None:
        while True:
            prompt = self._prompts.get()
            if prompt is None:
                return
            self._answers.put(self.approver(prompt))

    def _poll_answers(self) -> None:

        try:
            answer = self._answers.get_nowait()
        except queue.Empty:
            return
        if answer is None:
            self.stop_reason = "stopped by the operator"
            return
        client = self._approve if answer else self._reject
        if not client.service_is_ready():
            self.out("approve/reject service not available\n")
            return
        client.call_async(Trigger.Request())

    def close(self) -> None:
        if self.approver is not None:
            self._prompts.put(None)
        if self._live is not None:
            self._live.stop()
            self._live = None

    @property
    def done(self) -> bool:
        return bool(self.stop_reason)


# --------------------------------------------------------------------------------------------


def _write(text: str) -> None:
    sys.stdout.write(text)
    sys.stdout.flush()


def run_session(cfg: SessionConfig | None = None, *, context: Any = None, domain_id: int | None = None,
                knowledge: Any = None, approver: Approver | None = None,
                out: Callable[[str], None] = _write, progress: bool = True,
                max_wall_s: float | None = None) -> SessionResult:
    """Run a session (module docstring); returns its result and prints a summary via ``out``.

    ``context``: an initialised rclpy Context to use (else a new one, on ``domain_id`` or
    ROS_DOMAIN_ID). ``knowledge``: a KnowledgeSource to serve instead of loading/building one.
    ``approver``: step mode's operator (default: ask at the terminal when ``cfg.step``).
    ``max_wall_s``: stop after this long regardless (tests).
    """

    cfg = cfg or SessionConfig()
    path = bag_path(cfg.bag)
    if cfg.step and approver is None:
        approver = terminal_approver
    prescribed = prescribed_impedance()
    tuner_cfg = TunerNodeConfig(mode=cfg.mode, alpha0=cfg.alpha0, seed=cfg.seed,
                                knowledge_timeout=cfg.knowledge_timeout,
                                safety_band=cfg.safety_band, max_step=cfg.max_step, step_mode=cfg.step,
                                prescribed_impedance=tuple(float(v) for v in prescribed.reshape(-1)))
    coupled = tuner_cfg.uses_model  # the knowledge lives in the tuner (ks-*, model) ...
    use_knowledge = tuner_cfg.spec.uses_knowledge  # ... or in the server (rlks)
    if use_knowledge and knowledge is None:
        src = cfg.knowledge or f"simulation of the source subject ({cfg.source_weight}, " \
                              f"{cfg.knowledge_samples} cycles)"
        out(f"knowledge: loading/building {'the coupled F_s' if coupled else 'Q'} from {src} ...\n")
        t0 = time.monotonic()
        knowledge = load_or_build(cfg.knowledge, cfg.source_weight, cfg.knowledge_samples, cfg.seed,
                                  coupled=coupled)
        out(f"knowledge: {knowledge.fingerprint()} ({describe_knowledge(knowledge)}) in "
            f"{time.monotonic() - t0:.1f} s\n")
    version = knowledge.fingerprint() if use_knowledge else ""
    gait_cfg = GaitSimConfig(body_weight=cfg.target_weight, seed=cfg.seed,
                             real_time_factor=cfg.real_time_factor, init_noise=cfg.init_noise,
                             autostart=False, wait_for_recorder=True)

    own_context = context is None
    if own_context:
        set_discovery(cfg.discovery)
        context = Context()
        # no rclpy signal handlers: Ctrl-C and SIGTERM raise KeyboardInterrupt here, which closes
        # the bag and prints the summary (rclpy's would shut the context down under the nodes)
        rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    restore_sigterm = install_sigterm()
    executor = None
    nodes: list[Any] = []
    kw = {"context": context, "namespace": cfg.namespace or None}
    kw = {k: v for k, v in kw.items() if v is not None}
    recorder = gait = None
    monitor = None
    interrupted = False
    live = None
    try:
        with deferred():  # an interrupt while the nodes are built is raised once they are
            executor = SingleThreadedExecutor(context=context)
            if cfg.live is not None:
                live = LiveView(cfg.live)
                out(f"live view: {live.url} (Foxglove: open connection, Foxglove WebSocket; layout "
                    f"{LAYOUT_PATH.name})\n")
            recorder = Recorder(path, list(SESSION_TOPICS), config=RecorderConfig(
                transient_local_topics=LATCHED_TOPICS), tap=live.log if live is not None else None, **kw)
            nodes.append(recorder)
            executor.add_node(recorder)
            write_session_metadata(recorder, tuner_cfg, knowledge if use_knowledge else None,
                                   namespace=cfg.namespace, config=dataclasses.asdict(cfg),
                                   gait_sim=dataclasses.asdict(gait_cfg))
            if use_knowledge and not coupled:
                server = KnowledgeServer(knowledge=knowledge, **kw)
                nodes.append(server)
                executor.add_node(server)
            tuner = start_lifecycle(Tuner(tuner_cfg, knowledge=knowledge if coupled else None, **kw))
            nodes.append(tuner)
            executor.add_node(tuner)
            gait = GaitSim(gait_cfg, **kw)
            nodes.append(gait)
            mon_node = rclpy.create_node("session_monitor", **kw)
            nodes.append(mon_node)
            monitor = _Monitor(mon_node, cfg, out, progress, approver if cfg.step else None,
                               on_done=gait.stop)
            executor.add_node(mon_node)
            executor.add_node(gait)
            # the plant itself stops at the budget: the monitor sees a cycle's status only after the
            # plant may have taken that cycle's command (the executor's order between nodes is free)
            gait.limit_cycles(cfg.cycles)
            if not use_knowledge:
                what = ", no knowledge"
            elif tuner_cfg.spec.has_learner:
                what = f" (alpha0 {cfg.alpha0}), knowledge {version}"
            else:
                what = f", knowledge {version}"
            out(f"session: target body weight {cfg.target_weight}, mode {cfg.mode}{what}, budget "
                f"{cfg.cycles} cycles, recording to {path}\n")
        # The knowledge server answers get_knowledge_info on the executor: let the tuner see it
        # before the first cycle, so cycle 1 already uses knowledge.
        t_wait = time.monotonic()
        served = use_knowledge and not coupled
        while served and not tuner.knowledge_version and time.monotonic() - t_wait < 3.0:
            executor.spin_once(timeout_sec=0.05)
        with deferred():
            start_lifecycle(gait)  # runs the first cycle once the tuner and the recorder are there
        t_start = time.monotonic()
        while not monitor.done:
            executor.spin_once(timeout_sec=0.1)
            if stop_requested() or not context.ok():
                raise KeyboardInterrupt
            if max_wall_s is not None and time.monotonic() - t_start > max_wall_s:
                monitor.stop_reason = f"wall-time limit {max_wall_s} s"
    except KeyboardInterrupt:
        interrupted = True
        if monitor is not None:
            monitor.stop_reason = "interrupted"
    finally:
        if gait is not None:
            gait.stop()
        if monitor is not None:
            monitor.close()
            if monitor.progress and monitor.tty and not monitor.live_used:
                out("\n")
        # let the recorder take what is still queued
        t_end = time.monotonic() + 0.2
        try:
            while executor is not None and time.monotonic() < t_end:
                executor.spin_once(timeout_sec=0.02)
        except KeyboardInterrupt:
            interrupted = True
        counts = dict(recorder.message_counts) if recorder is not None else {}
        sim_ms = 1e3 * gait.cycle_cpu_s / gait.cycles if gait is not None and gait.cycles else float("nan")
        with deferred():  # a second interrupt does not cut the bag's closing short
            if executor is not None:
                executor.shutdown()
            for node in reversed(nodes):  # the recorder last: it closes the bag
                if executor is not None:
                    executor.remove_node(node)
                node.destroy_node()
        if own_context:
            rclpy.try_shutdown(context=context)
        if live is not None:
            live.close()
        restore_sigterm()

    st = monitor.last_status if monitor else None
    feats = monitor.features.get(int(st.cycle)) if st is not None else None
    final = (np.stack([np.asarray(feats.peak_angle_error), np.asarray(feats.duration_error)], axis=1)
             if feats is not None else None)
    wall = (monitor.last_t - monitor.first_t) if monitor and monitor.first_t is not None else 0.0
    handled = monitor.handled if monitor else 0
    result = SessionResult(
        bag=path, cycles=handled, success=monitor is not None and monitor.success_cycle is not None,
        cycles_to_success=None if not monitor or monitor.success_cycle is None else monitor.success_cycle + 1,
        final_errors=final, wall_s=wall, cycles_per_s=(handled - 1) / wall if wall > 0 else 0.0,
        knowledge_version=version, trials=monitor.trials if monitor else 0,
        knowledge_cycles=monitor.knowledge_cycles if monitor else 0, interrupted=interrupted,
        message_counts=counts, sim_cpu_ms_per_cycle=sim_ms, mode=cfg.mode)
    if handled and cfg.picture:
        try:
            result.picture = plot_session(path)
        except Exception as exc:  # noqa: BLE001 - the bag is the record; a picture is a view of it
            out(f"  (no picture: {type(exc).__name__}: {exc})\n")
    out(format_summary(result, monitor.stop_reason if monitor else "not started"))
    return result


def format_summary(r: SessionResult, reason: str = "") -> str:
    lines = [f"session ended ({reason}): mode {r.mode}, {r.cycles} gait cycles, {r.trials} trial(s), "
             f"{r.cycles_per_s:.1f} cycles/s"]
    if r.success:
        lines.append(f"  success after {r.cycles_to_success} cycles (7 of the last 10 in tolerance)")
    else:
        lines.append("  no success within the run")
    if r.final_errors is not None:
        parts = [f"{ph} {np.rad2deg(e[0]):+.2f} deg {1e3 * e[1]:+.0f} ms"
                 for ph, e in zip(PHASE_NAMES, r.final_errors, strict=True)]
        lines.append("  final errors: " + ", ".join(parts))
    where = {Use.POLICY_INIT: "the initial actors and critics", Use.CONTROL: "every command"}.get(
        resolve(r.mode).spec.use)
    lines.append(f"  knowledge: {r.knowledge_version or 'none'} ("
                 + (f"the coupled F_s in {where}" if where else f"used in {r.knowledge_cycles} cycles") + ")")
    lines.append(f"  bag: {r.bag} ({sum(r.message_counts.values())} messages)")
    if r.picture is not None:
        lines.append(f"  picture: {r.picture}")
    return "\n".join(lines) + "\n"
