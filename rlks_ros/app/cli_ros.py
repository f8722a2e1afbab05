"""The ROS 2 side of the `rlks` command line (session, replay, bag info, bench ros).

- ``rlks session [--step] [--target-weight 0.08] [--source-weight 0.10] [--alpha0 0.8]
  [--cycles 200] [--seed 0] [--knowledge FILE|BAG] [--real-time-factor 0] [--namespace NS]
  [--bag NAME|PATH]``: every node in one process, recorded to ``bags/<name>.mcap``;
- ``rlks replay BAG [--fast] [--rate R] [--topics T ...]``: republish a bag;
  ``rlks replay BAG --retune``: feed its gait_features to a fresh tuner, compare the commands;
- ``rlks bag info BAG``: topics, counts, duration;
- ``rlks bench ros``: tuner latency and session cycles per second -> out/bench/bench_ros.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from rlks_ros.contract import BODY_WEIGHT_RANGE
from rlks_ros.interrupts import interrupted
from rlks_ros.modes import PRODUCT_MODE, names

__all__ = ["add_ros_commands", "dispatch_ros"]


def _weight(s: str) -> float:
    v = float(s)
    lo, hi = BODY_WEIGHT_RANGE
    if not lo <= v <= hi:
        raise argparse.ArgumentTypeError(f"{s!r}: body weight must be in {lo} .. {hi} (normalised)")
    return v


def _alpha(s: str) -> float:
    v = float(s)
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"{s!r}: alpha0 must be in [0, 1) (0 = naive)")
    return v


def _positive(s: str) -> int:
    v = int(s)
    if v < 1:
        raise argparse.ArgumentTypeError(f"{s!r} must be an integer >= 1")
    return v


def _nonneg(s: str) -> float:
    v = float(s)
    if not 0.0 <= v <= 100.0:
        raise argparse.ArgumentTypeError(f"{s!r} must be in 0 .. 100")
    return v


def add_ros_commands(sub: Any, bench_sub: Any) -> None:
    """Add the ROS subcommands to the `rlks` parser (`sub`) and to `rlks bench` (`bench_sub`)."""
    s = sub.add_parser("session", help="a tuning session: all nodes in one process, recorded to MCAP",
                       description="Gait sim, tuner, knowledge server and recorder on one executor. "
                       "Default: knowledge from the simulated source subject 0.10, target 0.08, "
                       f"the product's mode ({PRODUCT_MODE}), until success or 200 cycles.")
    s.add_argument("--target-weight", type=_weight, default=0.08, help="target body weight (0.08)")
    s.add_argument("--source-weight", type=_weight, default=0.10,
                   help="source body weight of the simulated knowledge (0.10)")
    s.add_argument("--mode", default=None, choices=names("node"),
                   help=f"how the source knowledge is used (default: the product's, {PRODUCT_MODE})")
    s.add_argument("--alpha0", type=_alpha, default=0.8, help="knowledge weight alpha0; 0 = naive (0.8)")
    s.add_argument("--cycles", type=_positive, default=200, help="cycle budget (200)")
    s.add_argument("--seed", type=int, default=0, help="seed of the plant noise, tuner and knowledge (0)")
    s.add_argument("--knowledge", default="", metavar="FILE|BAG",
                   help="knowledge npz, or a source session's .mcap bag (default: simulate the source)")
    s.add_argument("--knowledge-samples", type=_positive, default=50,
                   help="source cycles when the knowledge is simulated (50)")
    s.add_argument("--real-time-factor", type=_nonneg, default=0.0,
                   help="0 = as fast as possible (default), 1 = one cycle per simulated second")
    s.add_argument("--init-noise", type=float, default=0.1, help="initial impedance noise (0.1)")
    s.add_argument("--variability", type=_nonneg, default=0.0,
                   help="the subject's stride-to-stride variation: 0 none, 1 typical, 2 twice (0)")
    s.add_argument("--namespace", default="", help="ROS namespace of every node, e.g. /subject1")
    s.add_argument("--bag", default="", metavar="NAME|PATH",
                   help="bags/<NAME>.mcap, or a path (default bags/session_<UTC time>.mcap)")
    s.add_argument("--step", action="store_true", help="approve every command at the terminal (y/n)")
    s.add_argument("--knowledge-timeout", type=float, default=0.2, help="query timeout, s (0.2)")
    s.add_argument("--no-stop-on-success", action="store_true", help="run the whole cycle budget")
    s.add_argument("--quiet", action="store_true", help="no progress line")
    s.add_argument("--live", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="stream the session to Foxglove over a WebSocket on 127.0.0.1:PORT (8765); "
                        "watch only: viewers cannot publish or call services")
    s.add_argument("--discovery", choices=DISCOVERY_RANGES, default="localhost",
                   help="ROS discovery range: localhost (default: only this machine's processes can "
                        "reach the session) or subnet (any host on the network segment and domain can "
                        "publish features or call the tuner's services: see the README)")

    r = sub.add_parser("replay", help="republish a bag, or re-tune its recorded features (--retune)")
    r.add_argument("bag", type=Path)
    r.add_argument("--fast", action="store_true", help="publish as fast as possible")
    r.add_argument("--rate", type=float, default=1.0, help="speed factor of the original timing (1)")
    r.add_argument("--topics", nargs="+", default=None, help="only these (fully qualified) topics")
    r.add_argument("--retune", action="store_true",
                   help="feed gait_features to a fresh tuner (config from the bag) and compare commands")
    r.add_argument("--knowledge", default="", help="knowledge npz for --retune of bags without one")
    r.add_argument("--json", action="store_true", help="print the --retune report as JSON")

    la = sub.add_parser("launch", help="each subject's gait sim, tuner, knowledge server and recorder "
                        "as separate processes, supervised")
    la.add_argument("--namespace", action="append", default=None, metavar="NS",
                    help="a subject's namespace (repeat for several; default /subject1)")
    la.add_argument("--params-file", action="append", default=[], metavar="YAML",
                    help="ROS parameters for every node, after the shipped ones (repeatable)")
    la.add_argument("--cycles", type=int, default=0, help="gait cycles per subject (0 = until Ctrl-C)")
    la.add_argument("--bag-dir", default="bags", help="bags/<subject>.mcap (default bags)")
    la.add_argument("--discovery", choices=DISCOVERY_RANGES, default="localhost",
                    help="ROS discovery range of the nodes (default localhost)")

    b = sub.add_parser("bag", help="MCAP bag tools")
    bs = b.add_subparsers(dest="bag_command", required=True)
    bi = bs.add_parser("info", help="topics, types, counts, duration (like ros2 bag info)")
    bi.add_argument("bag", type=Path)
    bi.add_argument("--json", action="store_true")
    bp = bs.add_parser("plot", help="per phase: errors with tolerance bands and impedance per cycle (PNG)")
    bp.add_argument("bag", type=Path)
    bp.add_argument("--out", type=Path, default=None, help="PNG path (default: the bag's, .png)")

    br = bench_sub.add_parser("ros", help="tuner latency (features in -> command out) and session cycles/s")
    br.add_argument("--cycles", type=_positive, default=1000, help="latency cycles (1000)")
    br.add_argument("--session-cycles", type=_positive, default=100, help="session cycles (100)")
    br.add_argument("--seed", type=int, default=0)
    br.add_argument("--out", type=Path, default=Path("out/bench"))


DISCOVERY_RANGES = ("localhost", "subnet")


def dispatch_ros(args: argparse.Namespace) -> int | None:
    """Run a ROS subcommand; None when `args` is not one of them."""
    if args.command == "session":
        from rlks_ros.app.session import SessionConfig, run_session

        mode = {"mode": args.mode} if args.mode else {}
        cfg = SessionConfig(
            **mode, target_weight=args.target_weight, source_weight=args.source_weight, alpha0=args.alpha0,
            cycles=args.cycles, seed=args.seed, knowledge=args.knowledge,
            knowledge_samples=args.knowledge_samples, real_time_factor=args.real_time_factor,
            init_noise=args.init_noise, variability=args.variability, namespace=args.namespace,
            bag=args.bag, step=args.step,
            knowledge_timeout=args.knowledge_timeout, stop_on_success=not args.no_stop_on_success,
            discovery=args.discovery, live=args.live)
        result = run_session(cfg, progress=not args.quiet)
        # an interrupted session (Ctrl-C, SIGTERM) is a clean exit too: bag closed, summary shown
        return interrupted() if result.interrupted else 0
    if args.command == "replay":
        if not args.bag.is_file():
            raise ValueError(f"bag {str(args.bag)!r} does not exist")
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
    if args.command == "launch":
        from rlks_ros.app.launch import LaunchConfig, launch

        return launch(LaunchConfig(namespaces=tuple(args.namespace or ["/subject1"]),
                                   params_files=tuple(args.params_file), cycles=args.cycles,
                                   bag_dir=args.bag_dir, discovery=args.discovery))
    if args.command == "bag" and args.bag_command == "plot":
        from rlks_ros.app.session_plot import plot_session

        if not args.bag.is_file():
            raise ValueError(f"bag {str(args.bag)!r} does not exist")
        print(plot_session(args.bag, args.out))
        return 0
    if args.command == "bag" and args.bag_command == "info":
        from rlks_ros import bag

        if not args.bag.is_file():
            raise ValueError(f"bag {str(args.bag)!r} does not exist")
        summary = bag.info(args.bag)
        print(json.dumps(summary, indent=2) if args.json else bag.format_info(summary))
        return 0
    if args.command == "bench" and getattr(args, "bench", None) == "ros":
        from rlks_ros.app.bench_ros import bench_ros

        bench_ros(args.out, latency_cycles=args.cycles, session_cycles=args.session_cycles, seed=args.seed)
        return 0
    return None
