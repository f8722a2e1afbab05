"""The handlers of the `rlks` commands, one function each (the table is `rlks_ros.app.cli.COMMANDS`).

Each takes the parsed arguments and returns the exit code; it imports what it needs when it runs,
so `rlks --help` stays fast. Bad input is a ValueError naming the option.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from rlks_ros.interrupts import interrupted


def _engine(args: argparse.Namespace) -> object:
    """The runs' engine from the common options (`experiments.engine.Engine`); its record store
    (OUT/records.jsonl) is removed once the results are written (`_finished`)."""
    from rlks_ros.experiments.engine import RECORDS_FILE, Engine, RecordStore

    shared = getattr(args, "shared_records", None)
    return Engine(workers=args.jobs, backend=args.backend, address=args.address,
                  store=RecordStore(Path(args.out) / RECORDS_FILE, resume=args.resume),
                  shared=RecordStore(shared, resume=True) if shared is not None else None)


def _finished(args: argparse.Namespace) -> int:
    """The sweep is written to results.json: nothing left to resume."""
    from rlks_ros.experiments.engine import RECORDS_FILE

    (Path(args.out) / RECORDS_FILE).unlink(missing_ok=True)
    return 0


def _bag(args: argparse.Namespace) -> Path:
    """The BAG argument, which must name an existing file."""
    if not args.bag.is_file():
        raise ValueError(f"bag {str(args.bag)!r} does not exist")
    return args.bag


def run(args: argparse.Namespace) -> int:
    """`rlks run`: the main job on its embedded default (= `rlks session`)."""
    from rlks_ros.app.session import SessionConfig, run_session

    return interrupted() if run_session(SessionConfig(), progress=True).interrupted else 0


def demo(args: argparse.Namespace) -> int:
    """`rlks demo cartpole`."""
    from rlks_ros.experiments.demo import cartpole_demo

    cartpole_demo()
    return 0


def experiment_gridworld(args: argparse.Namespace) -> int:
    """`rlks experiment gridworld`: the windy gridworld (Fig. 2)."""
    from rlks_ros.experiments import gridworld as gw
    from rlks_ros.experiments.common import parse_methods
    from rlks_ros.experiments.runner import run_gridworld

    cfg = gw.GridworldConfig()
    if args.quick:
        cfg = replace(cfg, episodes=60, n_tasks=3, source_episodes=300)
    if args.episodes:
        cfg = replace(cfg, episodes=args.episodes)
    changes = [c.strip() for c in args.targets.split(",") if c.strip()]
    bad = [c for c in changes if c not in gw.TASK_CHANGES]
    if bad:
        raise ValueError(f"--targets = {args.targets!r}: {bad} not allowed; "
                         f"choose from {gw.TASK_CHANGES}")
    methods = (list(gw.DEFAULT_METHODS) if args.methods is None
               else parse_methods(args.methods, gw.METHODS_GRIDWORLD))
    run_gridworld(3 if args.quick and args.runs == 10 else args.runs, args.seed, changes, args.out,
                  _engine(args), methods, args.alphas, cfg, oracle=args.oracle, wrong=args.wrong)
    return _finished(args)


def experiment_cartpole(args: argparse.Namespace) -> int:
    """`rlks experiment cartpole`: the changed pole length (Figs. 4-5)."""
    from rlks_ros.experiments import cartpole as cp
    from rlks_ros.experiments.common import parse_methods
    from rlks_ros.experiments.runner import quick_cartpole, run_cartpole

    cfg = cp.CartPoleConfig()
    if args.quick:
        cfg = quick_cartpole(cfg)
    if args.max_trials:
        cfg = replace(cfg, max_trials=args.max_trials)
    if args.success_steps:
        cfg = replace(cfg, success_steps=args.success_steps)
    if args.alpha_index:
        cfg = replace(cfg, dhdp=replace(cfg.dhdp, alpha_index=args.alpha_index))
    targets = args.targets or ([0.4, 0.6] if args.quick else list(cp.TARGETS))
    for t in targets:
        if not 0.05 <= t <= 5.0:
            raise ValueError(f"--targets: half pole length {t!r} m is not allowed: use 0.05 .. 5.0 m")
    runs = 2 if args.quick and args.runs == 10 else args.runs
    if args.flip_source_actions:
        cfg = replace(cfg, source_action_sign=-1.0)
    methods = parse_methods(args.methods, cp.ALLOWED_METHODS)
    if args.methods is None:
        methods = list(cp.PAPER_METHODS)  # the knowledge modes: --methods naive,ks-init,...,model
    run_cartpole(runs, args.seed, targets, args.out, _engine(args), methods,
                 args.alphas, cfg, trajectories=not args.no_trajectories,
                 trajectory_steps=1000 if args.quick else 5000)
    return _finished(args)


def person_settings(person: Any, items: list[str]) -> Any:
    """``person`` (a `tuning.loop.PersonConfig`) with ``KEY=VALUE`` settings (``estimate.KEY`` for
    its `tuning.estimate.EstimateConfig`); the value is read as YAML. ValueError naming the key."""
    import yaml

    for item in items:
        key, sep, text = item.partition("=")
        target = person.estimate if key.startswith("estimate.") else person
        name = key.removeprefix("estimate.")
        allowed = [f.name for f in dataclasses.fields(target) if f.name != "estimate"]
        if not sep or name not in allowed:
            prefix = "estimate." if target is person.estimate else ""
            raise ValueError(f"--person-set {item!r} is not allowed: KEY=VALUE with KEY one of "
                             f"{[prefix + a for a in allowed]} (estimate.* for the estimate)")
        value, now = yaml.safe_load(text), getattr(target, name)
        if isinstance(value, list):
            value = tuple(value)
        numeric = isinstance(now, float) and isinstance(value, int) and not isinstance(value, bool)
        if not (numeric or now is None or value is None or type(value) is type(now)):
            raise ValueError(f"--person-set {item!r} is not allowed: {key} is a {type(now).__name__} "
                             f"(now {now!r}), not a {type(value).__name__}")
        if numeric:
            value = float(value)
        try:
            if target is person.estimate:
                person = replace(person, estimate=replace(person.estimate, **{name: value}))
            else:
                person = replace(person, **{name: value})
        except TypeError as exc:  # e.g. a number field given null, or an optional one a word
            raise ValueError(f"--person-set {item!r} is not allowed: {key} (now {now!r}): {exc}") from None
    return person


def experiment_prosthesis(args: argparse.Namespace) -> int:
    """`rlks experiment prosthesis`: impedance tuning across body weights (Figs. 6-7)."""
    from rlks_ros.experiments import prosthesis as pr
    from rlks_ros.experiments.common import parse_methods
    from rlks_ros.experiments.runner import run_prosthesis
    from rlks_ros.tuning.learner import TunerConfig
    from rlks_ros.tuning.loop import PersonConfig

    if not 0.0 <= args.variability <= 5.0:
        raise ValueError(f"--variability = {args.variability!r} is not allowed: use 0 .. 5")
    order = {"act_first": False} if args.learn_first else {}
    cfg = pr.ProsthesisConfig(tuner=TunerConfig.preset(args.learner, **order), variability=args.variability,
                              person=PersonConfig() if args.person else None,
                              truth_cycles=3 if args.truth else 0,
                              person_truth_cycles=pr.PERSON_TRUTH_CYCLES if args.person_truth else 0)
    if args.person_truth and not args.variability:
        raise ValueError("--person-truth is the truth about strides that vary: give --variability > 0 too")
    if args.confidence is not None:
        if cfg.person is None:
            raise ValueError("--confidence is the success rule of the loop for a person: give --person too")
        if not 0.5 <= args.confidence < 1.0:
            raise ValueError(f"--confidence = {args.confidence!r} is not allowed: 0.5 <= P < 1")
        cfg = replace(cfg, person=replace(cfg.person, estimate=replace(cfg.person.estimate,
                                                                      confidence=args.confidence)))
    if args.person_set:
        if cfg.person is None:
            raise ValueError("--person-set sets the loop for a person: give --person too")
        cfg = replace(cfg, person=person_settings(cfg.person, args.person_set))
    if args.quick:
        cfg = pr.quick_config(cfg, max_cycles=30)
    if args.max_cycles:
        cfg = replace(cfg, max_cycles=args.max_cycles)
    if args.source_cycles:
        cfg = replace(cfg, source_samples=args.source_cycles)
    if args.model_fit:
        cfg = replace(cfg, model_fit=args.model_fit)
    if args.source_design:
        cfg = replace(cfg, source_design=args.source_design)
    if args.knowledge_weight is not None:
        if not (math.isfinite(args.knowledge_weight) and args.knowledge_weight > 0):
            raise ValueError(f"--knowledge-weight = {args.knowledge_weight!r} is not allowed: > 0")
        cfg = replace(cfg, knowledge_weight=args.knowledge_weight)
    if args.schedule:
        from rlks_ros.core.shaping import SCHEDULES

        name, _, param = args.schedule.partition(":")
        if name not in SCHEDULES:
            raise ValueError(f"--schedule = {args.schedule!r}: {name!r} not allowed; choose from "
                             f"{sorted(SCHEDULES)}")
        cfg = replace(cfg, tuner=replace(cfg.tuner, schedule=name,
                                         schedule_param=float(param) if param else None))
    targets = args.targets or ([0.08] if args.quick else list(pr.TARGETS))
    for t in targets:
        if not 0.05 <= t <= 0.15:
            raise ValueError(f"--targets: body weight {t!r} is not allowed: use 0.05 .. 0.15")
    runs = 1 if args.quick and args.runs == 10 else args.runs
    if args.shift_source_phases % 4:
        cfg = replace(cfg, source_phase_shift=int(args.shift_source_phases % 4))
    if args.source_weight is not None:
        if not 0.05 <= args.source_weight <= 0.15:
            raise ValueError(f"--source-weight = {args.source_weight!r} is not allowed: use 0.05 .. 0.15")
        cfg = replace(cfg, source_weight=args.source_weight)
    if args.safety_band is not None:
        try:
            cfg = replace(cfg, safety=replace(cfg.safety, band=args.safety_band))
        except ValueError as exc:
            raise ValueError(f"--safety-band: {exc}") from None
    if args.source_library:
        for w in args.source_library:
            if not 0.05 <= w <= 0.15:
                raise ValueError(f"--source-library: body weight {w!r} is not allowed: use 0.05 .. 0.15")
        if len(set(args.source_library)) != len(args.source_library):
            raise ValueError(f"--source-library = {args.source_library}: each body weight once")
        cfg = replace(cfg, source_library=tuple(args.source_library))
    if args.library_noise:
        if not args.source_library:
            raise ValueError("--library-noise sets the library's selector: give --source-library too")
        cfg = replace(cfg, library_noise=args.library_noise)
    methods = (list(pr.PROSTHESIS_METHODS) if args.methods is None
               else parse_methods(args.methods, pr.ALLOWED_METHODS))
    run_prosthesis(runs, args.seed, targets, args.out, _engine(args), methods,
                   args.alphas, cfg, trajectories=not args.no_trajectories)
    return _finished(args)


def experiment_ablation(args: argparse.Namespace) -> int:
    """`rlks experiment ablation [--modes]`."""
    from rlks_ros.experiments.runner import run_ablation

    if args.modes and args.out == Path("out/prosthesis_learner_ablation"):
        args.out = Path("out/prosthesis_mode_validation")
    run_ablation(1 if args.quick and args.runs == 10 else args.runs, args.out, _engine(args),
                 quick=args.quick, modes=args.modes, learn_first=args.learn_first)
    return _finished(args)


def experiment_all(args: argparse.Namespace) -> int:
    """`rlks experiment all`: every study behind results/."""
    from rlks_ros.experiments.studies import STUDIES, run_all, study_argv

    if args.list:
        for name in STUDIES:
            print(f"{name}: rlks {' '.join(study_argv(name, args.out))}")
        return 0
    engine = ["--backend", args.backend, *(["--address", args.address] if args.address else []),
              *(["--jobs", str(args.jobs)] if args.jobs else []), *(["--resume"] if args.resume else [])]
    names = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
    from rlks_ros.app.cli import build_parser, dispatch

    run_all(lambda argv: dispatch(build_parser().parse_args(argv)), args.out, names, args.runs,
            engine, args.quick)
    return 0


def plot(args: argparse.Namespace) -> int:
    """`rlks plot RESULTS`."""
    from rlks_ros.experiments.common import console, load_results
    from rlks_ros.experiments.plots import draw_all

    out = args.out or (args.results if args.results.is_dir() else args.results.parent)
    for p in draw_all(load_results(args.results), out):
        console.print(f"plot: {p}")
    return 0


def report(args: argparse.Namespace) -> int:
    """`rlks report RESULTS [--docs MD ... [--check]]`."""
    if args.docs:
        from rlks_ros.experiments import docs

        if args.check:
            bad = docs.stale(args.docs, args.results)
            print("\n".join(bad) if bad else "every generated table matches the records")
            return 1 if bad else 0
        for f in docs.update(args.docs, args.results):
            print(f"updated: {f}")
        return 0
    from rlks_ros.experiments.report import report

    print(report(args.results))
    return 0


def bench_gait(args: argparse.Namespace) -> int:
    """`rlks bench gait`."""
    from rlks_ros.app.bench import bench_gait

    bench_gait(args.out, args.cycles, args.sensitivity, args.quick, args.solver)
    return 0


def bench_stream(args: argparse.Namespace) -> int:
    """`rlks bench stream`."""
    from rlks_ros.app.bench import bench_stream

    bench_stream(args.out, args.cycles)
    return 0


def bench_steps(args: argparse.Namespace) -> int:
    """`rlks bench steps`."""
    from rlks_ros.app.bench import bench_steps

    bench_steps(args.out, quick=args.quick)
    return 0


def bench_cartpole(args: argparse.Namespace) -> int:
    """`rlks bench cartpole`."""
    from rlks_ros.app.bench import bench_cartpole

    bench_cartpole(args.runs, args.seed, args.targets, args.out, args.jobs, args.quick)
    return 0


def session(args: argparse.Namespace) -> int:
    """`rlks session`: every node in one process, recorded to MCAP."""
    from rlks_ros.app.session import SessionConfig, run_session

    mode = {"mode": args.mode} if args.mode else {}
    cfg = SessionConfig(
        **mode, target_weight=args.target_weight, source_weight=args.source_weight, alpha0=args.alpha0,
        cycles=args.cycles, seed=args.seed, knowledge=args.knowledge,
        knowledge_samples=args.knowledge_samples, real_time_factor=args.real_time_factor,
        init_noise=args.init_noise, variability=args.variability, person=not args.paper_loop,
        stream=args.stream, namespace=args.namespace,
        bag=args.bag, step=args.step,
        knowledge_timeout=args.knowledge_timeout, stop_on_success=not args.no_stop_on_success,
        discovery=args.discovery, live=args.live)
    result = run_session(cfg, progress=not args.quiet)
    # an interrupted session (Ctrl-C, SIGTERM) is a clean exit too: bag closed, summary shown
    return interrupted() if result.interrupted else 0


def replay(args: argparse.Namespace) -> int:
    """`rlks replay BAG [--retune]`."""
    _bag(args)
    if args.retune:
        from rlks_ros.app.replay import retune

        kn = None
        if args.knowledge:
            from rlks_ros.core.knowledge import load_knowledge

            kn = load_knowledge(args.knowledge)
        report = retune(args.bag, knowledge=kn)
        sys.stdout.write(json.dumps(report.to_dict(), indent=2) + "\n" if args.json else report.format())
        return 0 if report.identical else 1
    from rlks_ros.app.replay import replay

    replay(args.bag, fast=args.fast, rate=args.rate, topics=args.topics, out=sys.stdout.write)
    return 0


def launch(args: argparse.Namespace) -> int:
    """`rlks launch`: the nodes as supervised processes."""
    from rlks_ros.app.launch import LaunchConfig, launch

    return launch(LaunchConfig(namespaces=tuple(args.namespace or ["/subject1"]),
                               params_files=tuple(args.params_file), cycles=args.cycles,
                               bag_dir=args.bag_dir, discovery=args.discovery, knowledge=args.knowledge,
                               stream=args.stream))


def bag_plot(args: argparse.Namespace) -> int:
    """`rlks bag plot BAG`."""
    from rlks_ros.app.session_plot import plot_session

    _bag(args)
    print(plot_session(args.bag, args.out))
    return 0


def knowledge_build(args: argparse.Namespace) -> int:
    """`rlks knowledge build LIBRARY [--weight W | --bag BAG] [--name N]`."""
    from rlks_ros.app.knowledge import add_to_library, library_source

    if not (math.isfinite(args.variability) and 0 <= args.variability <= 3):
        raise ValueError(f"--variability = {args.variability!r} is not allowed: use 0 .. 3")
    if args.bag and not Path(args.bag).is_file():
        raise ValueError(f"--bag = {args.bag!r}: no such file")
    source = library_source(args.name, args.weight, args.bag, args.samples, args.seed, args.variability)
    library = add_to_library(args.library, source)
    print(f"{args.library}: source {source.meta['name']!r} ({source.fingerprint()}) added; "
          f"{len(library)} sources: {', '.join(library.names)}")
    return 0


def knowledge_list(args: argparse.Namespace) -> int:
    """`rlks knowledge list LIBRARY`."""
    from rlks_ros.app.knowledge import library_rows
    from rlks_ros.core.knowledge import KnowledgeLibrary, load_knowledge

    if not args.library.is_file():
        raise ValueError(f"library = {str(args.library)!r}: no such file")
    library = load_knowledge(args.library)
    if not isinstance(library, KnowledgeLibrary):
        raise ValueError(f"{str(args.library)!r} holds {library.kind} knowledge, not a library "
                         "(rlks knowledge build makes one)")
    rows = library_rows(library)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for i, r in enumerate(rows):
        print(f"{i}{'*' if i == 0 else ' '} {r['name']:<12} {r['version']}  {r['source']}")
    print("* the source a tuner starts with")
    return 0


def bag_info(args: argparse.Namespace) -> int:
    """`rlks bag info BAG`."""
    from rlks_ros import bag

    _bag(args)
    summary = bag.info(args.bag)
    print(json.dumps(summary, indent=2) if args.json else bag.format_info(summary))
    return 0


def bench_ros(args: argparse.Namespace) -> int:
    """`rlks bench ros`."""
    from rlks_ros.app.bench_ros import bench_ros

    bench_ros(args.out, latency_cycles=args.cycles, session_cycles=args.session_cycles, seed=args.seed,
              period_s=args.period)
    return 0
