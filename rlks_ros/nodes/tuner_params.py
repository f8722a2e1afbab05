"""The tuner node's parameters (`TunerNodeConfig`, one ROS parameter per field) and its status
message (`status_msg`): what `nodes.tuner` declares and publishes, kept apart from the node."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rlks_msgs.msg import TunerStatus

from rlks_ros.contract import prescribed_impedance
from rlks_ros.core.knowledge import load_knowledge
from rlks_ros.modes import PRODUCT_MODE, ModeSpec, Use, names, resolve
from rlks_ros.rosutil import frange, irange, param
from rlks_ros.tuning.learner import LEARNERS, TunerConfig, mode_config
from rlks_ros.tuning.loop import Decision, LoopConfig, PersonConfig
from rlks_ros.tuning.safety import SafetyLimits
from rlks_ros.tuning.task import TaskConfig

__all__ = ["TunerNodeConfig", "NODE_MODES", "status_msg", "format_impedance"]

NODE_MODES = tuple(names("node"))
"""The modes the node runs (`rlks_ros.modes`; potential shaping needs V', which the knowledge server
does not serve)."""


@dataclass(frozen=True)
class TunerNodeConfig:
    """Defaults of the tuner node; each field is a ROS parameter of the same name."""

    learner: str = field(default="fixed", metadata=param(
        "the learner's settings: 'fixed' (default) or 'paper' (the paper-literal dHDP)",
        additional_constraints="one of: " + ", ".join(LEARNERS)))
    mode: str = field(default=PRODUCT_MODE, metadata=param(
        f"how the source knowledge is used (default: the product's, {PRODUCT_MODE}): naive, rlks (the "
        "paper's shaping, Q' from the knowledge server), ks-init, ks-guided, ks-init+guided, model "
        "(these four run on the coupled source model F_s: knowledge_file, else the knowledge "
        "server's)", additional_constraints="one of: " + ", ".join(NODE_MODES)))
    knowledge_file: str = field(default="", metadata=param(
        "npz of the coupled source model F_s for the modes that use it (ks-*, model); empty: fetched "
        "from the knowledge server (get_knowledge, which 'coupled')"))
    alpha0: float = field(default=0.8, metadata=param(
        "alpha_0 of the knowledge weight alpha_i (power schedule over gait cycles); 0 = the naive "
        "tuner (no knowledge queried)", floating_point_range=frange(0.0, 0.999)))
    seed: int = field(default=0, metadata=param(
        "seed of the four dHDP agents' initial weights", integer_range=irange(0, 2**31 - 1)))
    schedule: str = field(default="power", metadata=param(
        "alpha schedule", additional_constraints="one of: power, exponential, harmonic, linear, "
        "constant, zero"))
    knowledge_timeout: float = field(default=0.2, metadata=param(
        "longest wait for a QueryKnowledge answer before the update goes on without knowledge (s)",
        read_only=False, floating_point_range=frange(0.001, 10.0)))
    safety_band: float = field(default=0.5, metadata=param(
        "safety bounds: prescribed +- this fraction of |prescribed| per parameter (K, B >= 0)",
        floating_point_range=frange(0.0, 1.0)))
    max_step: float = field(default=0.1, metadata=param(
        "largest change of a parameter per gait cycle, fraction of |prescribed|",
        floating_point_range=frange(0.001, 1.0)))
    step_mode: bool = field(default=False, metadata=param(
        "each new command waits for the 'approve' (publish) or 'reject' (hold) service",
        read_only=False))
    success_window: int = field(default=10, metadata=param(
        "cycles looked back on for success", integer_range=irange(1, 1000)))
    success_count: int = field(default=7, metadata=param(
        "cycles with every phase in tolerance needed within the window for success",
        integer_range=irange(1, 1000)))
    person: bool = field(default=True, metadata=param(
        "the loop for a person whose strides vary (tuning.loop.PersonConfig): estimate the mean gait "
        "at each impedance, hold it to see the mean, undo a step that made it worse, success when the "
        "mean gait is within tolerance less a guard band with 95 % confidence; false: the paper's "
        "loop (a step every cycle, success by success_count of the last success_window cycles)"))
    wait_for_recorder: bool = field(default=False, metadata=param(
        "the first command waits until a recorder is matched to the command and status publishers "
        "as well as the device (2 and 1 matched subscriptions; at most 30 s, then it goes on and "
        "logs it): the publishers are volatile, so a recorder that matched them late would miss the "
        "first commands (`rlks launch` sets it, with the gait sim's wait_for_recorder)"))
    autostart: bool = field(default=True, metadata=param(
        "rlks-tuner configures and activates the lifecycle node at start-up (false: a lifecycle "
        "manager does; commands are sent only while active)"))
    prescribed_impedance: tuple[float, ...] = field(default=(), metadata=param(
        "prescribed impedance, 12 values phase-major [K, B, theta_e] x STF, STE, SWF, SWE; empty: "
        "the shipped calibration"))

    @property
    def spec(self) -> ModeSpec:
        """The mode as it runs: alpha0 0 turns a knowledge-weighted mode into naive."""
        spec = resolve(self.mode, "node").spec
        return spec if self.alpha0 > 0 or not spec.has_learner else resolve("naive").spec

    def tuner_config(self) -> TunerConfig:
        return mode_config(TunerConfig.preset(self.learner, schedule=self.schedule), self.spec, self.alpha0)

    @property
    def uses_model(self) -> bool:
        """The mode needs the coupled source model F_s (it lives in the tuner)."""
        return self.spec.coupled

    @property
    def queries_knowledge(self) -> bool:
        """Each update asks the knowledge server for Q' (rlks)."""
        return self.spec.query is not None

    def check(self) -> None:
        """ValueError naming the parameter when the settings cannot run: the mode, the success
        rule, the prescribed impedance."""
        self.tuner_config()
        if self.success_count > self.success_window:
            raise ValueError(f"parameter success_count = {self.success_count} exceeds success_window = "
                             f"{self.success_window}")
        self.prescribed()

    def coupled_knowledge(self, knowledge: Any = None) -> Any:
        """The coupled source knowledge of the model modes: ``knowledge`` given in process, else
        loaded from ``knowledge_file``, else None (the tuner fetches it from the knowledge server);
        None for the other modes."""
        if not self.uses_model:
            return None
        if knowledge is None and not self.knowledge_file:
            return None
        return knowledge if knowledge is not None else load_knowledge(self.knowledge_file)

    def describe(self) -> str:
        """One line for the log: the mode, seed, timeout, safety limits."""
        spec = self.spec
        mode = ("naive (alpha0 0)" if self.alpha0 <= 0 and spec.has_learner else
                f"RL-KS alpha0 {self.alpha0}" if spec.use is Use.SHAPING else
                spec.name + (f" alpha0 {self.alpha0}" if spec.coupled and spec.has_learner else ""))
        return (f"{mode}, seed {self.seed}, knowledge timeout {self.knowledge_timeout} s, safety "
                f"+-{self.safety_band:.0%} / {self.max_step:.0%} per cycle"
                + (", step mode" if self.step_mode else ""))

    def safety_limits(self) -> SafetyLimits:
        return SafetyLimits(band=self.safety_band, max_step=self.max_step)

    def loop_config(self, task: TaskConfig | None = None) -> LoopConfig:
        """The loop's settings; ``task`` (e.g. a recorded one) supplies the feature spec."""
        base = task or TaskConfig()
        task = dataclasses.replace(base, success_window=self.success_window, success_count=self.success_count)
        return LoopConfig(learner=self.tuner_config(), task=task, safety=self.safety_limits(), seed=self.seed,
                          person=PersonConfig() if self.person else None)

    def prescribed(self) -> np.ndarray:
        if self.prescribed_impedance:
            arr = np.asarray(self.prescribed_impedance, dtype=np.float64)
            if arr.size != 12 or not np.all(np.isfinite(arr)):
                raise ValueError("parameter prescribed_impedance: give 12 finite values (or none)")
            return arr.reshape(4, 3)
        return prescribed_impedance()

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["prescribed_impedance"] = list(self.prescribed_impedance)
        return d


def status_msg(decision: Decision, *, knowledge: bool, paused: bool, awaiting: bool,
               message: str, events: int = 0, stamp: Any = None, source: str = "") -> TunerStatus:
    """The TunerStatus of a decision; ``events``: EVENT_* bits (EVENT_FAILURE is added for a
    failed cycle, EVENT_SOURCE_SWITCH for a switch of library source); ``source``: the coupled
    source model's name when the decision names no library source."""
    st = TunerStatus()
    if stamp is not None:
        st.header.stamp = stamp
    st.cycle = int(decision.cycle)
    st.iteration = int(decision.iteration)
    st.trial = int(decision.trial)
    st.alpha = float(decision.alpha)
    st.cost = [float(c) for c in decision.cost]
    st.in_tolerance = [bool(v) for v in decision.in_tolerance]
    st.clipped = [bool(v) for v in decision.clipped.reshape(-1)]
    st.success = bool(decision.success)
    st.knowledge_available = bool(knowledge)
    st.paused = bool(paused)
    st.awaiting_approval = bool(awaiting)
    st.events = int(events) | (TunerStatus.EVENT_FAILURE if decision.failed else 0)
    if decision.estimate is not None:
        st.estimate_cycles = int(decision.estimate.cycles)
        st.mean_error = [float(v) for v in decision.estimate.mean.reshape(-1)]
        st.mean_error_se = [float(v) for v in decision.estimate.se.reshape(-1)]
    st.source = source or decision.source
    if decision.source_switched:
        st.events |= TunerStatus.EVENT_SOURCE_SWITCH
    st.message = message
    return st


def format_impedance(imp: np.ndarray) -> str:
    imp = np.asarray(imp).reshape(4, 3)
    return ("K=[" + ", ".join(f"{v:.1f}" for v in imp[:, 0]) + "] B=["
            + ", ".join(f"{v:.3f}" for v in imp[:, 1]) + "] theta_e=["
            + ", ".join(f"{v:.4f}" for v in imp[:, 2]) + "]")
