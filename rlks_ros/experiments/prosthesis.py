"""Knee-prosthesis impedance tuning across body weights (paper Section VII-C, Figs. 6 and 7).

Source subject: body weight 0.10; targets 0.08 .. 0.12. Per run, on `ProsthesisTuningEnv`
(one step = one gait cycle, initial impedance = prescribed x (1 + U(-noise, noise))):
- naive:       four dHDP agents (one per phase, critic 5-8-1, actor 2-8-3, gamma 0.95) from scratch.
- pretrained:  the same agents first tuned for `source_samples` gait cycles on the source subject.
- rlks:        R' with Q'(x, u) = 25 ||F_s(x, u)||^2 (the stage cost's units), F_s per phase
               by least squares on `source_samples`
               source cycles under random adjustments; alpha_i = alpha_0^(i+1), i = gait cycles.
- pbrs:        potential shaping with Phi_i = alpha_i min_u ||F_s(x, u)||^2 (alpha_0 = `pbrs_alpha0`).
- qinit:       each phase's critic first fitted to Q' on the source samples' states with random
               adjustments, then naive tuning.
A run succeeds when 7 of the last 10 gait cycles are in tolerance in all four phases, within
`max_cycles` cycles; samples = gait cycles used (a cycle that restarts a failed trial counts).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from rlks_ros.prosthesis_knowledge import collect_source_samples, fit_phase_knowledge
from rlks_ros.tuning import N_PHASES, ImpedanceTuner, TunerConfig

__all__ = ["ProsthesisConfig", "run_one", "build_jobs", "TARGETS"]

TARGETS = (0.08, 0.09, 0.10, 0.11, 0.12)


@dataclass(frozen=True)
class ProsthesisConfig:
    """Settings of the prosthesis experiment (defaults: the paper's where it gives them)."""

    source_weight: float = 0.10
    """Normalised body weight of the source subject."""
    max_cycles: int = 200
    """Gait cycles per run (the paper's i_max)."""
    source_samples: int = 50
    """Source gait cycles for F_s and for the pretrained baseline."""
    init_noise: float = 0.20
    """Initial impedance = prescribed x (1 + U(-init_noise, init_noise)): the paper's "20 %"; with
    the lab's 10 % most stance phases of this plant would start inside tolerance."""
    pbrs_alpha0: float = 0.8
    """alpha_0 of the potential-shaping baseline's schedule."""
    qinit_epochs: int = 300
    """Adam steps of each critic fit for the Q-value initialisation baseline."""
    knowledge_weight: float | None = None
    """w of Q' = w ||F_s(x, u)||^2; None = the stage cost's weight (25), 1.0 = the unweighted form."""
    initial_scale: float | None = None
    """Start every run at prescribed x this factor instead of noise (Fig. 7: 1.1)."""
    tuner: TunerConfig = field(default_factory=TunerConfig)
    """The per-phase tuner (alpha0 and shaping are set per method)."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ProsthesisConfig:
        d = dict(d)
        return cls(tuner=TunerConfig.from_dict(d.pop("tuner")), **d)


def _env(body_weight: float, cfg: ProsthesisConfig):  # noqa: ANN202
    from sim_nodes.prosthesis.env import ProsthesisTuningEnv

    return ProsthesisTuningEnv(body_weight=body_weight, init_noise=cfg.init_noise, max_cycles=cfg.max_cycles)


def tune(tuner: ImpedanceTuner, env: Any, seed: int, max_cycles: int,
         options: dict[str, Any] | None = None, record: bool = False) -> dict[str, Any]:
    """Run the tuner on the environment until success or `max_cycles` gait cycles."""
    x, info = env.reset(seed=seed, options=options)
    redraws = 0
    while info["failure"] and options is None and redraws < 20:
        # an initial impedance that cannot walk cannot be tuned (every trial would restart
        # there): draw another one, as a clinician would not start from it either
        x, info = env.reset()
        redraws += 1
    u = tuner.start(x)
    errors = [info["errors"].tolist()] if record else []
    cycles, trials, success = 0, 1, False
    in_tol: list[int] = []
    clipped = 0
    restarting = False
    while cycles < max_cycles:
        x, _, terminated, truncated, info = env.step(u)
        cycles += 1
        clipped += int(np.any(info["clipped"]))
        in_tol.append(int(np.sum(info["in_tolerance"])))
        if record:
            errors.append(info["errors"].tolist())
        if restarting:  # first cycle of a new trial: its state starts the trial
            u = tuner.start(x)
            restarting = False
        else:
            u = tuner.observe(x, bool(info["failure"]))
            if info["failure"]:
                trials += 1
                restarting = True
        if info["success"]:
            success = True
            break
        if terminated or truncated:
            break
    out = {"success": success, "samples": cycles, "trials": trials, "clipped_cycles": clipped,
           "initial_redraws": redraws,
           "in_tolerance_phases": in_tol, "final_impedance": np.asarray(info["impedance"]).tolist(),
           "final_errors": np.asarray(info["errors"]).tolist()}
    if record:
        out["errors"] = errors
    return out


def run_one(method: str, alpha0: float | None, target: float, run: int, seed: int,
            config: dict[str, Any], experiment: str = "prosthesis") -> dict[str, Any]:
    """One tuning run of one method on one target body weight; returns its results record."""
    cfg = ProsthesisConfig.from_dict(config)
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    agent_seed, env_seed, src_seed = (int(v) for v in rng.integers(2**31, size=3))
    tcfg = cfg.tuner
    knowledge, src = None, None
    if method in ("rlks", "pbrs", "qinit"):
        X, U, Xn = collect_source_samples(cfg.source_weight, cfg.source_samples, src_seed,
                                          {"init_noise": cfg.init_noise})
        knowledge = fit_phase_knowledge(X, U, Xn, meta={"body_weight": cfg.source_weight},
                                        weight=cfg.knowledge_weight if cfg.knowledge_weight is not None
                                        else tcfg.cost_weight)
        src = (X, U)
    if method == "rlks":
        tcfg = replace(tcfg, alpha0=alpha0, shaping="rlks")
    elif method == "pbrs":
        alpha0 = cfg.pbrs_alpha0
        tcfg = replace(tcfg, alpha0=alpha0, shaping="pbrs")
    else:
        tcfg = replace(tcfg, alpha0=None)
    env = _env(target, cfg)
    extra: dict[str, Any] = {}
    try:
        from sim_nodes.prosthesis.prescribed import prescribed_impedance

        tuner = ImpedanceTuner(prescribed_impedance(), tcfg, knowledge, seed=agent_seed)
        if method == "pretrained":
            src_env = _env(cfg.source_weight, cfg)
            try:
                pre = tune(tuner, src_env, src_seed, cfg.source_samples)
            finally:
                src_env.close()
            extra["source_success"] = pre["success"]
            tuner.agent.trials[:] = 0
            tuner.agent.steps[:] = 0
        elif method == "qinit":
            X, _ = src
            for p in range(N_PHASES):
                u = np.random.default_rng(src_seed + p).uniform(-1, 1, size=(X.shape[0], 3))
                q = knowledge.value_for(p, X[:, p], u)
                tuner.agent.fit_critic(X[:, p], u, q, epochs=cfg.qinit_epochs, agent=p)
        options = None
        if cfg.initial_scale is not None:
            options = {"initial_impedance": prescribed_impedance() * cfg.initial_scale}
        out = tune(tuner, env, env_seed, cfg.max_cycles, options, record=experiment != "prosthesis")
    finally:
        env.close()
    rec = {"experiment": experiment, "method": method,
           "alpha0": alpha0 if method in ("rlks", "pbrs") else None, "target": float(target), "run": run,
           "seed": seed, "success": out["success"], "samples": out["samples"], "episodes": out["trials"],
           "source_samples": cfg.source_samples if method != "naive" else 0,
           "wall_time": time.perf_counter() - t0, **{k: v for k, v in out.items() if k not in (
               "success", "samples", "trials")}, **extra}
    if knowledge is not None:
        rec["source_fit_mse"] = knowledge.meta.get("fit_mse")
    return rec


def build_jobs(methods: list[str], alphas: list[float], targets: list[float], runs: int, seed: int,
               cfg: ProsthesisConfig) -> list[dict[str, Any]]:
    from .common import expand_jobs

    return expand_jobs(methods, alphas, targets, runs, seed, config=cfg.to_dict())


def trajectory_jobs(methods: list[str], alphas: list[float], seed: int, cfg: ProsthesisConfig,
                    target: float = 0.08) -> list[dict[str, Any]]:
    """Fig. 7: target 0.08, every run starting 10 % above the prescribed impedance."""
    from .common import run_seed

    conf = replace(cfg, initial_scale=1.1).to_dict()
    return [{"method": m, "alpha0": a, "target": target, "run": 0, "seed": run_seed(seed, 0),
             "config": conf, "experiment": "prosthesis_trajectories"}
            for m in methods for a in (alphas if m == "rlks" else [None])]
