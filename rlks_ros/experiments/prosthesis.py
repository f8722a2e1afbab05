"""Knee-prosthesis impedance tuning across body weights (paper Section VII-C, Figs. 6 and 7).

Source subject: body weight 0.10; targets 0.08 .. 0.12. Every run drives the one tuning loop
(`rlks_ros.tuning.loop.TuningLoop`, the tuner node's) with the simulated subject
(`sim_nodes.prosthesis.plant.GaitPlant`, the gait node's) in process; the initial impedance is
prescribed x (1 + U(-noise, noise)), redrawn while its first cycle fails.

- naive:       four dHDP agents (one per phase, critic 5-8-1, actor 2-8-3, gamma 0.95) from scratch.
- pretrained:  the same agents first tuned for `source_samples` gait cycles on the source subject.
- rlks:        R' with Q'(x, u) = 25 ||F_s(x, u)||^2 (the stage cost's units), F_s per phase
               by least squares on `source_samples` source cycles under random adjustments;
               alpha_i = alpha_0^(i+1), i = gait cycles.
- pbrs:        potential shaping with Phi = V'(x) = min_u w ||F_s(x, u)||^2 (w = the knowledge weight),
               a constant weight 1, and eq. 77 aimed at U_c = -Phi(x_{k+1}) (`tuning.learner`).
- qinit:       each phase's critic first fitted to Q' on the source samples' states with random
               adjustments, then naive tuning.
The learner is `tuner` (default: the fixed learner; ``TunerConfig.preset('paper')`` for the
paper-literal one). A run succeeds by the task's rule (7 of the last 10 gait cycles in tolerance in
all four phases) within `max_cycles` gait cycles; samples = gait cycles walked, the first (at the
initial impedance) included, so 7 is the floor.
"""

from __future__ import annotations

import copy
import functools
import json
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from rlks_ros.contract import N_PHASES, prescribed_impedance
from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.knowledge.prosthesis import (
    check_design,
    check_fit,
    fit_coupled,
    fit_coupled_levels,
    fit_phase_knowledge,
)
from rlks_ros.modes import MODES, Use, names, resolve
from rlks_ros.tasks.prosthesis import (
    collect_source_box,
    collect_source_levels,
    collect_source_samples,
    person_mean_errors,
    true_mean_errors,
)
from rlks_ros.tuning.learner import ImpedanceTuner, TunerConfig, mode_config
from rlks_ros.tuning.library import SelectionConfig, SourceSelector
from rlks_ros.tuning.loop import FeatureSample, LoopConfig, PersonConfig, TuningLoop, run_tuning
from rlks_ros.tuning.safety import SafetyEnvelope, SafetyLimits
from rlks_ros.tuning.task import TaskConfig, assess, errors_cost
from sim_nodes.prosthesis.plant import GaitPlant, PlantCycle
from sim_nodes.prosthesis.walker import ProsthesisWalker

from .common import expand_jobs, run_seed

__all__ = ["ProsthesisConfig", "run_one", "build_jobs", "TARGETS", "draw_start", "tune_subject",
           "PROSTHESIS_METHODS", "ALLOWED_METHODS", "PERSON_TRUTH_CYCLES", "quick_config"]

TARGETS = (0.08, 0.09, 0.10, 0.11, 0.12)
PERSON_TRUTH_CYCLES = 60
"""Strides that give a record the person's long-run mean gait (``--person-truth``): at a
typical variability its standard error is about 0.1 deg in a peak and 3 ms in a duration."""
PROSTHESIS_METHODS = tuple(m for m in names("prosthesis") if not (MODES[m].all_errors or MODES[m].adapts))
"""What `rlks experiment prosthesis` runs by default (`rlks_ros.modes`); the control naive8 and
model-adapt (made for the loop for a person) run when they are named (``--methods``)."""
ALLOWED_METHODS = tuple(names("prosthesis", guarded=True))
"""Also the coupled-model modes with the negative-transfer guard on (`tuning.loop`)."""


@dataclass(frozen=True)
class ProsthesisConfig:
    """Settings of the prosthesis experiment (defaults: the paper's where it gives them)."""

    source_weight: float = 0.10
    """Normalised body weight of the source subject."""
    source_library: tuple[float, ...] = ()
    """Body weights of a library of source subjects (`tuning.library`): the modes on the coupled F_s
    choose among their F_s as the subject walks, the first before any gait is seen (empty: the one
    source ``source_weight``; the other modes always use that one)."""
    library_noise: str = "common"
    """`tuning.library.SelectionConfig.noise` of the library's selector."""
    max_cycles: int = 200
    """Gait cycles per run (the paper's i_max)."""
    source_samples: int = 50
    """Source gait cycles for F_s and for the pretrained baseline."""
    init_noise: float = 0.20
    """Initial impedance = prescribed x (1 + U(-init_noise, init_noise)): the paper's "20 %"; with
    the lab's 10 % most stance phases of this plant would start inside tolerance."""
    variability: float = 0.0
    """The subjects' stride-to-stride variation (`sim_nodes.prosthesis.walker.StrideVariability`:
    0 none, the paper's deterministic plant; 1 typical), their strides drawn from the run's seed."""
    person: PersonConfig | None = None
    """How the loop meets the variation (`tuning.loop.PersonConfig`); None: the paper's loop."""
    truth_cycles: int = 0
    """Cycles of the noise-free plant that give each record's true mean gait at the initial and the
    final impedance (3 for the studies of a person; 0: no truth fields, the paper's records)."""
    person_truth_cycles: int = 0
    """With ``variability``: strides of the same person, one stride sequence for the initial and the
    final impedance, that give each record the person's long-run mean gait at both
    (`tasks.prosthesis.person_mean_errors`; 0: none)."""
    model_ridge: float = 1e-3
    """Ridge penalty of the coupled F_s's least-squares fit (on the 12 step coefficients)."""
    model_fit: str = "steps"
    """How the coupled F_s is fitted to the source's walk (`knowledge.prosthesis.COUPLED_FITS`):
    ``steps``, on its transitions (the studies of the deterministic plant), or ``levels``, on its
    cycles and the impedances they were walked at (the studies of a person, and the session)."""
    source_design: str = "walk"
    """Where the source subject walks for the coupled F_s (`knowledge.prosthesis.SOURCE_DESIGNS`):
    ``walk``, the random walk of uniformly random adjustments (the paper's exploratory policy; the
    studies of the deterministic plant and those made before the box), or ``box``, one cycle at each
    of ``source_samples`` impedances drawn uniformly in the box the subjects start in
    (`tasks.prosthesis.collect_source_box`; with ``model_fit`` ``levels`` only; the studies of a
    person and the session). The per-phase knowledge and the pretrained baseline always take the
    walk."""
    source_phase_shift: int = 0
    """Deliberately wrong knowledge, for the guard: the source's steps are logged with their phases
    shifted by this many (phase p's adjustments recorded as phase p + shift's), as knowledge from a
    device with another phase order would be. 0: the knowledge as it is."""
    ks_alpha0: float = 0.8
    """alpha_0 of the ks-* modes (the weight of the model's knowledge, decaying as alpha_0^(i+1)).
    The model baseline uses the learner's `teacher_damping` as its lambda."""
    qinit_epochs: int = 300
    """Adam steps of each critic fit for the Q-value initialisation baseline."""
    knowledge_weight: float | None = None
    """w of Q' = w ||F_s(x, u)||^2; None = the stage cost's weight (25), 1.0 = the unweighted form."""
    initial_scale: float | None = None
    """Start every run at prescribed x this factor instead of noise (Fig. 7: 1.1)."""
    tuner: TunerConfig = field(default_factory=TunerConfig)
    """The per-phase learner (alpha0 and shaping are set per method)."""
    task: TaskConfig = field(default_factory=TaskConfig)
    """The task's cost, success rule and impedance step."""
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    """The safety envelope of every command."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ProsthesisConfig:
        d = dict(d)
        d.pop("pbrs_alpha0", None)  # retired with the decaying potential; pbrs's weight is 1
        d["source_library"] = tuple(float(w) for w in d.get("source_library", ()))
        loop = LoopConfig.from_dict({"learner": d.pop("tuner"), "task": d.pop("task"),
                                     "safety": d.pop("safety"), "seed": 0, "person": d.pop("person", None)})
        return cls(tuner=loop.learner, task=loop.task, safety=loop.safety, person=loop.person, **d)


def quick_config(cfg: ProsthesisConfig, max_cycles: int) -> ProsthesisConfig:
    """A smoke test's size (``--quick``): ``max_cycles`` cycles, 15 source cycles, 5 of the person's
    truth, and ks-init's and qinit's fits on 100 states in 40 epochs (its records are no reported
    results)."""
    return replace(cfg, max_cycles=max_cycles, source_samples=15,
                   person_truth_cycles=min(cfg.person_truth_cycles, 5), qinit_epochs=40,
                   tuner=replace(cfg.tuner, init_states=100, init_epochs=40))


def sample_of(cycle: PlantCycle) -> FeatureSample:
    """The plant's cycle as the loop receives it (the same fields a GaitFeatures message carries)."""
    return FeatureSample(cycle.cycle, cycle.errors, cycle.fell, cycle.reason)


def draw_start(plant: GaitPlant, rng: np.random.Generator, noise: float,
               envelope: SafetyEnvelope, fixed: np.ndarray | None = None,
               redraws: int = 20) -> tuple[np.ndarray, PlantCycle, int]:
    """An initial impedance (prescribed x (1 + U(-noise, noise)) within the safety bounds, or
    ``fixed``) and its first cycle; a start whose first cycle fails is redrawn (up to ``redraws``
    times), as a clinician would not start from a set the subject cannot walk with."""
    p = envelope.prescribed
    n = 0
    while True:
        start = envelope.clip_to_bounds(fixed if fixed is not None else
                                        p * (1.0 + rng.uniform(-noise, noise, size=p.shape)))
        plant.reset(start)
        first = plant.run(start)
        failed = assess(first.errors, first.fell, first.reason, plant.spec).failed
        if not failed or fixed is not None or n >= redraws:
            return start, first, n
        n += 1


def tune_subject(loop: TuningLoop, body_weight: float, rng: np.random.Generator, noise: float,
                 max_cycles: int, knowledge: Any = None, fixed_start: np.ndarray | None = None,
                 record: bool = False, variability: float = 0.0, stride_seed: int = 0,
                 truth_cycles: int = 0, person_truth_cycles: int = 0) -> dict[str, Any]:
    """One tuning run of ``loop`` on a simulated subject (strides varying at ``variability``, drawn
    with ``stride_seed``); returns the record's outcome fields, the truth included: the noise-free
    mean gait at the initial and the final impedance (`tasks.prosthesis.true_mean_errors`), whether
    the final one is truly within tolerance, and whether it is further from the target than the
    start (the task's cost of the errors, `task.errors_cost`); with ``person_truth_cycles`` and a
    variability, the same for the person's long-run mean gait (`tasks.prosthesis.person_mean_errors`,
    the ``person_*`` fields)."""
    with GaitPlant(body_weight, variability=variability or None, seed=stride_seed) as plant:
        start, first, redraws = draw_start(plant, rng, noise, loop.safety, fixed_start)
        loop.set_initial(start)
        out = run_tuning(loop, lambda imp: sample_of(plant.run(imp)), sample_of(first), max_cycles,
                         knowledge, record=record)
    rec = {"success": out.success, "samples": out.cycles, "trials": out.trials,
           "clipped_cycles": out.clipped_cycles, "initial_redraws": redraws,
           "in_tolerance_phases": out.in_tolerance_phases,
           "initial_impedance": start.tolist(),
           "final_impedance": out.final_impedance.tolist(), "final_errors": out.final_errors.tolist()}
    if truth_cycles:
        true_start, _ = true_mean_errors(body_weight, start, truth_cycles, loop.spec)
        true_final, failed = true_mean_errors(body_weight, out.final_impedance, truth_cycles, loop.spec)
        inside = not failed and bool(np.all(np.abs(true_final) < loop.spec.tolerances))
        worse = errors_cost(true_final, loop.task) > errors_cost(true_start, loop.task)
        rec |= {"true_initial_errors": true_start.tolist(), "true_final_errors": true_final.tolist(),
                "truly_in_tolerance": inside, "worse_than_start": bool(worse)}
    if person_truth_cycles and variability:
        seed = int(np.random.SeedSequence([stride_seed, 1]).generate_state(1)[0])  # not the tuning's strides
        p_start, p_final = (person_mean_errors(body_weight, imp, person_truth_cycles, variability, seed,
                                               loop.spec) for imp in (start, out.final_impedance))
        rec |= {"person_initial_errors": p_start.errors.tolist(),
                "person_final_errors": p_final.errors.tolist(),
                "person_final_se": p_final.se.tolist(), "person_failed_share": p_final.failed_share,
                "person_in_tolerance": p_final.in_tolerance(loop.spec),
                "person_worse_than_start": bool(not np.isfinite(p_final.errors).all() or errors_cost(
                    p_final.errors, loop.task) > errors_cost(p_start.errors, loop.task))}
    if record:
        rec["errors"] = out.errors
        rec["commands"] = [c.tolist() for c in out.commands]
    return rec


def pretrain(config: dict[str, Any], agent_seed: int, src_seed: int) -> tuple[ImpedanceTuner, bool]:
    """The pretrained baseline's learner: naive agents tuned for ``source_samples`` gait cycles on the
    source subject (trial and step counters then reset), and whether that tuning succeeded.

    It does not depend on the target, so a process keeps the last few and hands out copies (the
    same seeds give bitwise the same learner)."""
    tuner, success = _pretrain(json.dumps(config, sort_keys=True), agent_seed, src_seed)
    return copy.deepcopy(tuner), success


@functools.lru_cache(maxsize=8)
def _pretrain(config: str, agent_seed: int, src_seed: int) -> tuple[ImpedanceTuner, bool]:
    cfg = ProsthesisConfig.from_dict(json.loads(config))
    tcfg = mode_config(cfg.tuner, "naive")
    tuner = ImpedanceTuner(prescribed_impedance(), tcfg, False, seed=agent_seed, task=cfg.task)
    loop = TuningLoop(prescribed_impedance(), LoopConfig(learner=tcfg, task=cfg.task, safety=cfg.safety,
                                                         seed=agent_seed), tuner=tuner)
    pre = tune_subject(loop, cfg.source_weight, np.random.default_rng(src_seed), cfg.init_noise,
                       cfg.source_samples, variability=cfg.variability, stride_seed=src_seed,
                       truth_cycles=cfg.truth_cycles)
    tuner.learn()  # the last cycle's update, when it acts first
    tuner.agent.trials[:] = 0
    tuner.agent.steps[:] = 0
    return tuner, bool(pre["success"])


def source_model(cfg: ProsthesisConfig, body_weight: float, seed: int, env: dict[str, Any]) -> LinearDynamics:
    """The coupled F_s of the source ``body_weight``'s walk (``seed``, environment ``env``), fitted as
    ``cfg.model_fit`` says, with the deliberate phase shift of ``cfg.source_phase_shift``."""
    fit, shift = check_fit(cfg.model_fit, "model_fit"), cfg.source_phase_shift
    if check_design(cfg.source_design, fit, "source_design", "model_fit") == "box":
        E, A = collect_source_box(body_weight, cfg.source_samples, seed, env)
        return fit_coupled_levels(E, np.roll(A, shift, axis=1) if shift else A, ridge=cfg.model_ridge)
    X, U, Xn = collect_source_samples(body_weight, cfg.source_samples, seed, env)
    E, A = collect_source_levels(body_weight, cfg.source_samples, seed, env)  # the same walk, kept
    if shift:
        U, A = np.roll(U, shift, axis=1), np.roll(A, shift, axis=1)
    return fit_coupled(fit, (X, U, Xn), (E, A), ridge=cfg.model_ridge)


def run_one(method: str, alpha0: float | None, target: float, run: int, seed: int,
            config: dict[str, Any], experiment: str = "prosthesis") -> dict[str, Any]:
    """One tuning run of one method on one target body weight; returns its results record."""
    cfg = ProsthesisConfig.from_dict(config)
    t0, cycles0 = time.perf_counter(), ProsthesisWalker.cycles_simulated
    mode = resolve(method, "prosthesis")
    spec, guarded = mode.spec, mode.guard
    rng = np.random.default_rng(seed)
    agent_seed, env_seed, src_seed = (int(v) for v in rng.integers(2**31, size=3))
    tcfg = cfg.tuner
    prescribed = prescribed_impedance()
    knowledge, src, model, library = None, None, None, None
    if spec.uses_knowledge:
        env = {"init_noise": cfg.init_noise} | ({"variability": cfg.variability} if cfg.variability else {})
        if spec.coupled and cfg.source_library:
            library = SourceSelector({f"{w:g}": source_model(cfg, w, src_seed, env)
                                      for w in cfg.source_library}, SelectionConfig(noise=cfg.library_noise))
        X, U, Xn = collect_source_samples(cfg.source_weight, cfg.source_samples, src_seed, env)
        if cfg.source_phase_shift:
            U = np.roll(U, cfg.source_phase_shift, axis=1)
        if spec.coupled:
            model = source_model(cfg, cfg.source_weight, src_seed, env) if library is None else None
        else:
            knowledge = fit_phase_knowledge(X, U, Xn, meta={"body_weight": cfg.source_weight},
                                            weight=cfg.knowledge_weight if cfg.knowledge_weight is not None
                                            else cfg.task.cost_weight)
        src = (X, U)
    weighted = spec.alpha_sweep or (spec.coupled and spec.has_learner)  # rlks, ks-*: an alpha_0
    if spec.coupled and spec.has_learner:
        alpha0 = cfg.ks_alpha0 if alpha0 is None else alpha0
    elif not weighted:
        alpha0 = None  # none, or pbrs's constant weight 1 (`mode_config`)
    tcfg = mode_config(tcfg, spec, alpha0)
    loop_cfg = LoopConfig(learner=tcfg, task=cfg.task, safety=cfg.safety, seed=agent_seed, guard=guarded,
                          fallback=mode_config(cfg.tuner, "naive") if guarded else None, person=cfg.person)
    tuner = None  # the loop builds the mode's tuner; two baselines prepare their own
    extra: dict[str, Any] = {}
    if spec.use is Use.PRETRAIN:
        tuner, extra["source_success"] = pretrain(config, agent_seed, src_seed)
    elif spec.use is Use.VALUE_INIT:
        tuner = ImpedanceTuner(prescribed, tcfg, False, seed=agent_seed, task=cfg.task)
        X, _ = src
        extra_dims = tcfg.dhdp.state_dim - 2
        for p in range(N_PHASES):
            u = np.random.default_rng(src_seed + p).uniform(-1, 1, size=(X.shape[0], 3))
            q = knowledge.value_for(p, X[:, p], u)
            xs = np.hstack([X[:, p], np.zeros((X.shape[0], extra_dims))])
            tuner.agent.fit_critic(xs, u, q / tcfg.value_scale, epochs=cfg.qinit_epochs, agent=p)
    queried = spec.query is not None  # rlks, pbrs: Q' (V') per update
    loop = TuningLoop(prescribed, loop_cfg, uses_knowledge=queried, tuner=tuner, model=model, library=library)
    fixed = prescribed * cfg.initial_scale if cfg.initial_scale is not None else None
    out = tune_subject(loop, target, np.random.default_rng(env_seed), cfg.init_noise, cfg.max_cycles,
                       knowledge if queried else None, fixed, record=experiment == "prosthesis_trajectories",
                       variability=cfg.variability, stride_seed=env_seed, truth_cycles=cfg.truth_cycles,
                       person_truth_cycles=cfg.person_truth_cycles)
    if library is not None:
        extra["source_chosen"] = library.name
        extra["source_switches"] = [[c.cycle, c.source] for c in library.history]
    if guarded:
        extra["guard_tripped_at"] = loop.guard.tripped_at if loop.guard is not None else None
    rec = {"experiment": experiment, "method": mode.name,
           "alpha0": alpha0 if weighted else None,
           "target": float(target), "run": run,
           "seed": seed, "success": out["success"], "samples": out["samples"], "episodes": out["trials"],
           "source_samples": cfg.source_samples if spec.use is not Use.NONE else 0,
           "wall_time": time.perf_counter() - t0, **{k: v for k, v in out.items() if k not in (
               "success", "samples", "trials")}, **extra}
    if knowledge is not None:
        rec["source_fit_mse"] = knowledge.meta.get("fit_mse")
    rec["plant_cycles"] = ProsthesisWalker.cycles_simulated - cycles0
    return rec


SOURCE_FIELDS = ("source_weight", "source_library", "library_noise", "source_samples", "model_ridge",
                 "model_fit", "source_design", "source_phase_shift", "ks_alpha0", "qinit_epochs",
                 "knowledge_weight")
"""The settings of the source and its knowledge: a mode that uses neither (naive, naive8) reads none
of them (`run_one`)."""


def job_config(method: str, cfg: ProsthesisConfig) -> dict[str, Any]:
    """The config a method's job carries: for a mode without a source (`Use.NONE`, no knowledge) the
    source's settings are the defaults, so that its run in two studies that differ only there is one
    job (`engine.job_key`; `rlks experiment all` runs it once). Its record is the same either way."""
    spec = resolve(method, "prosthesis").spec
    if spec.use is not Use.NONE or spec.uses_knowledge:
        return cfg.to_dict()
    default = ProsthesisConfig()
    return replace(cfg, **{k: getattr(default, k) for k in SOURCE_FIELDS}).to_dict()


def build_jobs(methods: list[str], alphas: list[float], targets: list[float], runs: int, seed: int,
               cfg: ProsthesisConfig) -> list[dict[str, Any]]:
    jobs = expand_jobs(methods, alphas, targets, runs, seed)
    configs = {m: job_config(m, cfg) for m in methods}
    return [job | {"config": configs[job["method"]]} for job in jobs]


def trajectory_jobs(methods: list[str], alphas: list[float], seed: int, cfg: ProsthesisConfig,
                    target: float = 0.08) -> list[dict[str, Any]]:
    """Fig. 7: target 0.08, every run starting 10 % above the prescribed impedance."""
    conf = replace(cfg, initial_scale=1.1).to_dict()
    return [{"method": m, "alpha0": a, "target": target, "run": 0, "seed": run_seed(seed, 0),
             "config": conf, "experiment": "prosthesis_trajectories"}
            for m in methods for a in (alphas if m == "rlks" else [None])]
