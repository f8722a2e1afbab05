"""What `rlks session` runs (`SessionConfig`, its options) and what it reports (`SessionResult`)."""

from __future__ import annotations

import dataclasses
import datetime as _dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rlks_ros.contract import BODY_WEIGHT_RANGE
from rlks_ros.modes import PRODUCT_MODE, resolve
from rlks_ros.rosutil import (
    DISCOVERY,
)
from rlks_ros.tuning.task import TaskConfig


@dataclass(frozen=True)
class SessionConfig:
    """What ``rlks session`` runs (its options)."""

    target_weight: float = 0.08
    source_weight: float = 0.10
    mode: str = PRODUCT_MODE
    """How the knowledge is used (`tuning.learner.MODES`; default: the product's, chosen on the
    source subject and the validation weight)."""
    alpha0: float = 0.8
    cycles: int = 200
    seed: int = 0
    knowledge: str = ""
    """Knowledge npz, or a source session's MCAP bag; empty: simulate the source subject."""
    knowledge_samples: int = 200
    """Source cycles when the knowledge is simulated (the source subject walks at ``variability``
    too); 200 at a typical variability was chosen on the validation subjects (docs/prosthesis.md)."""
    real_time_factor: float = 0.0
    init_noise: float = 0.1
    variability: float = 1.0
    """The subject's stride-to-stride variation (0 none, 1 typical: `sim_nodes.prosthesis.walker.
    StrideVariability`), its strides drawn with ``seed``: a person's strides vary."""
    person: bool = True
    """The tuner's loop for a person (`tuning.loop.PersonConfig`: the mean gait estimated, success by
    it); False: the paper's loop (a step every cycle, 7 of the last 10 cycles in tolerance)."""
    stream: bool = False
    """The device's path: the gait sim streams the knee's joint state and load (`sim_nodes.gait_node`,
    parameter stream), and the gait-cycle node (`rlks_ros.nodes.gait_cycles`) makes the features."""
    namespace: str = ""
    bag: str = ""
    """Bag path, or a name for bags/<name>.mcap; empty: bags/session_<UTC time>.mcap."""
    step: bool = False
    knowledge_timeout: float = 0.2
    safety_band: float = 0.5
    max_step: float = 0.1
    stop_on_success: bool = True
    live: int | None = None
    """Port of the live view (`live.LiveView`, a Foxglove WebSocket server on 127.0.0.1); None: off."""
    picture: bool = True
    """Draw the session's PNG beside the bag at the end (`rlks bag plot` draws it from any bag)."""
    discovery: str = "localhost"
    """ROS discovery range of the session's own context: 'localhost' (only this machine) or
    'subnet' (the network segment; anyone on the same domain can then publish into it)."""

    def __post_init__(self) -> None:
        for name, lo, hi in (("target_weight", *BODY_WEIGHT_RANGE), ("source_weight", *BODY_WEIGHT_RANGE),
                             ("alpha0", 0.0, 0.999), ("real_time_factor", 0.0, 100.0),
                             ("init_noise", 0.0, 0.5), ("knowledge_timeout", 0.001, 10.0),
                             ("variability", 0.0, 5.0)):
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ValueError(f"{name} = {v!r} is not allowed: use {lo} .. {hi}")
        if self.cycles < 1:
            raise ValueError(f"cycles = {self.cycles!r}: give at least 1")
        resolve(self.mode, "node")  # ValueError naming the modes allowed
        if self.discovery not in DISCOVERY:
            raise ValueError(f"discovery = {self.discovery!r} is not allowed: one of {tuple(DISCOVERY)}")
        if self.namespace and not self.namespace.startswith("/"):
            object.__setattr__(self, "namespace", "/" + self.namespace)


@dataclass
class SessionResult:
    bag: Path
    cycles: int
    """Gait cycles the tuner handled."""
    success: bool
    cycles_to_success: int | None
    final_errors: np.ndarray | None
    """(4, 2) [peak rad, duration s] of the last cycle."""
    wall_s: float
    """Time from the first to the last handled cycle."""
    cycles_per_s: float
    knowledge_version: str
    trials: int
    knowledge_cycles: int
    """Cycles whose update used knowledge."""
    interrupted: bool = False
    message_counts: dict[str, int] = field(default_factory=dict)
    mode: str = ""
    """How the knowledge was used (the tuner's mode)."""
    sim_cpu_ms_per_cycle: float = float("nan")
    """CPU time of one gait cycle in the walker (the plant's share of a cycle)."""
    walked_on: list[int] = field(default_factory=list)
    """`SessionConfig.stream`: the plant's cycles walked without a command (none came within the gait
    sim's stream_wait: while the gait-cycle node gets in step, or on a machine too busy to keep up)."""
    sources: list[tuple[int, str]] = field(default_factory=list)
    """(first cycle, source) of each knowledge source the tuner planned with (`TunerStatus.source`):
    one entry for a single source, one per switch more for a library."""
    success_rule: str = TaskConfig().success_rule
    """The rule the success was judged by."""
    picture: Path | None = None
    """The session's PNG beside the bag (`session_plot.plot_session`), when drawn."""
    leave_impedance: np.ndarray | None = None
    """The person loop without success: the impedance to leave the device at (`TuningLoop.leave`:
    the one it started at: no other was confirmed)."""
    final_estimate: tuple[np.ndarray, np.ndarray, int] | None = None
    """The person loop: the mean gait estimated at the final impedance, its standard errors (both
    (4, 2), deg and ms) and the cycles behind them (`rosutil.estimate_of`); None: the paper's loop."""

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["bag"] = str(self.bag)
        d["final_errors"] = None if self.final_errors is None else self.final_errors.tolist()
        if self.leave_impedance is not None:
            d["leave_impedance"] = self.leave_impedance.tolist()
        if self.final_estimate is not None:
            mean, se, n = self.final_estimate
            d["final_estimate"] = {"mean": mean.tolist(), "se": se.tolist(), "cycles": n}
        return d


def bag_path(name: str, folder: str | Path = "bags") -> Path:
    """``--bag``: a path (with a folder or the .mcap suffix) as given, else ``bags/<name>.mcap``."""
    if not name:
        name = "session_" + _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    p = Path(name)
    if p.suffix != ".mcap":
        p = p.with_name(p.name + ".mcap")
    return p if (len(p.parts) > 1 or name.endswith(".mcap")) else Path(folder) / p
