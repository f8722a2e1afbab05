"""`rlks`: experiments, benchmarks and the tuning session from the command line."""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

from rlks_ros.interrupts import install_sigterm, interrupted, stop_requested

__all__ = ["main"]


def _floats(s: str) -> list[float]:
    try:
        return [float(v) for v in s.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a comma-separated list of numbers") from None


def _positive(s: str) -> int:
    v = int(s)
    if v < 1:
        raise argparse.ArgumentTypeError(f"{s!r} must be an integer >= 1")
    return v


def _common(p: argparse.ArgumentParser, default_out: str) -> None:
    from rlks_ros.experiments.common import default_workers

    p.add_argument("--runs", type=_positive, default=10, help="runs per method and target (default 10)")
    p.add_argument("--seed", type=int, default=0,
                   help="experiment seed; run r uses a seed derived from (seed, r)")
    p.add_argument("--out", type=Path, default=Path(default_out),
                   help=f"output folder (default {default_out})")
    p.add_argument("--jobs", type=_positive, default=default_workers(),
                   help="worker processes (default: cores)")
    p.add_argument("--methods", default=None, help="comma-separated subset of the methods")
    p.add_argument("--alphas", type=_floats, default=[0.5, 0.8],
                   help="alpha_0 values of rlks (default 0.5,0.8)")
    p.add_argument("--quick", action="store_true", help="a small, fast version (smoke test)")
    _engine_options(p)


def _engine_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="where the runs execute: local processes (default) or Ray tasks (pip install "
                        "-e '.[ray]'); the same records either way")
    p.add_argument("--address", default=None,
                   help="with --backend ray: an existing Ray cluster (e.g. auto, ray://head:10001); "
                        "default: a local Ray with --jobs CPUs")
    p.add_argument("--resume", action="store_true",
                   help="reuse the finished runs in OUT/records.jsonl (an interrupted sweep goes on)")


def _engine(args: argparse.Namespace) -> object:
    """The runs' engine from the common options (`experiments.engine.Engine`); its record store
    (OUT/records.jsonl) is removed once the results are written (`_finished`)."""
    from rlks_ros.experiments.engine import RECORDS_FILE, Engine, RecordStore

    return Engine(workers=args.jobs, backend=args.backend, address=args.address,
                  store=RecordStore(Path(args.out) / RECORDS_FILE, resume=args.resume))


def _finished(args: argparse.Namespace) -> int:
    """The sweep is written to results.json: nothing left to resume."""
    from rlks_ros.experiments.engine import RECORDS_FILE

    (Path(args.out) / RECORDS_FILE).unlink(missing_ok=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from rlks_ros.experiments.common import default_workers

    ap = argparse.ArgumentParser(prog="rlks", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    sub.add_parser("run", help="the main job on its embedded default: a tuning session (= rlks session)")
    demo = sub.add_parser("demo", help="short demonstrations")
    demo.add_argument("which", choices=["cartpole"], help="cartpole: naive vs RL-KS on a 0.6 m pole")

    exp = sub.add_parser("experiment", help="reproduce a paper experiment")
    esub = exp.add_subparsers(dest="experiment", required=True)
    g = esub.add_parser("gridworld", help="windy gridworld, Fig. 2")
    _common(g, "out/gridworld")
    g.add_argument("--targets", default="wind,size", help="task changes: wind,size (default both)")
    g.add_argument("--episodes", type=_positive, default=None, help="episodes per run (default 200)")
    g.add_argument("--oracle", action="store_true", help="also run with the target's own Q* as knowledge")
    g.add_argument("--wrong", action="store_true",
                   help="also run with wrong knowledge (the source's goal moved), with and without the guard")
    c = esub.add_parser("cartpole", help="cart-pole with a changed pole length, Figs. 4-5")
    _common(c, "out/cartpole")
    c.add_argument("--targets", type=_floats, default=None, help="half pole lengths (m), default 0.3,...,0.7")
    c.add_argument("--max-trials", type=_positive, default=None, help="trials per run (default 1000)")
    c.add_argument("--success-steps", type=_positive, default=None, help="steps of a successful trial (6000)")
    c.add_argument("--alpha-index", choices=["trial", "step"], default=None,
                   help="what i of alpha_i counts (default trial)")
    c.add_argument("--no-trajectories", action="store_true", help="skip the Fig. 5 runs")
    c.add_argument("--flip-source-actions", action="store_true",
                   help="deliberately wrong knowledge: F_s fitted to source actions logged with the "
                        "opposite sign")

    pr = esub.add_parser("prosthesis", help="knee-prosthesis tuning across body weights, Figs. 6-7")
    _common(pr, "out/prosthesis")
    pr.add_argument("--targets", type=_floats, default=None, help="body weights, default 0.08,...,0.12")
    pr.add_argument("--max-cycles", type=_positive, default=None, help="gait cycles per run (default 200)")
    pr.add_argument("--no-trajectories", action="store_true", help="skip the Fig. 7 runs")
    pr.add_argument("--schedule", default=None, metavar="NAME[:PARAM]",
                    help="alpha schedule of rlks/pbrs, e.g. power (default) or exponential:50 (half-life)")
    pr.add_argument("--knowledge-weight", type=float, default=None, metavar="W",
                    help="w of Q' = w ||F_s||^2 (default: the stage cost's weight, 25; 1 = unweighted)")
    pr.add_argument("--learner", choices=["fixed", "paper"], default="fixed",
                    help="the learner's settings: fixed (default) or paper (the paper-literal dHDP)")
    pr.add_argument("--source-weight", type=float, default=None,
                    help="body weight of the source subject whose knowledge is used (default 0.10)")
    pr.add_argument("--shift-source-phases", type=int, default=0, metavar="N",
                    help="deliberately wrong knowledge: the source's steps logged with their phases "
                         "shifted by N")

    ab = esub.add_parser("ablation", help="the prosthesis learner from the paper's to the fixed one, "
                         "one fix at a time, on the source and validation weights")
    ab.add_argument("--runs", type=_positive, default=10, help="runs per variant and weight (default 10)")
    ab.add_argument("--out", type=Path, default=Path("out/prosthesis_learner_ablation"))
    ab.add_argument("--jobs", type=_positive, default=default_workers(),
                    help="worker processes (default: cores)")
    ab.add_argument("--quick", action="store_true", help="a small, fast version (smoke test)")
    ab.add_argument("--modes", action="store_true",
                    help="the knowledge modes (naive, rlks, ks-*, model) instead of the learner's fixes")
    _engine_options(ab)

    al = esub.add_parser("all", help="every study the README reports, one folder each, then the "
                         "tables (OUT/REPORT.md) and the wall times (OUT/bench/experiment_all.json)")
    al.add_argument("--runs", type=_positive, default=None,
                    help="runs per method and target in every study (default: each study's own, 10)")
    al.add_argument("--out", type=Path, default=Path("results"), help="output folder (default results)")
    al.add_argument("--jobs", type=_positive, default=None, help="worker processes (default: cores)")
    al.add_argument("--quick", action="store_true", help="every study in its small, fast version")
    al.add_argument("--only", default=None, help="comma-separated subset of the studies")
    al.add_argument("--list", action="store_true", help="print the studies and their commands, run nothing")
    _engine_options(al)

    pl = sub.add_parser("plot", help="redraw the figures of a results.json")
    pl.add_argument("results", type=Path)
    pl.add_argument("--out", type=Path, default=None)

    rp = sub.add_parser("report", help="markdown tables from results.json files")
    rp.add_argument("results", type=Path, help="a results.json or a folder searched for them")

    b = sub.add_parser("bench", help="benchmarks (results written to files)")
    bsub = b.add_subparsers(dest="bench", required=True)
    bc = bsub.add_parser("cartpole", help="RL-KS / naive samples per target, success, wall and step times")
    bc.add_argument("--runs", type=_positive, default=10)
    bc.add_argument("--seed", type=int, default=0)
    bc.add_argument("--targets", type=_floats, default=[0.3, 0.4, 0.5, 0.6, 0.7])
    bc.add_argument("--jobs", type=_positive, default=None)
    bc.add_argument("--out", type=Path, default=Path("out/bench"))
    bc.add_argument("--quick", action="store_true")
    bg = bsub.add_parser("gait", help="gait cycles per second of the PyBullet walker; --sensitivity report")
    bg.add_argument("--cycles", type=_positive, default=60)
    bg.add_argument("--sensitivity", action="store_true", help="also the +-20 %% sensitivity report")
    bg.add_argument("--out", type=Path, default=Path("out/bench"))
    bs = bsub.add_parser("steps", help="agent step time per mode (cart-pole) and tuner decision time "
                         "per mode (prosthesis), merged into bench_cartpole.json / bench_gait.json")
    bs.add_argument("--out", type=Path, default=Path("out/bench"))
    bs.add_argument("--quick", action="store_true")

    from rlks_ros.app.cli_ros import add_ros_commands

    add_ros_commands(sub, bsub)
    return ap


def main(argv: list[str] | None = None) -> int:
    """SIGTERM, like Ctrl-C, ends any command cleanly (exit 0), also while it is still importing;
    a session closes its bag and prints its summary first."""
    install_sigterm()
    try:
        return _dispatch(build_parser().parse_args(argv))
    except ValueError as e:
        print(f"rlks: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return interrupted()
    except Exception:
        if not stop_requested():
            raise
        return interrupted()  # e.g. an import cut short by the signal


def _dispatch(args: argparse.Namespace) -> int:
    from rlks_ros.app.cli_ros import dispatch_ros
    from rlks_ros.experiments.common import parse_methods

    handled = dispatch_ros(args)
    if handled is not None:
        return handled

    if args.command == "run":
        from rlks_ros.app.session import SessionConfig, run_session

        return interrupted() if run_session(SessionConfig(), progress=True).interrupted else 0
    if args.command == "demo":
        from rlks_ros.experiments.demo import cartpole_demo

        cartpole_demo()
        return 0
    if args.command == "experiment" and args.experiment == "gridworld":
        from rlks_ros.experiments import gridworld as gw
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
    if args.command == "experiment" and args.experiment == "cartpole":
        from rlks_ros.experiments import cartpole as cp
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
    if args.command == "experiment" and args.experiment == "prosthesis":
        from rlks_ros.experiments import prosthesis as pr
        from rlks_ros.experiments.runner import run_prosthesis
        from rlks_ros.tuning.learner import TunerConfig

        cfg = pr.ProsthesisConfig(tuner=TunerConfig.preset(args.learner))
        if args.quick:
            cfg = replace(cfg, max_cycles=30, source_samples=15)
        if args.max_cycles:
            cfg = replace(cfg, max_cycles=args.max_cycles)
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
        methods = (list(pr.PROSTHESIS_METHODS) if args.methods is None
                   else parse_methods(args.methods, pr.ALLOWED_METHODS))
        run_prosthesis(runs, args.seed, targets, args.out, _engine(args), methods,
                       args.alphas, cfg, trajectories=not args.no_trajectories)
        return _finished(args)
    if args.command == "experiment" and args.experiment == "ablation":
        from rlks_ros.experiments.runner import run_ablation

        if args.modes and args.out == Path("out/prosthesis_learner_ablation"):
            args.out = Path("out/prosthesis_mode_validation")
        run_ablation(1 if args.quick and args.runs == 10 else args.runs, args.out, _engine(args),
                     quick=args.quick, modes=args.modes)
        return _finished(args)
    if args.command == "experiment" and args.experiment == "all":
        from rlks_ros.experiments.studies import STUDIES, run_all

        if args.list:
            for name, argv in STUDIES.items():
                print(f"{name}: rlks experiment {' '.join(argv)}")
            return 0
        engine = ["--backend", args.backend, *(["--address", args.address] if args.address else []),
                  *(["--jobs", str(args.jobs)] if args.jobs else []), *(["--resume"] if args.resume else [])]
        names = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
        run_all(lambda argv: _dispatch(build_parser().parse_args(argv)), args.out, names, args.runs,
                engine, args.quick)
        return 0
    if args.command == "plot":
        from rlks_ros.experiments.common import console, load_results
        from rlks_ros.experiments.plots import draw_all

        out = args.out or (args.results if args.results.is_dir() else args.results.parent)
        for p in draw_all(load_results(args.results), out):
            console.print(f"plot: {p}")
        return 0
    if args.command == "report":
        from rlks_ros.experiments.report import report

        print(report(args.results))
        return 0
    if args.command == "bench" and args.bench == "gait":
        from rlks_ros.app.bench import bench_gait

        bench_gait(args.out, args.cycles, args.sensitivity)
        return 0
    if args.command == "bench" and args.bench == "steps":
        from rlks_ros.app.bench import bench_steps

        bench_steps(args.out, quick=args.quick)
        return 0
    if args.command == "bench" and args.bench == "cartpole":
        from rlks_ros.app.bench import bench_cartpole

        bench_cartpole(args.runs, args.seed, args.targets, args.out, args.jobs, args.quick)
        return 0
    raise ValueError(f"unknown command {args.command!r}")


if __name__ == "__main__":
    raise SystemExit(main())
