"""`rlks bench ros`: the tuner node's features-in to command-out latency as a device sees it (a
stub plant in a process of its own stamps each command as it arrives; the tuner and the knowledge
server spin here, the knowledge fetched from the server and evaluated in the tuner), beside its
reference in the same run (the same round trip with an echo node in the tuner's place), and the
gait cycles per second of a whole session (real_time_factor 0); results to
``<out>/bench_ros.json`` with the session's bag beside it."""

from __future__ import annotations

import datetime as _dt
import io
import json
import multiprocessing
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, TunerStatus

from rlks_ros.app.session import SessionConfig, run_session
from rlks_ros.app.session.monitor import _write
from rlks_ros.contract import FeatureSpec, prescribed_impedance
from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.knowledge import PerAgentKnowledge, SquaredNextStateKnowledge
from rlks_ros.nodes.knowledge_server import KnowledgeServer
from rlks_ros.nodes.tuner import Tuner, TunerNodeConfig
from rlks_ros.rosutil import (
    APPLIED,
    COMMAND,
    FEATURES,
    LATCHED_QOS,
    STATUS,
    STREAM_QOS,
    decode,
    fill_impedance,
    start_lifecycle,
    subscribe_device_topic,
)

__all__ = ["measure_latency", "measure_loopback", "bench_ros", "PERIOD_S"]

PERIOD_S = 0.1
"""The stub plant's cycle period (s): the next features 0.1 s after the last ones (a gait cycle is
about 1 s; the shorter period keeps 1000 cycles near 2 minutes)."""


def _synthetic_knowledge(seed: int = 0) -> Any:
    rng = np.random.default_rng(seed)
    sources = []
    for p in range(4):
        w = np.hstack([0.8 * np.eye(2), 0.2 * rng.standard_normal((2, 3)), np.zeros((2, 1))])
        sources.append(SquaredNextStateKnowledge(LinearDynamics(w, 2, 3), meta={"phase": p}))
    return PerAgentKnowledge(sources, meta={"source": "synthetic", "seed": seed})


def measure_latency(cycles: int = 1000, warmup: int = 50, seed: int = 0, context: Any = None,
                    domain_id: int | None = None, knowledge: Any = None,
                    alpha0: float = 0.8, learner: str = "fixed", mode: str = "rlks",
                    period_s: float = PERIOD_S) -> dict[str, Any]:
    """Features-in to command-out latency of the tuner node: a stub plant in a process of its own
    publishes gait_features (small random errors, never failing) every ``period_s`` and stamps each
    cycle's command as it arrives (`_round_trips`); the knowledge comes from the server (fetched once,
    evaluated in the tuner; ``alpha0`` 0: the naive tuner, no knowledge; ``learner``: the tuner's
    learner settings, fixed or paper). ``mode`` "model": the product's tuner (the person's loop) on a
    coupled F_s, ``knowledge``."""

    if mode not in ("rlks", "model"):
        raise ValueError(f"measure_latency: mode = {mode!r} is not allowed: 'rlks' (alpha0 0: naive) "
                         "or 'model'")

    def tuner(context: Any) -> tuple[list[Any], Callable[[], bool]]:
        coupled = mode == "model"
        if coupled and knowledge is None:
            raise ValueError("measure_latency: mode 'model' needs the coupled F_s (knowledge=...)")
        server = KnowledgeServer(knowledge=None if coupled else knowledge or _synthetic_knowledge(seed),
                                 coupled=knowledge if coupled else None, context=context,
                                 node_name="bench_knowledge")
        cfg = (TunerNodeConfig(mode="model", seed=seed, knowledge_timeout=1.0) if coupled else
               TunerNodeConfig(mode="rlks", person=False, learner=learner, alpha0=alpha0, seed=seed,
                               knowledge_timeout=1.0))
        node = start_lifecycle(Tuner(cfg, context=context, node_name="bench_tuner"))
        if coupled:
            return [server, node], lambda: node.loop is not None
        return [server, node], lambda: alpha0 == 0 or bool(node.knowledge_version)

    return _round_trips(tuner, cycles, warmup, seed, context, domain_id, period_s)


def measure_loopback(cycles: int = 1000, warmup: int = 50, seed: int = 0, context: Any = None,
                     domain_id: int | None = None, period_s: float = PERIOD_S) -> dict[str, Any]:
    """The reference for :func:`measure_latency`, through the same executor, DDS and stub plant:
    the tuner replaced by an echo node that decodes each gait_features message (subscribed as the
    tuner subscribes a device topic) and publishes an impedance_command of the same size at once."""

    def echo(context: Any) -> tuple[list[Any], Callable[[], bool]]:
        node = rclpy.create_node("bench_echo", context=context)
        pub = node.create_publisher(ImpedanceCommand, COMMAND, STREAM_QOS)
        imp = prescribed_impedance()

        def on_features(data: bytes) -> None:
            msg = fill_impedance(ImpedanceCommand(), imp)
            msg.cycle = int(decode(data, GaitFeatures).cycle)
            pub.publish(msg)

        subscribe_device_topic(node, GaitFeatures, FEATURES, on_features)
        return [node], lambda: True

    return _round_trips(echo, cycles, warmup, seed, context, domain_id, period_s)


def _round_trips(responder: Callable[[Any], tuple[list[Any], Callable[[], bool]]], cycles: int,
                 warmup: int, seed: int, context: Any, domain_id: int | None,
                 period_s: float = PERIOD_S) -> dict[str, Any]:
    """A stub plant's gait_features out to the responder's impedance_command back, ``cycles`` times
    after ``warmup``. The stub plant is a process of its own, as a device is: it stamps the command
    when it arrives there, whatever the responder does after sending it (a learner that acts first
    learns then), and sends the next cycle's features ``period_s`` after the last ones (a gait
    cycle, shortened; every responder is paced alike). The responder's nodes
    (``responder(context)``, with a ``ready()`` to wait for) spin on one SingleThreadedExecutor here."""
    own = context is None
    if own:
        context = Context()
        rclpy.init(context=context, domain_id=domain_id)
    domain = context.get_domain_id()
    ex = SingleThreadedExecutor(context=context)
    mp = multiprocessing.get_context("spawn")
    ours, theirs = mp.Pipe()
    plant = mp.Process(target=_stub_plant, args=(theirs, domain, cycles + warmup, seed, period_s),
                       name="bench_plant", daemon=True)
    nodes: list[Any] = []
    result: dict[str, Any] | None = None
    try:
        nodes, ready = responder(context)
        for n in nodes:
            ex.add_node(n)
        plant.start()
        t0 = time.monotonic()
        while not (ready() and ours.poll()) and time.monotonic() - t0 < 30.0:
            ex.spin_once(timeout_sec=0.02)
        up = ours.recv() if ours.poll() else None
        if up != "up":
            raise RuntimeError(f"bench ros: the stub plant did not start ({up!r})")
        ours.send("go")
        deadline = time.monotonic() + 60.0 + (cycles + warmup) * (period_s + 0.5)
        while not ours.poll() and time.monotonic() < deadline and plant.is_alive():
            ex.spin_once(timeout_sec=0.02)
        if ours.poll():
            result = ours.recv()
    finally:
        ex.shutdown()
        for n in nodes:
            n.destroy_node()
        if own:
            rclpy.try_shutdown(context=context)
        if plant.pid is not None:  # started
            plant.join(timeout=10.0)
            if plant.is_alive():
                plant.kill()
    if not isinstance(result, dict):
        raise RuntimeError(f"bench ros: the stub plant sent no latencies ({result!r})")
    lat = np.asarray(result["latencies"][warmup:]) * 1e3
    k_used = result["used"][warmup:]
    return {
        "cycles": int(lat.size),
        "median_ms": float(np.median(lat)) if lat.size else float("nan"),
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
        "max_ms": float(lat.max()) if lat.size else float("nan"),
        "mean_ms": float(lat.mean()) if lat.size else float("nan"),
        "knowledge_used_fraction": float(np.mean(k_used)) if k_used else 0.0,
        "period_s": period_s,
        "lost": int(result["lost"]),
    }


def _stub_plant(conn: Any, domain: int, n: int, seed: int, period_s: float) -> None:
    """The stub plant's process (`_round_trips`): the device's impedance once, then per cycle the
    features, the time until that cycle's command arrives, and whether its status says the
    knowledge was in use; the latencies go back through ``conn``."""
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    ex = SingleThreadedExecutor(context=context)
    node = rclpy.create_node("bench_plant", context=context)
    ex.add_node(node)
    try:
        fpub = node.create_publisher(GaitFeatures, FEATURES, LATCHED_QOS)
        apub = node.create_publisher(ImpedanceCommand, APPLIED, LATCHED_QOS)
        arrived: dict[int, float] = {}
        used: dict[int, bool] = {}
        node.create_subscription(ImpedanceCommand, COMMAND,
                                 lambda m: arrived.setdefault(int(m.cycle), time.perf_counter()), STREAM_QOS)
        node.create_subscription(TunerStatus, STATUS,
                                 lambda st: used.setdefault(int(st.cycle), bool(st.knowledge_available)),
                                 STREAM_QOS)
        applied = fill_impedance(ImpedanceCommand(), prescribed_impedance())
        apub.publish(applied)
        t0 = time.monotonic()
        while fpub.get_subscription_count() == 0 and time.monotonic() - t0 < 20.0:
            ex.spin_once(timeout_sec=0.02)  # the responder's subscription discovered
        conn.send("up")
        while not conn.poll():
            ex.spin_once(timeout_sec=0.02)
        conn.recv()
        rng = np.random.default_rng(seed)
        bounds = FeatureSpec().failure_bounds
        latencies, lost = [], 0
        for k in range(n):
            msg = GaitFeatures()
            msg.cycle = k
            err = rng.uniform(-0.4, 0.4, size=(4, 2)) * bounds
            msg.peak_angle_error = [float(v) for v in err[:, 0]]
            msg.duration_error = [float(v) for v in err[:, 1]]
            msg.peak_angle = [0.2, 0.1, 1.0, 0.1]
            msg.duration = [0.12, 0.43, 0.16, 0.29]
            msg.body_weight = 0.08
            t_sent = time.perf_counter()
            fpub.publish(msg)
            while k not in arrived and time.perf_counter() - t_sent < 5.0:
                ex.spin_once(timeout_sec=0.05)  # wakes as the command arrives
            if k in arrived:
                latencies.append(arrived[k] - t_sent)
            else:
                lost += 1
            statuses = node.count_publishers(STATUS) > 0  # a tuner's (the echo sends none)
            while True:  # the rest of the period, and the cycle's status before the next cycle
                waited = time.perf_counter() - t_sent
                if waited >= 5.0 or (waited >= period_s and (k not in arrived or k in used or not statuses)):
                    break
                ex.spin_once(timeout_sec=min(0.05, max(0.001, period_s - waited)))
        conn.send({"latencies": latencies, "used": [used.get(k, False) for k in range(n)], "lost": lost})
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def bench_ros(out_dir: str | Path = "out/bench", latency_cycles: int = 1000, session_cycles: int = 100,
              seed: int = 0, out: Callable[[str], None] = _write,
              period_s: float = PERIOD_S) -> dict[str, Any]:
    """``rlks bench ros``: latency (:func:`measure_latency`) and a whole session's gait cycles per
    second at real_time_factor 0 (knowledge built by simulation, not counted); writes
    ``<out_dir>/bench_ros.json``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    out(f"loopback: {latency_cycles} cycles, stub plant, an echo node in the tuner's place ...\n")
    loop = measure_loopback(latency_cycles, seed=seed, period_s=period_s)
    out(f"  median {loop['median_ms']:.3f} ms, p99 {loop['p99_ms']:.3f} ms, max {loop['max_ms']:.3f} ms\n")
    out(f"latency: {latency_cycles} cycles, stub plant, knowledge server present ...\n")
    lat = measure_latency(latency_cycles, seed=seed, period_s=period_s)
    out(f"  median {lat['median_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms, max {lat['max_ms']:.3f} ms "
        f"(knowledge used in {lat['knowledge_used_fraction']:.0%} of the cycles); p99 "
        f"{lat['p99_ms'] / loop['p99_ms']:.1f} x the loopback's\n")
    naive = measure_latency(latency_cycles, seed=seed, alpha0=0.0, period_s=period_s)
    out(f"  naive tuner (no knowledge query): median {naive['median_ms']:.3f} ms, p99 "
        f"{naive['p99_ms']:.3f} ms\n")
    from rlks_ros.app.knowledge import build_source_knowledge  # noqa: PLC0415 - simulates the source

    product = measure_latency(latency_cycles, seed=seed, mode="model",
                              knowledge=build_source_knowledge(0.10, 50, seed, coupled=True),
                              period_s=period_s)
    out(f"  the product's tuner (mode model, the person's loop, F_s from the server): median "
        f"{product['median_ms']:.3f} ms, p99 {product['p99_ms']:.3f} ms, max {product['max_ms']:.3f} ms; "
        f"p99 {product['p99_ms'] / loop['p99_ms']:.1f} x the loopback's\n")
    paper = {}
    for name, a0 in (("knowledge", 0.8), ("naive", 0.0)):
        paper[name] = measure_latency(latency_cycles, seed=seed, alpha0=a0, learner="paper",
                                      period_s=period_s)
        out(f"  paper learner ({name}; no replay): median {paper[name]['median_ms']:.3f} ms, p99 "
            f"{paper[name]['p99_ms']:.3f} ms, max {paper[name]['max_ms']:.3f} ms\n")
    out(f"session: {session_cycles} cycles, real_time_factor 0 ...\n")
    sink = io.StringIO()
    res = run_session(SessionConfig(cycles=session_cycles, seed=seed, stop_on_success=False,
                                    bag=str(out_dir / "bench_session.mcap")),
                      out=sink.write, progress=False)
    sess = {"cycles": res.cycles, "wall_s": res.wall_s, "cycles_per_s": res.cycles_per_s,
            "trials": res.trials, "knowledge_cycles": res.knowledge_cycles, "bag": str(res.bag),
            "sim_cpu_ms_per_cycle": res.sim_cpu_ms_per_cycle}
    out(f"  {res.cycles} cycles in {res.wall_s:.2f} s: {res.cycles_per_s:.1f} gait cycles/s "
        f"({res.trials} trial(s); the walker takes {res.sim_cpu_ms_per_cycle:.1f} ms CPU per cycle)\n")
    result = {
        "latency": lat, "loopback": loop, "latency_p99_ratio_to_loopback": lat["p99_ms"] / loop["p99_ms"],
        "latency_model": product,
        "latency_model_p99_ratio_to_loopback": product["p99_ms"] / loop["p99_ms"],
        "latency_naive": naive, "latency_paper_learner": paper["knowledge"],
        "latency_paper_learner_naive": paper["naive"], "session": sess,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform()},
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
    path = out_dir / "bench_ros.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    out(f"written: {path}\n")
    return result
