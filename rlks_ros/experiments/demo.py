"""A short cart-pole transfer demo: naive dHDP vs RL-KS on a longer pole."""

from __future__ import annotations

from pathlib import Path

from . import cartpole as cp
from .common import console, print_summary, run_jobs, save_results, summary_rows
from .engine import default_workers
from .plots import cartpole_samples_figure


def cartpole_demo(out: Path = Path("out/demo"), runs: int = 3, target: float = 0.6) -> Path:
    """Source l = 0.5 m, target `target`; naive and RL-KS (alpha_0 = 0.8), `runs` paired runs."""
    console.print(f"[bold]Cart-pole transfer demo[/]: source l = 0.5 m -> target l = {target} m, "
                  f"{runs} paired runs of naive dHDP and RL-KS (alpha_0 = 0.8)")
    jobs = cp.build_jobs(["naive", "rlks"], [0.8], [target], runs, 0, cp.CartPoleConfig())
    records = run_jobs(cp.run_one, jobs, default_workers(), "demo runs")
    save_results(records, out)
    print_summary(summary_rows(records, "cartpole"), "Demo: total samples to a 6000-step trial")
    plot = cartpole_samples_figure(records, out / "demo_samples.png")
    console.print(f"plot: {plot}\nresults: {out / 'results.json'}")
    return plot
