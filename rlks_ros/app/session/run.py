"""`run_session`: every node of a session in one process on one SingleThreadedExecutor."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.signals import SignalHandlerOptions

from rlks_ros.app.knowledge import load_or_build
from rlks_ros.app.live import LAYOUT_PATH, LiveView
from rlks_ros.app.session_plot import plot_session
from rlks_ros.contract import KNEE_STREAM, PHASE_NAMES, prescribed_impedance
from rlks_ros.interrupts import deferred, install_sigterm, stop_requested
from rlks_ros.knowledge.sources import describe_knowledge
from rlks_ros.modes import Use, resolve
from rlks_ros.nodes.gait_cycles import GaitCycleConfig, GaitCycles
from rlks_ros.nodes.knowledge_server import KnowledgeServer
from rlks_ros.nodes.recorder import Recorder, RecorderConfig
from rlks_ros.nodes.tuner import Tuner, TunerNodeConfig
from rlks_ros.nodes.tuner_params import format_impedance
from rlks_ros.rosutil import (
    LATCHED_TOPICS,
    estimate_of,
    set_discovery,
    start_lifecycle,
)
from sim_nodes.gait_node import GaitSim, GaitSimConfig

from .bagmeta import SESSION_TOPICS, STREAM_TOPICS, write_session_metadata
from .config import SessionConfig, SessionResult, bag_path
from .monitor import Approver, _Monitor, _write, terminal_approver

SPENT_GRACE_S = 5.0
"""How long a session waits for the last statuses once the plant has walked its budget (s)."""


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
                                person=cfg.person,
                                prescribed_impedance=tuple(float(v) for v in prescribed.reshape(-1)))
    coupled = tuner_cfg.uses_model  # the knowledge lives in the tuner (ks-*, model) ...
    use_knowledge = tuner_cfg.spec.uses_knowledge  # ... or in the server (rlks)
    if use_knowledge and knowledge is None:
        src = cfg.knowledge or f"simulation of the source subject ({cfg.source_weight}, " \
                              f"{cfg.knowledge_samples} cycles" \
                              + (f", variability {cfg.variability:g})" if cfg.variability else ")")
        out(f"knowledge: loading/building {'the coupled F_s' if coupled else 'Q'} from {src} ...\n")
        t0 = time.monotonic()
        knowledge = load_or_build(cfg.knowledge, cfg.source_weight, cfg.knowledge_samples, cfg.seed,
                                  coupled=coupled, variability=cfg.variability)
        out(f"knowledge: {knowledge.fingerprint()} ({describe_knowledge(knowledge)}) in "
            f"{time.monotonic() - t0:.1f} s\n")
    version = knowledge.fingerprint() if use_knowledge else ""
    gait_cfg = GaitSimConfig(body_weight=cfg.target_weight, seed=cfg.seed,
                             real_time_factor=cfg.real_time_factor, init_noise=cfg.init_noise,
                             variability=cfg.variability, stream=cfg.stream, features=not cfg.stream,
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
    recorder = gait = tuner = None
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
            topics = list(SESSION_TOPICS) + (list(STREAM_TOPICS) if cfg.stream else [])
            recorder = Recorder(path, topics, config=RecorderConfig(
                transient_local_topics=LATCHED_TOPICS, qos_depth=KNEE_STREAM.depth),
                tap=live.log if live is not None else None, **kw)
            nodes.append(recorder)
            executor.add_node(recorder)
            write_session_metadata(recorder, tuner_cfg, knowledge if use_knowledge else None,
                                   namespace=cfg.namespace, config=dataclasses.asdict(cfg),
                                   gait_sim=dataclasses.asdict(gait_cfg))
            if use_knowledge:  # every knowledge mode takes its knowledge from the server
                server = KnowledgeServer(knowledge=None if coupled else knowledge,
                                         coupled=knowledge if coupled else None, **kw)
                nodes.append(server)
                executor.add_node(server)
            tuner = start_lifecycle(Tuner(tuner_cfg, **kw))
            nodes.append(tuner)
            executor.add_node(tuner)
            gait = GaitSim(gait_cfg, **kw)
            nodes.append(gait)
            if cfg.stream:  # the subject's weight is the plant's: configure it first
                if gait.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                    raise RuntimeError("gait_sim: configure failed (see its log)")
                cycles_node = start_lifecycle(GaitCycles(GaitCycleConfig(
                    weight_n=gait.plant.weight_n, body_weight=cfg.target_weight), **kw))
                nodes.append(cycles_node)
                executor.add_node(cycles_node)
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
        # The knowledge server answers on the executor: let the tuner have its knowledge before the
        # first cycle (the coupled F_s, or the version of Q' so that cycle 1 already uses it).
        t_wait = time.monotonic()
        while use_knowledge and not tuner.knowledge_version and time.monotonic() - t_wait < 3.0:
            executor.spin_once(timeout_sec=0.05)
        # ... and let its status reach the monitor and the recorder from the first cycle on (the gait
        # sim sees them in the graph; whether the tuner's publisher has matched both, only it knows)
        t_wait = time.monotonic()
        while tuner.status_readers < 2 and time.monotonic() - t_wait < 3.0:
            executor.spin_once(timeout_sec=0.05)
        with deferred():  # runs the first cycle once the tuner and the recorder are there
            if not cfg.stream:
                start_lifecycle(gait)
            elif gait.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                raise RuntimeError("gait_sim: activate failed (see its log)")
        t_start, t_spent = time.monotonic(), None
        while not monitor.done:
            executor.spin_once(timeout_sec=0.1)
            if stop_requested() or not context.ok():
                raise KeyboardInterrupt
            if max_wall_s is not None and time.monotonic() - t_start > max_wall_s:
                monitor.stop_reason = f"wall-time limit {max_wall_s} s"
            if gait.spent:
                # the plant has walked the budget, cycles walked on without a command included (a
                # stream the gait-cycle node could not keep up with): what is still coming comes
                # within the grace, and nothing more after it
                t_spent = t_spent if t_spent is not None else time.monotonic()
                if time.monotonic() - t_spent > SPENT_GRACE_S:
                    monitor.stop_reason = (f"the plant walked its budget of {gait.cycles} cycles, "
                                           f"{len(gait.walked_on)} of them without a command")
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
        # let the recorder take what is still queued: until it has taken nothing for 0.2 s (a
        # stream's samples can queue ahead of the last command), at most 3 s
        t_stop, t_idle, seen = time.monotonic() + 3.0, time.monotonic() + 0.2, -1
        try:
            while executor is not None and time.monotonic() < min(t_stop, t_idle):
                executor.spin_once(timeout_sec=0.02)
                taken = sum(recorder.message_counts.values()) if recorder is not None else 0
                if taken != seen:
                    seen, t_idle = taken, time.monotonic() + 0.2
        except KeyboardInterrupt:
            interrupted = True
        counts = dict(recorder.message_counts) if recorder is not None else {}
        loop = tuner.loop if tuner is not None else None
        leave = (loop.leave() if loop is not None and cfg.person and loop.current is not None
                 and (monitor is None or monitor.success_cycle is None) else None)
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
        message_counts=counts, sim_cpu_ms_per_cycle=sim_ms, mode=cfg.mode,
        walked_on=list(gait.walked_on) if gait is not None else [],
        sources=list(monitor.sources) if monitor else [],
        success_rule=tuner_cfg.loop_config().success_rule,
        final_estimate=estimate_of(st) if st is not None else None, leave_impedance=leave)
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
        lines.append(f"  success after {r.cycles_to_success} cycles ({r.success_rule})")
    else:
        lines.append("  no success within the run")
        if r.leave_impedance is not None:
            lines.append("  no impedance was confirmed: leave the device at the one it started at: "
                         + format_impedance(r.leave_impedance))
    if r.final_errors is not None:
        parts = [f"{ph} {np.rad2deg(e[0]):+.2f} deg {1e3 * e[1]:+.0f} ms"
                 for ph, e in zip(PHASE_NAMES, r.final_errors, strict=True)]
        lines.append("  final errors: " + ", ".join(parts))
    if r.final_estimate is not None:
        mean, se, n = r.final_estimate
        parts = [f"{ph} {m[0]:+.2f}+-{s[0]:.2f} deg {m[1]:+.0f}+-{s[1]:.0f} ms"
                 for ph, m, s in zip(PHASE_NAMES, mean, se, strict=True)]
        lines.append(f"  mean gait over the last {n} cycles at the final impedance (+- SE): "
                     + ", ".join(parts))
    where = {Use.POLICY_INIT: "the initial actors and critics", Use.CONTROL: "every command"}.get(
        resolve(r.mode).spec.use)
    lines.append(f"  knowledge: {r.knowledge_version or 'none'} ("
                 + (f"the coupled F_s in {where}" if where else f"used in {r.knowledge_cycles} cycles") + ")")
    if r.sources:
        lines.append("  source planned with: " + ", then ".join(
            f"{name} from cycle {cycle}" for cycle, name in r.sources))
    lines.append(f"  bag: {r.bag} ({sum(r.message_counts.values())} messages)")
    if r.picture is not None:
        lines.append(f"  picture: {r.picture}")
    return "\n".join(lines) + "\n"
