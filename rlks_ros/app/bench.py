"""`rlks bench ...`: speed and sample-efficiency benchmarks, written to files."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from rlks_ros.contract import prescribed_impedance
from rlks_ros.experiments import cartpole as cp
from rlks_ros.experiments.common import (
    Timer,
    console,
    out_console,
    run_jobs,
    save_results,
    summary_rows,
)
from rlks_ros.experiments.engine import default_workers
from rlks_ros.experiments.runner import median_ratio, quick_cartpole
from rlks_ros.knowledge.prosthesis import fit_coupled_model, fit_phase_knowledge
from rlks_ros.modes import names, resolve
from rlks_ros.tasks.prosthesis import collect_source_samples
from rlks_ros.tuning.learner import TunerConfig, mode_config
from rlks_ros.tuning.loop import FeatureSample, LoopConfig, PersonConfig, TuningLoop
from rlks_ros.tuning.task import assess
from sim_nodes.cartpole import ContinuousCartPoleEnv
from sim_nodes.prosthesis.plant import GaitPlant
from sim_nodes.prosthesis.sensitivity import benchmark_speed, sensitivity_report, solver_check
from sim_nodes.prosthesis.stream import stream_match

__all__ = ["bench_cartpole", "agent_step_time", "tuner_step_times", "bench_steps", "bench_stream",
           "STEP_MODES"]


STEP_MODES = ("naive", "rlks", "ks-init", "ks-guided", "ks-init+guided", "model", "ks-init+guided+guard",
              "model+guard")
"""The cart-pole agents whose step is timed."""


QUICK_FIT_EPOCHS = 20
"""ks-init's and qinit's fit epochs in a smoke test's (``quick``) step timings: a step's time does
not depend on how well the start was fitted, and the fits (2-3 s each) would be most of its time."""


def agent_step_time(mode: str, steps: int = 5000, seed: int = 0, fit_epochs: int | None = None) -> float:
    """Mean wall time (us) of one agent step, act + learn, on the cart-pole, for one mode's agent as
    the experiment builds it (`cartpole.make_agent`); the plant's own step is excluded.

    The knowledge is kept active on every step: alpha_i is held at alpha_0 (trials are not
    counted), so RL-KS includes an N = 100 model rollout per step and ks-guided its guide term.
    ``fit_epochs``: the start's fits (ks-init, qinit) with that many epochs (default the
    experiment's)."""
    cfg = cp.CartPoleConfig()
    if fit_epochs is not None:
        cfg = replace(cfg, init_epochs=fit_epochs, qinit_epochs=fit_epochs)
    m = resolve(mode, "cartpole")
    agent, _, _, _ = cp.make_agent(m.spec.name, 0.8 if m.spec.alpha_sweep else None, m.guard, cfg, seed,
                                   np.random.default_rng(seed))
    env = ContinuousCartPoleEnv(0.5)
    x, _ = env.reset(seed=seed)
    u = agent.start(x[None])
    spent, n = 0.0, 0
    while n < steps:
        x_next, r, term, trunc, _ = env.step(u[0])
        t0 = time.perf_counter()
        u_next = agent.step(x[None], u, np.array([-r]), x_next[None], np.array([term]))
        spent += time.perf_counter() - t0
        n += 1
        x, u = x_next, u_next
        if term or trunc:
            x, _ = env.reset()
            u = agent.start(x[None])
    return 1e6 * spent / n


def agent_step_times(steps: int, seed: int = 0, fit_epochs: int | None = None) -> dict[str, float]:
    """`agent_step_time` of every mode in `STEP_MODES` (RL-KS, 25 x slower, over a quarter of the steps)."""
    return {m: agent_step_time(m, steps // 4 if m == "rlks" else steps, seed, fit_epochs) for m in STEP_MODES}


def _ratios_to_naive(values: dict[str, float]) -> dict[str, float]:
    return {m: v / values["naive"] for m, v in values.items()}


def tuner_step_times(cycles: int = 40, seed: int = 0, modes: tuple[str, ...] | None = None,
                     fit_epochs: int | None = None) -> tuple[dict[str, float], dict[str, float]]:
    """Median wall times (ms) per prosthesis mode (default: the node's modes and ks-init+guard), on
    features recorded from the simulated subject (0.08) at random impedances: one tuning-loop step
    (features in, command out, and the learner's update), and of it the decision alone (the command
    out; a learner that acts first updates after it); ``fit_epochs`` as in `agent_step_time`."""
    base = TunerConfig() if fit_epochs is None else TunerConfig(init_epochs=fit_epochs)

    P = prescribed_impedance()
    X, U, Xn = collect_source_samples(0.10, 50, seed)
    per_phase = fit_phase_knowledge(X, U, Xn)
    coupled = fit_coupled_model(X, U, Xn)
    plant = GaitPlant(0.08)
    rng = np.random.default_rng(seed)
    samples = []
    while len(samples) < cycles:
        c = plant.run(P * (1 + rng.uniform(-0.1, 0.1, P.shape)))
        if not assess(c.errors, c.fell, c.reason, plant.spec).failed:
            samples.append(FeatureSample(len(samples), np.asarray(c.errors), False, ""))
    out, decisions = {}, {}
    for mode in modes or (*names("node"), "ks-init+guard"):
        m = resolve(mode, "prosthesis")
        cfg = LoopConfig(learner=mode_config(base, m.spec), seed=seed, guard=m.guard,
                         fallback=mode_config(TunerConfig(), "naive") if m.guard else None)
        loop = TuningLoop(P, cfg, uses_knowledge=m.spec.query is not None,
                          model=coupled if m.spec.coupled else None)
        loop.warm_up()
        loop.set_initial(P)
        times, decided = [], []
        for smp in samples:
            t0 = time.perf_counter()
            loop.handle(smp, per_phase if m.spec.query is not None else None)
            t1 = time.perf_counter()
            loop.learn()
            times.append(time.perf_counter() - t0)
            decided.append(t1 - t0)
        out[mode] = 1e3 * float(np.median(times[1:]))
        decisions[mode] = 1e3 * float(np.median(decided[1:]))
    return out, decisions


def product_decision_times(cycles: int = 100, seed: int = 0,
                           source_cycles: int | None = None) -> dict[str, float]:
    """The product's loop decision in process (mode `model`, the person's loop, F_s built as the
    session builds its default, from ``source_cycles`` source cycles, default the session's): one
    `TuningLoop.handle` per gait cycle of a typical subject (0.08, variability 1) that walks the
    commands; median, p99 and max (ms) over ``cycles`` decisions, the plant's time not counted
    (decisions that hold the impedance and those that step both count)."""
    from rlks_ros.app.knowledge import default_coupled  # noqa: PLC0415

    P = prescribed_impedance()
    coupled = default_coupled(seed, source_cycles).model
    loop = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), "model"), person=PersonConfig()),
                      model=coupled)
    plant = GaitPlant(0.08, P, variability=1.0, seed=seed)
    loop.warm_up()  # as the tuner node does
    loop.set_initial(P)
    times, command = [], P
    for k in range(cycles):
        c = plant.run(command)
        sample = FeatureSample(k, np.asarray(c.errors), bool(c.fell), c.reason)
        t0 = time.perf_counter()
        command = loop.handle(sample).command
        times.append(time.perf_counter() - t0)
    ms = 1e3 * np.asarray(times[1:])
    return {"cycles": int(ms.size), "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max())}


def bench_cartpole(runs: int, seed: int, targets: list[float], out: Path, workers: int | None,
                   quick: bool = False) -> dict[str, Any]:
    """Sweep naive and RL-KS over the targets and write `bench_cartpole.json` in `out`."""
    cfg = quick_cartpole(cp.CartPoleConfig()) if quick else cp.CartPoleConfig()
    if quick:
        runs, targets = min(runs, 2), targets[:2]
    workers = workers or default_workers()
    timer = Timer()
    jobs = cp.build_jobs(["naive", "rlks"], [0.5, 0.8], targets, runs, seed, cfg)
    records = run_jobs(cp.run_one, jobs, workers, "bench: cart-pole sweep")
    sweep_s = timer.seconds()
    rows = summary_rows(records, "cartpole")
    per_target = []
    for t in targets:
        entry: dict[str, Any] = {"target": t}
        for r in rows:
            if r["target"] == t:
                key = r["method"] if r["method"] != "rlks" else f"rlks_{r['alpha0']:g}"
                entry[f"success_rate_{key}"] = r["success"].value
        for a in (0.5, 0.8):
            entry[f"ratio_rlks_{a:g}_to_naive_median"] = median_ratio(records, "rlks", a, t)
        per_target.append(entry)
    step_n = 2000 if quick else 20000
    result = {
        "benchmark": "cartpole", "runs": runs, "seed": seed, "targets": targets, "workers": workers,
        "quick": quick, "per_target": per_target, "sweep_wall_time_s": sweep_s,
        "agent_step_us": agent_step_times(step_n, seed, QUICK_FIT_EPOCHS if quick else None),
        "mean_step_us_in_sweep": float(np.mean([r["step_time_us"] for r in records])),
    }
    out.mkdir(parents=True, exist_ok=True)
    save_results(records, out, name="bench_cartpole_runs.json")
    path = out / "bench_cartpole.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    console.print_json(json.dumps(result))
    console.print(f"benchmark written: {path}")
    return result


def bench_steps(out: Path, seed: int = 0, quick: bool = False) -> dict[str, Any]:
    """`rlks bench steps`: the per-mode step times alone (cart-pole agent step, prosthesis loop
    decision), merged into `bench_cartpole.json` and `bench_gait.json` in `out` (the other fields
    of those files are kept)."""
    out.mkdir(parents=True, exist_ok=True)
    step_n = 2000 if quick else 20000
    fit_epochs = QUICK_FIT_EPOCHS if quick else None
    agent = agent_step_times(step_n, seed, fit_epochs)
    tuner, decided = tuner_step_times(12 if quick else 40, seed, fit_epochs=fit_epochs)
    for name, key, values in (("bench_cartpole.json", "agent_step_us", agent),
                              ("bench_gait.json", "tuner_step_ms", tuner)):
        path = out / name
        data = json.loads(path.read_text()) if path.exists() else {}
        data[key] = values
        data[key + "_ratio_to_naive"] = _ratios_to_naive(values)
        if key == "tuner_step_ms":
            data["tuner_decision_ms"] = decided
        path.write_text(json.dumps(data, indent=2) + "\n")
    result = {"agent_step_us": agent, "tuner_step_ms": tuner, "tuner_decision_ms": decided}
    console.print_json(json.dumps(result))
    console.print(f"benchmark written: {out}")
    return result


def bench_stream(out: Path, cycles: int = 200) -> list[dict[str, Any]]:
    """`rlks bench stream`: `sim_nodes.prosthesis.stream.stream_match`, written to
    `stream_match.json` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    rows = stream_match(cycles=cycles)
    (out / "stream_match.json").write_text(json.dumps({"cycles": cycles, "variability": 1.0,
                                                       "entries": rows}, indent=1) + "\n")
    table = Table(title=f"The stream's features against the walker's own ({cycles} cycles each)")
    for col in ("body weight", "rate Hz", "phase", "cut", "compared", "marked", "unmatched", "worst deg",
                "worst ms"):
        table.add_column(col)
    for e in rows:
        table.add_row(f"{e['body_weight']:g}", f"{e['rate_hz']:g}", e["phase"], str(e["cycles_cut"]),
                      str(e["compared"]), str(e["marked"]), str(e["unmatched"]), f"{e['worst_peak_deg']:.4f}",
                      f"{e['worst_duration_ms']:.2f}")
    out_console.print(table)
    console.print(f"written: {out / 'stream_match.json'}")
    return rows


def bench_gait(out: Path, cycles: int = 60, sensitivity: bool = False, quick: bool = False,
               solver: bool = False) -> dict[str, Any]:
    """`rlks bench gait`: gait cycles per second in DIRECT mode against the same cycles' bare Bullet
    calls in the same run (`benchmark_speed`) and, optionally, the plant's sensitivity report (every
    phase's features against its own K, B, theta_e at +-20 %). ``quick``: a smoke test's size (one
    timed pass each, the decisions of two modes over 3 cycles). ``solver``: `solver_check` (fewer
    solver iterations against the plant's), into the same file."""
    out.mkdir(parents=True, exist_ok=True)
    speed = benchmark_speed(n_cycles=cycles, repeats=1 if quick else 3)
    tuner, decided = (tuner_step_times(cycles=3, seed=0, modes=("naive", "model")) if quick
                      else tuner_step_times(seed=0))
    product = (product_decision_times(cycles=10, source_cycles=20) if quick
               else product_decision_times(cycles=200))
    console.print(f"the product's loop decision (model, the person's loop): median "
                  f"{product['median_ms']:.3f} ms, p99 {product['p99_ms']:.3f} ms over {product['cycles']} "
                  "cycles")
    doc = {**speed, "tuner_step_ms": tuner, "tuner_step_ms_ratio_to_naive": _ratios_to_naive(tuner),
           "tuner_decision_ms": decided, "product_decision_ms": product}
    if solver:
        doc["solver_check"] = (solver_check(iterations=(10,), body_weights=(0.10,), random_starts=1,
                                            n_cycles=1) if quick else solver_check())
        for n, row in doc["solver_check"]["iterations"].items():
            console.print(f"{n} solver iterations: features move up to {row['max_peak_deg']:.4f} deg and "
                          f"{row['max_duration_ms']:.2f} ms over {doc['solver_check']['cases']} cases; "
                          f"{row['time_ratio']:.2f} x the time")
    (out / "bench_gait.json").write_text(json.dumps(doc, indent=2) + "\n")
    console.print(f"gait: {speed['cycles_per_second']:.1f} cycles/s on one core "
                  f"({speed['real_time_factor']:.1f} x real time, dt {speed['dt']:.4f} s, "
                  f"{speed['failed_cycles']} failed of {speed['n_cycles']}); "
                  f"{1e3 * speed['seconds_per_cycle']:.2f} ms a cycle, {speed['ratio_to_bare']:.2f} x "
                  f"its bare Bullet calls ({1e3 * speed['bare_seconds_per_cycle']:.2f} ms)")
    result: dict[str, Any] = {"speed": speed}
    if sensitivity:
        rep = sensitivity_report()
        (out / "gait_sensitivity.json").write_text(json.dumps(rep, indent=1) + "\n")
        table = Table(title="Feature change for -20 % / +20 % of each own-phase parameter")
        for col in ("phase", "param", "peak (deg)", "duration (ms)", "smooth", "regular"):
            table.add_column(col)
        for phase, entry in rep["phases"].items():
            for pname, d in entry["params"].items():
                lo, hi = d["change_minus"], d["change_plus"]
                table.add_row(phase, pname, f"{np.degrees(lo[0]):+.2f} / {np.degrees(hi[0]):+.2f}",
                              f"{1e3 * lo[1]:+.0f} / {1e3 * hi[1]:+.0f}", str(all(d["smooth"])),
                              str(d["regular"]))
        out_console.print(table)
        console.print(f"all sensitivity requirements met: {rep['all_requirements_met']}")
        result["sensitivity_all_met"] = rep["all_requirements_met"]
    console.print(f"benchmark written: {out}")
    return result
