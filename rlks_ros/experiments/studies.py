"""`rlks experiment all`: every study the README reports, each a folder of `results/`, in one command.

A study is the `rlks experiment ...` command line that made its folder (the settings each folder's
`results.meta.json` records; a test holds the two together). `run_all` runs them one after the
other into ``OUT/<study>``, with the same engine options for all (``--jobs``, ``--backend``,
``--address``, ``--resume``) and, when given, the same ``--runs``; then it writes the tables of
`rlks report` to ``OUT/REPORT.md`` and the wall time of every study and of the whole to
``OUT/bench/experiment_all.json``.
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from rlks_ros import numerics

from .common import Timer, console
from .report import report

__all__ = ["STUDIES", "study_argv", "run_all", "TIMING_FILE", "SHARED_RECORDS"]

SHARED_RECORDS = "shared_records.jsonl"
"""The record store `run_all` shares between its studies (removed when all are written)."""

_CARTPOLE_MODES = "naive,model,ks-init,ks-guided,ks-init+guided,model+guard,ks-init+guided+guard"
_PROSTHESIS_GUARDED = "naive,ks-init,ks-init+guard,model,model+guard"
_PERSON = ("--variability", "1", "--person", "--truth", "--person-truth", "--source-cycles", "200",
           "--model-fit", "levels", "--source-design", "box")
"""A person whose strides vary typically, the loop for a person with its defaults, the truth in every
record, the source subject walking 200 cycles in the box of starts and its F_s fitted on their levels
(the product's: each chosen on the validation subjects, docs/prosthesis.md)."""
_WHOLE_BAND = ("--person-set", "estimate.guard_spread=null")
"""The guard band whole whatever the strides' spread, as the studies made before its scaling was
chosen had it."""
_PERSON_WALK = (*_PERSON[:9], "--person-set", "estimate.guard_band=0.2")
"""The same as the studies made before the box design and the 30 % guard band were chosen had it:
the source's random walk, a guard band of 20 %."""
_PERSON_EARLIER = (*_PERSON[:7], "--person-set", "estimate.guard_band=0", *_WHOLE_BAND)
"""The same as the studies made before the levels fit and the guard band were chosen had it: F_s on
the steps of the walk, no guard band."""
_PERSON_NOISE_FREE = ("--variability", "0", *_PERSON[2:4], *_PERSON[5:])
"""The same loop for a person on the deterministic plant (no person's mean to know: the noise-free
gait is the truth)."""
_PERSON_NOISE_FREE_WALK = ("--variability", "0", *_PERSON_WALK[2:4], *_PERSON_WALK[5:])
"""The same with the walk and the 20 % band."""
_PERSON_TWICE = ("--variability", "2", *_PERSON[2:])
"""The same at twice a typical variability (the source subject too)."""
_PERSON_MODES = "naive,naive8,ks-init,ks-init+guided,model"
"""The baselines, the control for the knowledge modes' input, and the modes that use the coupled F_s
best on the deterministic plant (the paper's modes and ks-guided at a typical variability: their own
study, with the paper's weight alpha_0 0.8 for RL-KS)."""
_PERSON_MODES_ADAPT = _PERSON_MODES + ",model-adapt"
"""The same and the model-based tuner that learns the subject's J (mode model-adapt)."""

_LIBRARY = "0.1,0.07,0.13"
"""A library of three source subjects, the product's usual one first (`tuning.library`)."""

_PERSON_SETTINGS = {
    "steps": _PERSON_EARLIER,
    "steps_guard_band_0.2": (*_PERSON[:7], "--person-set", "estimate.guard_band=0.2", *_WHOLE_BAND),
    "levels": (*_PERSON[:9], "--person-set", "estimate.guard_band=0", *_WHOLE_BAND),
    "levels_whole_band": (*_PERSON_WALK, *_WHOLE_BAND),
    "default": _PERSON_WALK,
    "noise_free_whole_band": (*_PERSON_NOISE_FREE_WALK, *_WHOLE_BAND),
    "noise_free_default": _PERSON_NOISE_FREE_WALK,
    **{f"adapt_after_{n}": (*_PERSON_WALK, "--person-set", f"adapt_after={n}") for n in (60, 100)},
    "source_box": (*_PERSON, "--person-set", "estimate.guard_band=0.2"),
    "source_box_band_0.3": _PERSON,
    "source_box_split_band": (*_PERSON, "--person-set", "estimate.guard_band=0.2", "--person-set",
                              "estimate.duration_band=0.3"),
}
"""Settings of the person's loop and knowledge compared on validation runs: F_s on the steps or on the
levels of the source's random walk, with no guard band, the 20 % band whole, or 20 % scaled by the
strides' spread (`EstimateConfig.guard_spread`; ``default``, the default before the box design), at a
typical variability and at none; the model-based tuner learning J once a run has walked 60 or 100
cycles without success (`PersonConfig.adapt_after`); the source's cycles for F_s drawn in the box of
starts instead of its random walk (`--source-design box`), with a guard band of 20 % and of 30 % (the
default since), and with 20 % on the peaks and 30 % on the durations (`EstimateConfig.duration_band`;
docs/prosthesis.md has the others measured the same way)."""
_SETTINGS_RUNS = {"seed101": ("--seed", "101", "--runs", "20", "--targets", "0.1,0.105"),
                  "seed102": ("--seed", "102", "--runs", "20", "--targets", "0.1,0.105"),
                  "seed100": ("--seed", "100", "--targets", "0.1,0.105"),
                  "away": ("--seed", "100", "--targets", "0.08,0.12")}
"""The validation runs of each setting: the source's weight and its neighbour with seeds of their own
(101 and 102, 20 runs per weight; 100, 10 runs), and two weights away from the source (seed 100)."""
_SETTINGS_MADE = {"steps": ("seed101", "seed102"), "steps_guard_band_0.2": ("seed101", "seed102"),
                  "levels": tuple(_SETTINGS_RUNS), "levels_whole_band": tuple(_SETTINGS_RUNS),
                  "default": tuple(_SETTINGS_RUNS), "noise_free_whole_band": ("seed101", "seed102"),
                  "noise_free_default": ("seed101", "seed102"),
                  "adapt_after_60": ("seed101",), "adapt_after_100": ("seed101",),
                  "source_box": tuple(_SETTINGS_RUNS), "source_box_band_0.3": tuple(_SETTINGS_RUNS),
                  "source_box_split_band": tuple(_SETTINGS_RUNS)}
"""Which validation runs each setting has (the step fit's at seed 100 and away are the earlier records
of `prosthesis_person_validation_source200` and `prosthesis_person_library_validation/single`)."""

STUDIES: dict[str, tuple[str, ...]] = {
    "gridworld": ("gridworld", "--oracle", "--wrong"),
    "gridworld_validation": ("gridworld", "--seed", "100", "--wrong"),
    "gridworld_classic": ("gridworld", "--targets", "classic", "--episodes", "300", "--oracle", "--wrong"),
    "cartpole": ("cartpole",),
    "cartpole_alpha_step": ("cartpole", "--methods", "naive,rlks", "--alpha-index", "step",
                            "--no-trajectories"),
    "cartpole_modes": ("cartpole", "--methods", _CARTPOLE_MODES, "--no-trajectories"),
    "cartpole_validation": ("cartpole", "--seed", "100", "--targets", "0.45,0.55", "--methods",
                            _CARTPOLE_MODES, "--no-trajectories"),
    "cartpole_wrong_knowledge": ("cartpole", "--flip-source-actions", "--methods",
                                 "naive,model,model+guard,ks-init,ks-init+guard,ks-init+guided,"
                                 "ks-init+guided+guard", "--no-trajectories"),
    "prosthesis": ("prosthesis",),
    "prosthesis_paper": ("prosthesis", "--learner", "paper", "--methods",
                         "naive,pretrained,rlks,pbrs,qinit"),
    "prosthesis_learner_ablation": ("ablation",),
    "prosthesis_mode_validation": ("ablation", "--modes"),
    "prosthesis_guard_validation": ("prosthesis", "--seed", "100", "--targets", "0.1,0.105", "--methods",
                                    "ks-init,ks-init+guard,model,model+guard", "--no-trajectories"),
    "prosthesis_slow_alpha": ("prosthesis", "--methods", "naive,rlks", "--alphas", "0.8", "--schedule",
                              "exponential:50", "--no-trajectories"),
    "prosthesis_unweighted_knowledge": ("prosthesis", "--knowledge-weight", "1", "--methods",
                                        "naive,rlks,pbrs,qinit", "--no-trajectories"),
    "prosthesis_wrong_knowledge": ("prosthesis", "--shift-source-phases", "1", "--methods",
                                   _PROSTHESIS_GUARDED, "--no-trajectories"),
    "prosthesis_outside": ("prosthesis", "--targets", "0.06,0.14", "--methods",
                           "naive,ks-init,ks-init+guided,model,ks-init+guard,model+guard",
                           "--no-trajectories"),
    "prosthesis_opposite_source/from_0.08": ("prosthesis", "--source-weight", "0.08", "--targets", "0.12",
                                             "--methods", _PROSTHESIS_GUARDED, "--no-trajectories"),
    "prosthesis_opposite_source/from_0.12": ("prosthesis", "--source-weight", "0.12", "--targets", "0.08",
                                             "--methods", _PROSTHESIS_GUARDED, "--no-trajectories"),
    "prosthesis_person_validation_source200": ("prosthesis", "--seed", "100", "--targets", "0.1,0.105",
                                               *_PERSON, "--methods", "naive,ks-init,ks-init+guided,model",
                                               "--no-trajectories"),
    "prosthesis_person": ("prosthesis", *_PERSON, "--methods", _PERSON_MODES, "--no-trajectories"),
    "prosthesis_person_noise_free": ("prosthesis", *_PERSON_NOISE_FREE, "--methods", _PERSON_MODES_ADAPT,
                                     "--no-trajectories"),
    "prosthesis_person_twice": ("prosthesis", *_PERSON_TWICE, "--methods", _PERSON_MODES,
                                "--no-trajectories"),
    "prosthesis_person_twice_settings/odd1_hold_scale": (
        "prosthesis", *_PERSON_TWICE, "--methods", "model", "--person-set", "odd_strides=1",
        "--person-set", "hold_scale=true", "--no-trajectories"),
    "prosthesis_person_paper_modes": ("prosthesis", *_PERSON_EARLIER, "--methods",
                                      "pretrained,rlks,pbrs,qinit,ks-guided", "--alphas", "0.8",
                                      "--no-trajectories"),
    "prosthesis_person_outside": ("prosthesis", *_PERSON, "--targets", "0.06,0.14", "--methods",
                                  "naive,ks-init,model,model+guard", "--no-trajectories"),
    "prosthesis_person_outside_library": ("prosthesis", *_PERSON_EARLIER, "--targets", "0.06,0.14",
                                          "--source-library", _LIBRARY, "--methods", "model",
                                          "--no-trajectories"),
    **{f"prosthesis_person_outside_nearest/from_{source}": (
        "prosthesis", *_PERSON_EARLIER, "--source-weight", source, "--targets", target, "--methods", "model",
        "--no-trajectories") for source, target in (("0.07", "0.06"), ("0.13", "0.14"))},
    **{f"prosthesis_person_envelope/{name}_band0.75": (
        "prosthesis", *seed, "--targets", targets, *_PERSON_EARLIER, "--safety-band", "0.75", "--methods",
        "model",
        "--no-trajectories") for name, seed, targets in (("outside", (), "0.06,0.14"),
                                                        ("validation", ("--seed", "100"), "0.08,0.12"))},
    **{f"prosthesis_person_library_validation/{name}": (
        "prosthesis", "--seed", "100", "--targets", "0.08,0.12", *_PERSON_EARLIER, *library, "--methods",
        "model",
        "--no-trajectories") for name, library in (
            ("single", ()), ("own", ("--source-library", _LIBRARY, "--library-noise", "own")),
            ("common", ("--source-library", _LIBRARY, "--library-noise", "common")))},
    "prosthesis_person_wrong_knowledge": ("prosthesis", *_PERSON, "--shift-source-phases", "1", "--runs", "4",
                                          "--methods", "naive,model,model+guard", "--no-trajectories"),
    **{f"prosthesis_person_settings/{name}_{runs}": (
        "prosthesis", *_SETTINGS_RUNS[runs], *settings, "--methods", "model", "--no-trajectories")
       for name, settings in _PERSON_SETTINGS.items() for runs in _SETTINGS_MADE[name]},
    "prosthesis_person_model_adapt/validation_seed100": (
        "prosthesis", "--seed", "100", "--targets", "0.1,0.105", *_PERSON_EARLIER, "--methods", "model-adapt",
        "--no-trajectories"),
    **{f"prosthesis_person_model_adapt/validation_seed{seed}": (
        "prosthesis", "--seed", str(seed), "--runs", "20", "--targets", "0.1,0.105", *_PERSON_EARLIER,
        "--methods", "model-adapt", "--no-trajectories") for seed in (101, 102)},
}
"""Study (its folder under results/) -> the arguments of `rlks experiment` that make it."""

TIMING_FILE = Path("bench") / "experiment_all.json"
"""Where `run_all` writes its wall times, under its output folder."""


def study_argv(name: str, out: Path, runs: int | None = None, engine: Sequence[str] = (),
               quick: bool = False) -> list[str]:
    """The full `rlks` command line of one study, writing to ``out/<name>``."""
    if name not in STUDIES:
        raise ValueError(f"study = {name!r} is not allowed: choose from {list(STUDIES)}")
    argv = ["experiment", *STUDIES[name], "--out", str(Path(out) / name), *engine]
    if runs is not None:
        argv += ["--runs", str(runs)]
    if quick:
        argv.append("--quick")
    return argv


def _shared_runs(out: Path, names: Sequence[str], distinct: int) -> dict[str, int]:
    """The records the studies wrote, and the ``distinct`` jobs behind them (a job two studies share
    is run once)."""
    from .common import load_results  # noqa: PLC0415

    records = sum(len(load_results(out / name)) for name in names)
    return {"records": records, "distinct_jobs": distinct, "shared": records - distinct}


def _workers(engine: Sequence[str]) -> int:
    """The worker processes the engine options ask for (``--jobs``; default the cores, at most 8)."""
    from .engine import default_workers  # noqa: PLC0415

    args = list(engine)
    return int(args[args.index("--jobs") + 1]) if "--jobs" in args else default_workers()


def _floor(done: Sequence[dict[str, Any]], wall_s: float, speed: dict[str, Any],
           workers: int) -> dict[str, Any]:
    """The plant-time floor of the whole run: the gait cycles its distinct jobs' runs simulated
    (``done``, each job once; `plant_cycles`) times a cycle's bare Bullet calls, over the workers;
    and the wall time's ratio to it."""
    cycles = sum(int(r.get("plant_cycles", 0)) for r in done)
    floor = cycles * speed["bare_seconds_per_cycle"] / workers
    return {"plant_cycles": cycles, "workers": workers, "seconds_per_cycle": speed["seconds_per_cycle"],
            "bare_seconds_per_cycle": speed["bare_seconds_per_cycle"], "floor_s": floor,
            "wall_over_floor": wall_s / floor if floor > 0 else None}


def run_all(run: Callable[[list[str]], int], out: Path, names: Sequence[str] | None = None,
            runs: int | None = None, engine: Sequence[str] = (), quick: bool = False) -> dict[str, Any]:
    """Run the studies ``names`` (default all, in `STUDIES` order) with ``run(argv)`` (the command
    line's dispatcher); returns what it writes to ``out/bench/experiment_all.json``."""
    names = list(STUDIES) if names is None else list(names)
    for n in names:
        if n not in STUDIES:
            raise ValueError(f"--only: study {n!r} is not allowed: choose from {list(STUDIES)}")
    out = Path(out)
    path = out / TIMING_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    from sim_nodes.prosthesis.sensitivity import benchmark_speed  # noqa: PLC0415 - the walker

    # the plant-time floor's yardstick, measured in this run: a gait cycle's bare Bullet calls
    speed = benchmark_speed(n_cycles=10 if quick else 40, repeats=1 if quick else 3)
    total = Timer()
    timing: dict[str, Any] = {"wall_time_s": None, "studies_s": {}, "runs": runs, "quick": quick,
                              "engine": list(engine), "cpus": os.cpu_count(), "machine": platform.machine(),
                              "python": platform.python_version(), "studies": names, "finished": None,
                              "numerics": numerics.fingerprint()}
    # a run that two studies both ask for (the same job, config and seed included) is run once
    shared = out / SHARED_RECORDS
    if "--resume" not in engine:
        shared.unlink(missing_ok=True)
    for i, name in enumerate(names, 1):
        console.rule(f"[bold]{i}/{len(names)} {name}[/]")
        t = Timer()
        code = run(study_argv(name, out, runs, [*engine, "--shared-records", str(shared)], quick))
        if code:
            raise RuntimeError(f"study {name!r} ended with exit status {code}")
        timing["studies_s"][name] = t.seconds()
        path.write_text(json.dumps(timing, indent=1) + "\n")  # a cut sweep still tells how far it got
    (out / "REPORT.md").write_text(report(out) + "\n")
    from .engine import RecordStore  # noqa: PLC0415

    distinct = list(RecordStore(shared, resume=True).done.values())  # every job run, once
    timing["shared_runs"] = _shared_runs(out, names, len(distinct))
    timing |= {"wall_time_s": total.seconds(), "finished": datetime.now(UTC).isoformat(timespec="seconds")}
    timing |= _floor(distinct, timing["wall_time_s"], speed, _workers(engine))
    shared.unlink(missing_ok=True)
    path.write_text(json.dumps(timing, indent=1) + "\n")
    console.print(f"all studies: {timing['wall_time_s']:.0f} s; tables {out / 'REPORT.md'}, times {path}")
    return timing
