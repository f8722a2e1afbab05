"""`rlks`: experiments, benchmarks and the tuning session from the command line.

The parser is built here; every command is a row of `COMMANDS`, (command, subcommand) -> its
handler in `rlks_ros.app.commands`.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rlks_ros.app import commands
from rlks_ros.contract import BODY_WEIGHT_RANGE
from rlks_ros.interrupts import install_sigterm, interrupted, stop_requested
from rlks_ros.modes import PRODUCT_MODE, names

__all__ = ["main", "build_parser", "dispatch", "COMMANDS"]

DISCOVERY_RANGES = ("localhost", "subnet")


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


def _positive_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{s!r} must be a number > 0")
    return v


_LEARN_FIRST = ("the fixed learner updates before it acts, the order before it acted first (every study "
                "is made acting first; the paper's learner always updates first)")


def _common(p: argparse.ArgumentParser, default_out: str) -> None:
    from rlks_ros.experiments.engine import default_workers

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
    p.add_argument("--shared-records", type=Path, default=None, metavar="JSONL",
                   help="a record store shared with other sweeps: a job already in it (the same "
                        "function and the whole job alike, config and seed included) is taken from it, "
                        "and every finished run is added (`rlks experiment all` passes one to its studies)")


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


def _nonneg(s: str) -> float:
    v = float(s)
    if not 0.0 <= v <= 100.0:
        raise argparse.ArgumentTypeError(f"{s!r} must be in 0 .. 100")
    return v


def build_parser() -> argparse.ArgumentParser:
    from rlks_ros.experiments.engine import default_workers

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
    pr.add_argument("--variability", type=float, default=0.0, metavar="LEVEL",
                    help="the subjects' stride-to-stride variation: 0 none (default), 1 typical, 2 twice")
    pr.add_argument("--truth", action="store_true",
                    help="every record also carries the truth: the noise-free mean gait at the initial "
                         "and the final impedance, truly in tolerance, worse than the start")
    pr.add_argument("--person-truth", action="store_true",
                    help="with --variability: every record also carries the person's long-run mean gait "
                         "(60 strides) at the initial and the final impedance, in tolerance, worse")
    pr.add_argument("--person", action="store_true",
                    help="the loop for a person: estimate the mean gait, hold to see it, undo a worse "
                         "step, success by the mean gait (tuning.loop.PersonConfig)")
    pr.add_argument("--confidence", type=float, default=None, metavar="P",
                    help="with --person: the success rule's one-sided confidence per feature (0.95)")
    pr.add_argument("--person-set", action="append", default=[], metavar="KEY=VALUE",
                    help="with --person: one setting of the loop for a person (tuning.loop.PersonConfig; "
                         "estimate.* for its estimate), e.g. estimate.guard_band=0.2; repeatable")
    pr.add_argument("--learner", choices=["fixed", "paper"], default="fixed",
                    help="the learner's settings: fixed (default) or paper (the paper-literal dHDP)")
    pr.add_argument("--learn-first", action="store_true", help=_LEARN_FIRST)
    pr.add_argument("--source-weight", type=float, default=None,
                    help="body weight of the source subject whose knowledge is used (default 0.10)")
    pr.add_argument("--source-library", type=_floats, default=None, metavar="W,W,...",
                    help="body weights of a library of source subjects: the modes on the coupled F_s "
                         "choose among them as the subject walks (the first before any gait is seen)")
    pr.add_argument("--safety-band", type=float, default=None, metavar="F",
                    help="the safety envelope's bounds, prescribed +- F x |prescribed| (default 0.5)")
    pr.add_argument("--library-noise", choices=["common", "own"], default=None,
                    help="the model noise in the library's scores: the first source's for all (common, "
                         "default) or each source's own")
    pr.add_argument("--source-cycles", type=_positive, default=None, metavar="N",
                    help="gait cycles the source subject walks under random adjustments for the "
                         "knowledge (and the pretrained baseline's source tuning); default 50")
    pr.add_argument("--model-fit", choices=["steps", "levels"], default=None,
                    help="how the coupled F_s is fitted to the source's walk: on its transitions "
                         "(steps, default) or on its cycles and the impedances walked (levels)")
    pr.add_argument("--source-design", choices=["walk", "box"], default=None,
                    help="where the source subject walks for the coupled F_s: a random walk of random "
                         "adjustments (walk, default) or one cycle at each of N impedances drawn in "
                         "the box the subjects start in (box; with --model-fit levels)")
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
    ab.add_argument("--learn-first", action="store_true", help=_LEARN_FIRST)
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
    rp.add_argument("--docs", nargs="+", type=Path, default=None, metavar="MD",
                    help="rewrite the generated tables (<!-- report: TITLE --> blocks) of these files")
    rp.add_argument("--check", action="store_true", help="with --docs: only list the stale tables (exit 1)")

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
    bg.add_argument("--quick", action="store_true", help="a smoke test's size (not a measurement)")
    bg.add_argument("--solver", action="store_true",
                    help="also how far 10-30 solver iterations move the features from the plant's 50 "
                         "(18 cases: 3 body weights x the prescribed and 5 random impedances)")
    bg.add_argument("--out", type=Path, default=Path("out/bench"))
    bst = bsub.add_parser("stream", help="the walker's stream cut into cycles by the gait-cycle node's "
                          "segmenter, against the walker's own features (3 body weights, 500 and 250 Hz)")
    bst.add_argument("--cycles", type=_positive, default=200, help="cycles per body weight (200)")
    bst.add_argument("--out", type=Path, default=Path("out/bench"))
    bs = bsub.add_parser("steps", help="agent step time per mode (cart-pole) and tuner decision time "
                         "per mode (prosthesis), merged into bench_cartpole.json / bench_gait.json")
    bs.add_argument("--out", type=Path, default=Path("out/bench"))
    bs.add_argument("--quick", action="store_true")

    _ros_commands(sub, bsub)
    return ap


def _ros_commands(sub: Any, bench_sub: Any) -> None:
    """The ROS subcommands of `rlks` (`sub`) and of `rlks bench` (`bench_sub`)."""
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
    s.add_argument("--knowledge-samples", type=_positive, default=200,
                   help="source cycles when the knowledge is simulated (200)")
    s.add_argument("--real-time-factor", type=_nonneg, default=0.0,
                   help="0 = as fast as possible (default), 1 = one cycle per simulated second")
    s.add_argument("--init-noise", type=float, default=0.1, help="initial impedance noise (0.1)")
    s.add_argument("--variability", type=_nonneg, default=1.0,
                   help="the subject's stride-to-stride variation: 0 none, 1 typical (default), 2 twice")
    s.add_argument("--paper-loop", action="store_true",
                   help="the paper's loop (a step every cycle, success by 7 of the last 10 cycles) instead "
                        "of the loop for a person (the mean gait estimated, success by it)")
    s.add_argument("--stream", action="store_true",
                   help="the device's path: the gait sim streams the knee's joint state and load (500 Hz, "
                        "in real time), and the gait-cycle node makes each cycle's features")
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
    la.add_argument("--knowledge", default="", metavar="FILE|BAG",
                    help="the knowledge server's knowledge (npz, a library of `rlks knowledge build`, or a "
                         "source session's bag); default: "
                         "what the tuners ask the server for, built by simulation of the source subject "
                         "into BAG_DIR (source_coupled.npz: F_s; source_knowledge.npz: the per-phase Q')")
    la.add_argument("--stream", action="store_true",
                    help="the device's path: each gait sim streams the knee's joint state and load, and a "
                         "gait-cycle node per subject makes the features; the bags hold the stream")

    kn = sub.add_parser("knowledge", help="the knowledge library: coupled source models the tuner picks from")
    ksub = kn.add_subparsers(dest="knowledge_command", required=True)
    kb = ksub.add_parser("build", help="add a source to a library file (made when missing), from a "
                         "simulated subject or a recorded session; the first source is the one a tuner "
                         "starts with")
    kb.add_argument("library", type=Path, help="the library file (npz)")
    kb.add_argument("--weight", type=_weight, default=0.10, help="simulated subject's body weight (0.10)")
    kb.add_argument("--bag", default="", help="fit to this recorded session (.mcap) instead of simulating")
    kb.add_argument("--name", default="",
                    help="the source's name (default: the body weight, or the bag's stem)")
    kb.add_argument("--samples", type=_positive, default=200, help="simulated source cycles (200)")
    kb.add_argument("--variability", type=float, default=1.0,
                    help="the simulated subject's stride-to-stride variation (1: typical)")
    kb.add_argument("--seed", type=int, default=0, help="seed of the simulated source's walk (0)")
    kl = ksub.add_parser("list", help="the sources of a library file")
    kl.add_argument("library", type=Path)
    kl.add_argument("--json", action="store_true")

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
    br.add_argument("--period", type=_positive_float, default=0.1,
                    help="the stub plant's cycle period, s (0.1): its next features that long after the last")
    br.add_argument("--seed", type=int, default=0)
    br.add_argument("--out", type=Path, default=Path("out/bench"))



COMMANDS: dict[tuple[str, ...], Callable[[argparse.Namespace], int]] = {
    ("run",): commands.run,
    ("demo",): commands.demo,
    ("experiment", "gridworld"): commands.experiment_gridworld,
    ("experiment", "cartpole"): commands.experiment_cartpole,
    ("experiment", "prosthesis"): commands.experiment_prosthesis,
    ("experiment", "ablation"): commands.experiment_ablation,
    ("experiment", "all"): commands.experiment_all,
    ("plot",): commands.plot,
    ("report",): commands.report,
    ("bench", "cartpole"): commands.bench_cartpole,
    ("bench", "gait"): commands.bench_gait,
    ("bench", "steps"): commands.bench_steps,
    ("bench", "stream"): commands.bench_stream,
    ("bench", "ros"): commands.bench_ros,
    ("session",): commands.session,
    ("replay",): commands.replay,
    ("launch",): commands.launch,
    ("knowledge", "build"): commands.knowledge_build,
    ("knowledge", "list"): commands.knowledge_list,
    ("bag", "info"): commands.bag_info,
    ("bag", "plot"): commands.bag_plot,
}
"""Every command: (command, subcommand) -> its handler."""

_SUBCOMMAND = {"experiment": "experiment", "bench": "bench", "bag": "bag_command",
               "knowledge": "knowledge_command"}


def dispatch(args: argparse.Namespace) -> int:
    """Run the handler of the parsed command."""
    key = (args.command,) + ((getattr(args, _SUBCOMMAND[args.command]),) if args.command in _SUBCOMMAND
                             else ())
    return COMMANDS[key](args)


def main(argv: list[str] | None = None) -> int:
    """SIGTERM, like Ctrl-C, ends any command cleanly (exit 0), also while it is still importing;
    a session closes its bag and prints its summary first."""
    install_sigterm()
    try:
        return dispatch(build_parser().parse_args(argv))
    except ValueError as e:
        print(f"rlks: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return interrupted()
    except Exception:
        if not stop_requested():
            raise
        return interrupted()  # e.g. an import cut short by the signal


if __name__ == "__main__":
    raise SystemExit(main())
