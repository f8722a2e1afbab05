"""Entry points of `rlks experiment ...`: build jobs, run them, write results.json, print, plot."""

from __future__ import annotations

import platform
from dataclasses import asdict, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from rlks_ros import numerics

from . import cartpole as cp
from . import gridworld as gw
from . import learner_ablation as la
from . import prosthesis as pr
from .common import Timer, console, out_console, print_summary, run_jobs, save_results, summary_rows
from .engine import Engine
from .plots import draw_all
from .transfer_report import print_transfer, transfer_rows

__all__ = ["run_gridworld", "run_cartpole", "run_prosthesis", "run_ablation"]

TAU_CARTPOLE = 25.0
"""The paper's similarity threshold for the cart-pole."""
TAU_PROSTHESIS = 6.0
"""The paper's similarity threshold for the prosthesis."""


def _meta(name: str, args: dict[str, Any], config: Any, seconds: float) -> dict[str, Any]:
    for problem in numerics.problems():
        console.print(f"[yellow]note: these records may not reproduce on another machine: {problem}[/]")
    return {"experiment": name, "args": args, "config": config, "wall_time_s": seconds,
            "finished": datetime.now(UTC).isoformat(timespec="seconds"),
            "python": platform.python_version(), "machine": platform.machine(),
            "numerics": numerics.fingerprint()}


def run_gridworld(runs: int, seed: int, changes: list[str], out: Path, workers: int | Engine,
                  methods: list[str], alphas: list[float], cfg: gw.GridworldConfig,
                  oracle: bool = False, wrong: bool = False) -> list[dict[str, Any]]:
    from .report import markdown_gridworld

    timer = Timer()
    pairs = {}
    for change in changes:
        pairs[change] = gw.select_pair(change, cfg, max(alphas), seed)
        p = pairs[change]
        verdict = "similar" if p["similar"] else "NOT similar"
        reach = sum(s["greedy"]["reached"] for s in p["sources"])
        console.print(f"[bold]{change}[/]: most similar pair {p['pair']} of "
                      f"{len(p['D'])} x {len(p['D'][0])}: "
                      f"max D = {p['D_min']:.3f} (tau = {cfg.tau:g}: {verdict}),"
                      f" benefit C at i = 0 from the start = {p['benefit_C']:.3f}; Q' of {reach} of "
                      f"{len(p['sources'])} sources reaches the target's goal greedily")
    jobs = gw.build_jobs(methods, alphas, changes, runs, seed, cfg, pairs)
    if oracle:
        jobs += gw.oracle_jobs(methods, alphas, changes, runs, seed, cfg, pairs)
    if wrong:
        jobs += gw.wrong_jobs(alphas, changes, runs, seed, cfg, pairs)
    records = run_jobs(gw.run_one_job, jobs, workers, "gridworld runs")
    meta = _meta("gridworld", {"runs": runs, "seed": seed, "changes": changes, "methods": methods,
                               "alphas": alphas, "oracle": oracle, "wrong": wrong}, asdict(cfg),
                 timer.seconds())
    meta["pairs"] = {k: {kk: v for kk, v in p.items() if kk not in ("sources", "wrong")}
                     | {"wrong_source": p["wrong"]["source"],
                        "sources": [{kk: v for kk, v in s.items() if kk != "table"} for s in p["sources"]]}
                     for k, p in pairs.items()}
    path = save_results(records, out, meta)
    for part in markdown_gridworld(records, meta, path):
        out_console.print(part + "\n", markup=False, highlight=False)
    for p in draw_all(records, out):
        console.print(f"plot: {p}")
    console.print(f"results: {path}  ({timer.seconds():.0f} s)")
    return records


def run_cartpole(runs: int, seed: int, targets: list[float], out: Path, workers: int | Engine,
                 methods: list[str], alphas: list[float], cfg: cp.CartPoleConfig,
                 trajectories: bool = True, trajectory_steps: int = 5000) -> list[dict[str, Any]]:
    timer = Timer()
    jobs = cp.build_jobs(methods, alphas, targets, runs, seed, cfg)
    records = run_jobs(cp.run_one, jobs, workers, "cart-pole runs")
    if trajectories:
        tj = cp.trajectory_jobs(methods, alphas, seed, cfg, steps=trajectory_steps)
        records += run_jobs(cp.run_trajectory_job, tj, workers, "Fig. 5 trajectories")
    meta = _meta("cartpole", {"runs": runs, "seed": seed, "targets": targets, "methods": methods,
                              "alphas": alphas}, cfg.to_dict(), timer.seconds())
    path = save_results(records, out, meta)
    for value, what in (("samples", "total samples (all trials incl. the successful one)"),
                        ("samples_before", "samples before the successful trial")):
        print_summary(summary_rows(records, "cartpole", value=value), f"Cart-pole: {what}", value=value)
    print_transfer(transfer_rows(records, "cartpole", TAU_CARTPOLE), "Cart-pole transfer measures vs naive "
                   "(paired runs; jump-start = first 10 trial lengths)", "steps")
    for p in draw_all(records, out):
        console.print(f"plot: {p}")
    console.print(f"results: {path}  ({timer.seconds():.0f} s)")
    return records


def quick_cartpole(cfg: cp.CartPoleConfig) -> cp.CartPoleConfig:
    """A smoke-test size: short success criterion, few trials."""
    return replace(cfg, max_trials=60, success_steps=1000, probe_trials=5)


def median_ratio(records: list[dict[str, Any]], method: str, alpha0: float | None, target: float,
                 value: str = "samples") -> float:
    """Median over paired runs of method samples / naive samples (successful pairs only)."""
    base = {r["run"]: r for r in records if r["method"] == "naive" and r["target"] == target}
    ratios = [r[value] / base[r["run"]][value] for r in records
              if r["method"] == method and r.get("alpha0") == alpha0 and r["target"] == target
              and r["success"] and r["run"] in base and base[r["run"]]["success"]
              and base[r["run"]][value] > 0]
    return float(np.median(ratios)) if ratios else float("nan")


def run_prosthesis(runs: int, seed: int, targets: list[float], out: Path, workers: int | Engine,
                   methods: list[str], alphas: list[float], cfg: pr.ProsthesisConfig,
                   trajectories: bool = True) -> list[dict[str, Any]]:
    timer = Timer()
    jobs = pr.build_jobs(methods, alphas, targets, runs, seed, cfg)
    records = run_jobs(pr.run_one, jobs, workers, "prosthesis runs")
    if trajectories:
        records += run_jobs(pr.run_one, pr.trajectory_jobs(methods, alphas, seed, cfg), workers,
                            "Fig. 7 trajectories")
    meta = _meta("prosthesis", {"runs": runs, "seed": seed, "targets": targets, "methods": methods,
                                "alphas": alphas}, cfg.to_dict(), timer.seconds())
    path = save_results(records, out, meta)
    print_summary(summary_rows(records, "prosthesis"), f"Prosthesis: gait cycles to success "
                  f"({cfg.task.success_rule})")
    print_transfer(transfer_rows(records, "prosthesis", TAU_PROSTHESIS), "Prosthesis transfer measures "
                   "vs naive (paired runs)", "phases in tolerance")
    for p in draw_all(records, out):
        console.print(f"plot: {p}")
    console.print(f"results: {path}  ({timer.seconds():.0f} s)")
    return records


def run_ablation(runs: int, out: Path, workers: int | Engine, quick: bool = False,
                 modes: bool = False, learn_first: bool = False) -> list[dict[str, Any]]:
    """`rlks experiment ablation`: the prosthesis learner from the paper's to the fixed one; with
    ``modes`` the knowledge modes instead, on the same validation data; ``learn_first``: the fixed
    learner updates before it acts (`TunerConfig.act_first` False)."""
    timer = Timer()
    cfg = pr.ProsthesisConfig()
    if learn_first:
        cfg = replace(cfg, tuner=replace(cfg.tuner, act_first=False))
    targets = la.TARGETS
    if quick:
        cfg, targets = pr.quick_config(cfg, max_cycles=10), la.TARGETS[:1]
    if modes:
        records = run_jobs(la.run_mode_one, la.build_mode_jobs(runs, cfg, targets=targets), workers,
                           "mode validation runs")
    else:
        records = run_jobs(la.run_one, la.build_jobs(runs, cfg, targets=targets), workers,
                           "learner ablation runs")
    name = "prosthesis_mode_validation" if modes else "prosthesis_learner_ablation"
    meta = _meta(name, {"runs": runs, "seed": la.SEED, "targets": list(targets)},
                 cfg.to_dict(), timer.seconds())
    path = save_results(records, out, meta)
    print(la.markdown_table(records, float(cfg.max_cycles)))
    console.print(f"results: {path}  ({timer.seconds():.0f} s)")
    return records
