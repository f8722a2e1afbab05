"""`rlks bench ...`: speed and sample-efficiency benchmarks, written to files."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from rlks_ros.core.dhdp import DHDP
from rlks_ros.core.shaping import KnowledgeShaper, PowerSchedule
from sim_nodes.cartpole import ContinuousCartPoleEnv

from . import cartpole as cp
from .common import Timer, console, default_workers, run_jobs, save_results, summary_rows
from .runner import median_ratio, quick_cartpole

__all__ = ["bench_cartpole", "agent_step_time"]


def agent_step_time(shaped: bool, steps: int = 5000, seed: int = 0) -> float:
    """Mean wall time (us) of one agent step, act + learn (`DHDP.step`), on the cart-pole.

    The plant's own step is excluded. `shaped` times RL-KS with the knowledge active on every
    step (alpha held above the skip threshold), i.e. including an N = 100 model rollout.
    """
    cfg = cp.CartPoleConfig()
    rng = np.random.default_rng(seed)
    shaper = None
    if shaped:
        kn, _ = cp.source_knowledge(cfg, rng)
        shaper = KnowledgeShaper(kn, PowerSchedule(0.8), cfg.dhdp.gamma)
    agent = DHDP(cfg.dhdp, seed=seed, shaper=shaper)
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
            if not shaped:  # keep alpha_0^(i+1) where it is for the shaped timing
                agent.end_trial()
            x, _ = env.reset()
            u = agent.start(x[None])
    return 1e6 * spent / n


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
        "agent_step_us_naive": agent_step_time(False, step_n, seed),
        "agent_step_us_rlks_knowledge_active": agent_step_time(True, step_n // 4, seed),
        "mean_step_us_in_sweep": float(np.mean([r["step_time_us"] for r in records])),
    }
    out.mkdir(parents=True, exist_ok=True)
    save_results(records, out, name="bench_cartpole_runs.json")
    path = out / "bench_cartpole.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    console.print_json(json.dumps(result))
    console.print(f"benchmark written: {path}")
    return result


def bench_gait(out: Path, cycles: int = 60, sensitivity: bool = False) -> dict[str, Any]:
    """`rlks bench gait`: gait cycles per second in DIRECT mode and, optionally, the plant's
    sensitivity report (every phase's features against its own K, B, theta_e at +-20 %)."""
    from rich.table import Table

    from sim_nodes.prosthesis.sensitivity import benchmark_speed, sensitivity_report

    from .common import out_console

    out.mkdir(parents=True, exist_ok=True)
    speed = benchmark_speed(n_cycles=cycles)
    (out / "bench_gait.json").write_text(json.dumps(speed, indent=2) + "\n")
    console.print(f"gait: {speed['cycles_per_second']:.1f} cycles/s on one core "
                  f"({speed['real_time_factor']:.1f} x real time, dt {speed['dt']:.4f} s, "
                  f"{speed['failed_cycles']} failed of {speed['n_cycles']})")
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
