"""What each fix of the prosthesis learner buys: from the paper's learner to the fixed one, one
change at a time (`rlks experiment ablation`); and with ``--modes`` how each knowledge mode does on
the same validation data (the product's default mode is chosen from that table).

Naive tuning (no knowledge) on the source subject (0.10) and the validation weight 0.105 only, the
data the fixed learner's settings were chosen on, with its own seed (100) so that no reported
target run is reused. Each step adds one change to the previous one; the last step is the fixed
learner (`TunerConfig()`); one side branch adds the impedance offset to the state (not adopted).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from rlks_ros.core.stats import bootstrap_ci
from rlks_ros.tuning.learner import TunerConfig

from . import prosthesis as pr
from .common import run_seed

__all__ = ["VARIANTS", "MODE_VARIANTS", "variant_configs", "build_jobs", "build_mode_jobs", "run_one",
           "run_mode_one", "markdown_table", "TARGETS", "SEED"]

TARGETS = (0.10, 0.105)
"""The source subject and the validation weight."""
SEED = 100
"""Seed of the validation runs (the reported experiments use seed 0)."""


def _dhdp(t: TunerConfig, **kw: Any) -> TunerConfig:
    if kw.pop("impedance_state", False):
        return replace(t, impedance_state=True,
                       dhdp=replace(t.dhdp, state_dim=5, state_scale=(1.0,) * 5, **kw))
    return replace(t, dhdp=replace(t.dhdp, **kw))


VARIANTS: tuple[tuple[str, str, Any], ...] = (
    ("paper", "the paper's learner (weight limit 10, learning rates 0.1 / 0.02, noise 0.3)", None),
    ("+limit", "T_c 1e-6 (every TD error learned) and layers scaled back to the weight limit, not to 1",
     lambda t: _dhdp(t, weight_limit_mode="limit", critic_tol=1e-6, actor_tol=1e-6)),
    ("+failure", "a failure costs 50 and ends only the failed phases' trial",
     lambda t: replace(t, failure_cost=50.0, failed_phases_only=True)),
    ("+last_safe", "restart at the last impedance that did not fail",
     lambda t: replace(t, restart="last_safe")),
    ("+quiet", "no exploration noise on phases in tolerance",
     lambda t: replace(t, exploration_in_tolerance=0.0)),
    ("+small_step", "step x 0.2 on phases in tolerance (the lab's)",
     lambda t: replace(t, step_in_tolerance=0.2)),
    ("+actor_at_failure", "the actor also learns at a failed step",
     lambda t: _dhdp(t, actor_at_failure=True)),
    ("+replay (fixed)", "values / 5, one online step, then 100 replay passes (<= 3000 steps); noise 0.5",
     lambda t: TunerConfig()),
)
BRANCH = ("+small_step +impedance_state", "the impedance offset in the state (3 more inputs)",
          "+small_step", lambda t: _dhdp(t, impedance_state=True))


def variant_configs() -> list[tuple[str, str, TunerConfig]]:
    """(name, what changed, learner) for the cumulative steps and the side branch."""
    out, t = [], TunerConfig.preset("paper", alpha0=None)
    for name, text, change in VARIANTS:
        t = t if change is None else replace(change(t), alpha0=None)
        out.append((name, text, t))
    name, text, parent, change = BRANCH
    base = next(c for n, _, c in out if n == parent)
    out.append((name, text, replace(change(base), alpha0=None)))
    return out


MODE_VARIANTS: tuple[tuple[str, str, float | None], ...] = (
    ("naive", "no knowledge", None),
    ("rlks", "the paper's shaping (eqs. 9-10), per-phase F_s, alpha_0 0.8", 0.8),
    ("ks-init", "actors and critics initialised from the coupled F_s", 0.8),
    ("ks-guided", "actors guided through the coupled F_s (alpha_i decaying)", 0.8),
    ("ks-init+guided", "both", 0.8),
    ("model", "Gauss-Newton on the coupled F_s, no learning", None),
)
"""The knowledge modes on the validation data (`--modes`)."""


def build_mode_jobs(runs: int, cfg: pr.ProsthesisConfig, seed: int = SEED,
                    targets: tuple[float, ...] = TARGETS) -> list[dict[str, Any]]:
    conf = cfg.to_dict()
    return [{"variant": name, "method": name, "alpha0": a0, "target": t, "run": r,
             "seed": run_seed(seed, r), "config": conf}
            for name, _, a0 in MODE_VARIANTS for t in targets for r in range(runs)]


def run_mode_one(variant: str, method: str, alpha0: float | None, target: float, run: int, seed: int,
                 config: dict[str, Any]) -> dict[str, Any]:
    rec = pr.run_one(method, alpha0, target, run, seed, config, experiment="prosthesis_mode_validation")
    rec["variant"] = variant
    return rec


def build_jobs(runs: int, cfg: pr.ProsthesisConfig, seed: int = SEED,
               targets: tuple[float, ...] = TARGETS) -> list[dict[str, Any]]:
    jobs = []
    for name, _, tuner in variant_configs():
        if not cfg.tuner.act_first:  # the whole ablation in the order of a learner that learns first
            tuner = replace(tuner, act_first=False)
        conf = replace(cfg, tuner=tuner).to_dict()
        for target in targets:
            for run in range(runs):
                jobs.append({"variant": name, "target": target, "run": run, "seed": run_seed(seed, run),
                             "config": conf})
    return jobs


def run_one(variant: str, target: float, run: int, seed: int, config: dict[str, Any]) -> dict[str, Any]:
    rec = pr.run_one("naive", None, target, run, seed, config, experiment="prosthesis_learner_ablation")
    rec["variant"] = variant
    return rec


def markdown_table(records: list[dict[str, Any]], budget: float = 200.0) -> str:
    """Per variant: successes, median gait cycles of the successes, mean with failures at the
    budget, failed trials per run."""

    texts = {n: t for n, t, _ in variant_configs()} | {n: t for n, t, _ in MODE_VARIANTS}
    first = "mode" if any(r.get("experiment") == "prosthesis_mode_validation" for r in records) else "learner"
    out = [f"| {first} | change | success | median cycles | mean cycles (failures = 200) [95% CI] (runs) | "
           "failures per run |", "|---|---|---|---|---|---|"]
    for name in texts:
        group = [r for r in records if r.get("variant") == name]
        if not group:
            continue
        ok = [r["samples"] for r in group if r["success"]]
        mean = bootstrap_ci([r["samples"] if r["success"] else budget for r in group])
        fails = np.mean([r["episodes"] - 1 for r in group])
        out.append(f"| {name} | {texts[name]} | {len(ok)}/{len(group)} | "
                   f"{np.median(ok) if ok else float('nan'):.0f} | {mean.fmt(0)} | {fails:.1f} |")
    return "\n".join(out)
