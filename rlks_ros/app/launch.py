"""`rlks launch`: each subject's four nodes (five with ``--stream``) as separate processes, supervised.

For every namespace: the recorder (started first, to ``<bag_dir>/<subject>.mcap``), the knowledge
server, the tuner, with ``--stream`` the gait-cycle node (the gait sim then streams the knee's
joint state and load, and the bag holds the stream), and the gait sim, each
``python -m rlks_ros.app.entry NODE --ros-args -r
__ns:=NS --params-file rlks_ros/params/NODE.yaml [--params-file F ...] [-p ...]``. Their output
is shown line by line behind ``[subject/node]``. Discovery is localhost-only unless
``--discovery subnet`` (see the README, "Connect a real device").

Supervision:
- SIGINT or SIGTERM to the launcher is passed on: every node gets SIGINT (the gait sims first,
  the recorders last, so each bag takes the last messages and is closed), then SIGTERM after
  10 s, then SIGKILL after 5 s more.
- A gait sim that ends by itself (its ``max_cycles``, `--cycles`) ends its subject: the other
  three are stopped the same way.
- Any other node that exits, or a gait sim that exits with an error, stops every subject.
The launcher exits 0 when it was interrupted or every node ended with code 0, else 1.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rlks_ros.app.knowledge import default_coupled, load_or_build
from rlks_ros.app.session.config import SessionConfig
from rlks_ros.contract import KNEE_STREAM
from rlks_ros.core.knowledge import KnowledgeLibrary
from rlks_ros.interrupts import install_sigterm
from rlks_ros.knowledge.sources import load_source
from rlks_ros.params import PARAMS_DIR
from rlks_ros.rosutil import DISCOVERY
from sim_nodes.prosthesis.body import BodyConfig

__all__ = ["LaunchConfig", "launch", "node_command", "START_ORDER"]

START_ORDER = ("recorder", "knowledge_server", "tuner", "gait_cycles", "gait_sim")
"""Start order; nodes are stopped in the reverse order except the recorder, which goes last. The
gait-cycle node runs only with `LaunchConfig.stream`."""


@dataclass(frozen=True)
class LaunchConfig:
    namespaces: tuple[str, ...] = ("/subject1",)
    params_files: tuple[str, ...] = ()
    """More ROS parameter files, given to every node after its shipped one (so they win)."""
    cycles: int = 0
    """The gait sims' max_cycles (0 = until stopped)."""
    bag_dir: str = "bags"
    discovery: str = "localhost"
    knowledge: str = ""
    """The knowledge server's knowledge: an npz, or a recorded source session (.mcap); empty: built
    by simulation of the source subject into ``<bag_dir>/source_knowledge.npz`` before the nodes
    start."""
    stream: bool = False
    """The device's path: the gait sim streams the knee's joint state and load, and a gait-cycle
    node per subject makes the features (`rlks_ros.nodes.gait_cycles`); the bag holds the stream."""

    def __post_init__(self) -> None:
        if not self.namespaces:
            raise ValueError("namespaces: give at least one")
        for ns in self.namespaces:
            if not ns.startswith("/") or ns == "/" or " " in ns:
                raise ValueError(f"namespace = {ns!r} is not allowed: use /name (e.g. /subject1)")
        if len(set(self.namespaces)) != len(self.namespaces):
            raise ValueError(f"namespaces = {self.namespaces!r}: each subject needs its own")
        if self.discovery not in DISCOVERY:
            raise ValueError(f"discovery = {self.discovery!r} is not allowed: one of {tuple(DISCOVERY)}")
        if self.cycles < 0:
            raise ValueError(f"cycles = {self.cycles!r} must be >= 0")
        for f in self.params_files:
            if not Path(f).is_file():
                raise ValueError(f"params file {f!r} does not exist")
        if self.knowledge and not Path(self.knowledge).is_file():
            raise ValueError(f"knowledge = {self.knowledge!r}: no such file")


def subject_name(ns: str) -> str:
    return ns.strip("/").replace("/", "_")


def _node_parameters(paths: Sequence[Path], node: str) -> Iterator[tuple[str, dict[str, Any]]]:
    """(key, ros__parameters) of every entry of the parameter files ``paths``, in order, that
    applies to the node named ``node``: ``/**``, the bare name, or a key ending in ``/<node>``."""
    for path in paths:
        for key, entry in (yaml.safe_load(Path(path).read_text()) or {}).items():
            if key in ("/**", node) or str(key).endswith(f"/{node}"):
                yield str(key), (entry or {}).get("ros__parameters", {})


def gait_sim_parameter(cfg: LaunchConfig, name: str) -> object:
    """A gait sim parameter as its parameter files give it (the shipped one, then ``params_files``;
    None: not set there)."""
    value = None
    for _, params in _node_parameters((PARAMS_DIR / "gait_sim.yaml", *map(Path, cfg.params_files)),
                                      "gait_sim"):
        value = params.get(name, value)
    return value


def tuner_knowledge_needs(cfg: LaunchConfig) -> tuple[bool, bool]:
    """Which of the knowledge server's two files the launched tuners need: (the per-phase Q', the
    coupled F_s), from the tuners' modes and knowledge files in the parameter files (a key for one
    namespace's tuner leaves the others at the node's defaults: the product's mode, from the server)."""
    from rlks_ros.modes import resolve  # noqa: PLC0415
    from rlks_ros.nodes.tuner import TunerNodeConfig  # noqa: PLC0415

    every = ("/**", "tuner", "/**/tuner")  # the keys that reach the tuner of every namespace
    mode, own_file, modes = TunerNodeConfig().mode, False, set()
    for key, params in _node_parameters(tuple(map(Path, cfg.params_files)), "tuner"):
        if key in every:
            mode = params.get("mode", mode)
            own_file = bool(params.get("knowledge_file", own_file))
        elif "mode" in params:
            modes.add(params["mode"])
    specs = [resolve(str(m), "prosthesis").spec for m in {mode, *modes}]
    return (any(s.query is not None for s in specs), any(s.coupled for s in specs) and not own_file)


_STREAM_RECORDING = ("knee_state:sensor_msgs/msg/JointState", "knee_load:geometry_msgs/msg/WrenchStamped")


def node_command(node: str, ns: str, cfg: LaunchConfig, knowledge: str = "", coupled: str = "") -> list[str]:
    """The command line of one node of subject ``ns``; ``knowledge``: the knowledge server's
    per-phase Q' (npz or mcap), ``coupled``: its coupled source model F_s (npz or mcap)."""
    cmd = [sys.executable, "-m", "rlks_ros.app.entry", node, "--ros-args", "-r", f"__ns:={ns}",
           "--params-file", str(PARAMS_DIR / f"{node}.yaml")]
    for f in cfg.params_files:
        cmd += ["--params-file", str(f)]
    if node == "recorder":
        cmd += ["-p", f"output_path:={Path(cfg.bag_dir) / (subject_name(ns) + '.mcap')}"]
        if cfg.stream:
            shipped = yaml.safe_load((PARAMS_DIR / "recorder.yaml").read_text())["/**"]["ros__parameters"]
            topics = [*shipped["topics"], *_STREAM_RECORDING]
            cmd += ["-p", f"topics:={topics!r}", "-p", f"qos_depth:={KNEE_STREAM.depth}"]
    if node == "gait_cycles":
        body_weight = float(gait_sim_parameter(cfg, "body_weight") or 0.10)
        cmd += ["-p", f"weight_n:={BodyConfig().weight_n(body_weight)!r}",
                "-p", f"body_weight:={body_weight!r}"]
    if node == "knowledge_server" and knowledge:
        cmd += ["-p", f"{'source_bag' if knowledge.endswith('.mcap') else 'knowledge_file'}:={knowledge}"]
    if node == "knowledge_server" and coupled:
        cmd += ["-p", f"{'coupled_source_bag' if coupled.endswith('.mcap') else 'coupled_file'}:={coupled}"]
    if node == "tuner":
        cmd += ["-p", "wait_for_recorder:=true"]  # its first command once the recorder matched it
    if node == "gait_sim":
        cmd += ["-p", "wait_for_recorder:=true"]  # every cycle in the bag, from cycle 0
        if cfg.stream:
            cmd += ["-p", "stream:=true", "-p", "features:=false"]
        if cfg.cycles:
            cmd += ["-p", f"max_cycles:={cfg.cycles}"]
    return cmd


def source_knowledge(cfg: LaunchConfig, out: Callable[[str], None]) -> tuple[str, str]:
    """The knowledge server's two files: the per-phase Q' (mode rlks) and the coupled source model
    F_s (the modes ks-* and model, the product's among them). ``--knowledge`` gives one: a recorded
    source session serves both, an npz the kind it holds (a library of coupled F_s, `rlks knowledge
    build`, goes where the coupled F_s goes). Else each one a launched tuner needs
    (`tuner_knowledge_needs`) is built by simulation of the source subject as `rlks session` builds
    its default (`SessionConfig`: 200 cycles at a typical variability for F_s); "" for one not needed."""
    if cfg.knowledge.endswith(".mcap"):
        return cfg.knowledge, cfg.knowledge
    if cfg.knowledge:
        kn = load_source(cfg.knowledge)
        coupled = isinstance(kn, KnowledgeLibrary) or getattr(kn, "model", None) is not None
        return ("", cfg.knowledge) if coupled else (cfg.knowledge, "")
    built = []
    builders = ((Path(cfg.bag_dir) / "source_knowledge.npz", load_or_build),
                (Path(cfg.bag_dir) / "source_coupled.npz", lambda: default_coupled(SessionConfig().seed)))
    for needed, (path, build) in zip(tuner_knowledge_needs(cfg), builders, strict=True):
        if not needed:  # no launched tuner asks the server for it
            out(f"launch: no tuner asks the knowledge server for {path.stem.replace('_', ' ')}: not built\n")
            built.append("")
            continue
        kn = build()
        kn.save(path)
        out(f"launch: knowledge {kn.fingerprint()} from simulation of the source subject: {path}\n")
        built.append(str(path))
    return built[0], built[1]


@dataclass
class _Node:
    subject: str
    name: str
    proc: subprocess.Popen
    reader: threading.Thread | None = None
    stopping: bool = False
    code: int | None = field(default=None)


def _pump(node: _Node, out: Callable[[str], None]) -> None:
    assert node.proc.stdout is not None
    for line in node.proc.stdout:
        out(f"[{node.subject}/{node.name}] {line.rstrip()}\n")


def _stop(nodes: Sequence[_Node]) -> None:
    """SIGINT in stop order, then SIGTERM, then SIGKILL, for the nodes still running."""
    order = sorted(nodes, key=lambda n: (n.name == "recorder", -START_ORDER.index(n.name)))
    for n in order:
        if n.proc.poll() is None:
            n.stopping = True
            n.proc.send_signal(signal.SIGINT)
            if n.name == "gait_sim":
                time.sleep(0.3)  # let the tuner answer and the recorder take the last cycle
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and any(n.proc.poll() is None for n in nodes):
            time.sleep(0.05)
        for n in nodes:
            if n.proc.poll() is None:
                n.proc.send_signal(sig)
    for n in nodes:
        n.proc.wait()


def launch(cfg: LaunchConfig, out: Callable[[str], None] = sys.stdout.write) -> int:
    """Run the nodes of every subject until they end or the launcher is interrupted."""
    Path(cfg.bag_dir).mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE=DISCOVERY[cfg.discovery])
    if cfg.discovery == "localhost":
        env.pop("ROS_STATIC_PEERS", None)
    restore = install_sigterm()
    nodes: list[_Node] = []
    interrupted = False
    failed: list[str] = []
    try:
        knowledge, coupled = source_knowledge(cfg, out)
        for ns in cfg.namespaces:
            for name in START_ORDER:
                if name == "gait_cycles" and not cfg.stream:
                    continue
                proc = subprocess.Popen(node_command(name, ns, cfg, knowledge, coupled), env=env,
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                        bufsize=1, start_new_session=True)  # Ctrl-C reaches them via us
                node = _Node(subject_name(ns), name, proc)
                node.reader = threading.Thread(target=_pump, args=(node, out), daemon=True)
                node.reader.start()
                nodes.append(node)
        out(f"launch: {len(nodes)} nodes for {', '.join(cfg.namespaces)}; bags in {cfg.bag_dir}/\n")
        while True:
            time.sleep(0.1)
            for n in nodes:
                if n.code is None and n.proc.poll() is not None:
                    n.code = n.proc.returncode
                    if n.stopping:
                        continue
                    subject = [m for m in nodes if m.subject == n.subject]
                    if n.name == "gait_sim" and n.code == 0:
                        out(f"launch: {n.subject}: the gait sim has ended; stopping its nodes\n")
                        _stop(subject)
                    else:
                        failed.append(f"{n.subject}/{n.name} (exit {n.code})")
                        out(f"launch: {n.subject}/{n.name} exited with {n.code}; stopping every node\n")
                        _stop(nodes)
            if all(n.proc.poll() is not None for n in nodes):
                break
    except KeyboardInterrupt:
        interrupted = True
        out("launch: interrupted; stopping every node\n")
        _stop(nodes)
    finally:
        restore()
        for n in nodes:
            if n.reader is not None:
                n.reader.join(timeout=2.0)
    for f in failed:
        out(f"launch: failed: {f}\n")
    return 0 if interrupted or not failed else 1
