"""The contract of the knee-prosthesis tuning system: what every part agrees on.

Phase names and order, the impedance layout, the gait-feature targets, tolerances and failure
bounds, and the prescribed impedance. The plant (`sim_nodes`), the tuner (`rlks_ros.tuning`),
the nodes and the experiments all take these from here. This module imports numpy only (no
pybullet, gymnasium, torch or rclpy), so a device driver can read the contract cheaply.

Phases are always ordered STF, STE, SWF, SWE (stance flexion, stance extension, swing flexion,
swing extension); every (4, ...) array follows that order. An impedance set is a (4, 3) array of
[K, B, theta_e] per phase:

- K: stiffness, N m/rad (>= 0)
- B: damping, N m s/rad (>= 0)
- theta_e: equilibrium knee angle, rad, flexion positive (0 = straight knee)

The knee extension torque is T = K (theta - theta_e) + B omega (paper, Sec. VII-C). A gait
feature per phase is (peak angle rad, duration s); its error is measured - target.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Phase", "PHASE_NAMES", "N_PHASES", "BODY_WEIGHT_RANGE", "IMPEDANCE_COLUMNS", "IMPEDANCE_UNITS",
    "FEATURE_COLUMNS", "FEATURE_UNITS", "FeatureSpec", "validate_impedance", "PrescribedImpedance",
    "load_prescribed", "prescribed_impedance", "PRESCRIBED_PATH",
    "FEATURES", "APPLIED", "COMMAND", "STATUS", "QUERY", "INFO", "FETCH", "LATCHED_TOPICS",
    "QosSpec", "LATCHED", "LATCHED_SUBSCRIPTION", "DEVICE_SUBSCRIPTION", "STREAM", "TUNER_STREAM",
    "TUNER_SERVICES", "KNEE_STATE", "KNEE_LOAD", "KNEE_PHASE", "KNEE_STREAM",
]

# Topic and service names, relative (a namespace, e.g. ``-r __ns:=/subject1``, moves a subject).
FEATURES = "gait_features"
"""rlks_msgs/GaitFeatures, device -> tuner, once per gait cycle, after that cycle's APPLIED."""
APPLIED = "applied_impedance"
"""rlks_msgs/ImpedanceCommand, device -> tuner: the impedance the device ran the cycle with."""
COMMAND = "impedance_command"
"""rlks_msgs/ImpedanceCommand, tuner -> device: apply from the next gait cycle on."""
STATUS = "tuner_status"
"""rlks_msgs/TunerStatus, tuner -> anyone watching, once per handled cycle."""
QUERY = "query_knowledge"
"""rlks_msgs/QueryKnowledge service of the knowledge server."""
INFO = "get_knowledge_info"
"""rlks_msgs/GetKnowledgeInfo service of the knowledge server."""
FETCH = "get_knowledge"
"""rlks_msgs/GetKnowledge service of the knowledge server: the knowledge file itself."""
KNEE_STATE = "knee_state"
"""sensor_msgs/JointState, device -> gait-cycle node, at the device's loop rate: the knee joint's
position (flexion rad, flexion positive) and velocity (rad/s), effort (N m) where present."""
KNEE_LOAD = "knee_load"
"""geometry_msgs/WrenchStamped, device -> gait-cycle node, one per KNEE_STATE sample with the same
stamp: the load cell's axial force on the prosthetic foot in force.z, N, positive when loaded."""
KNEE_PHASE = "knee_phase"
"""rlks_msgs/KneePhase, device -> gait-cycle node, optional: the controller's phase per KNEE_STATE
sample, with the same stamp (the node then uses it instead of detecting the phase)."""
LATCHED_TOPICS = (FEATURES, APPLIED)
"""Published transient_local (the last message kept) by the simulated plant; a device may publish
them with the rclpy default QoS instead (reliable, volatile)."""
TUNER_SERVICES = ("pause", "resume", "reset", "approve", "reject")
"""std_srvs/Trigger services of the tuner, private to it (``~/pause`` = ``<ns>/tuner/pause``)."""


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as data (history keep-last; `rlks_ros.rosutil.qos` makes the rclpy one)."""

    reliability: str
    """'reliable' or 'best_effort'."""
    durability: str
    """'transient_local' (the last messages kept for late joiners) or 'volatile'."""
    depth: int


LATCHED = QosSpec("reliable", "transient_local", 1)
"""The plant's publishers of FEATURES and APPLIED: the last cycle is latched."""
LATCHED_SUBSCRIPTION = QosSpec("reliable", "transient_local", 10)
"""The tuner's first subscription on each latched topic: gets the publisher's last message on joining."""
DEVICE_SUBSCRIPTION = QosSpec("reliable", "volatile", 10)
"""The tuner's second subscription on each latched topic: matches a publisher with the rclpy
default QoS (``create_publisher(T, topic, 10)``: reliable, volatile)."""
STREAM = QosSpec("reliable", "volatile", 10)
"""COMMAND and STATUS subscriptions (the device's, the session's monitor)."""
TUNER_STREAM = QosSpec("reliable", "volatile", 1000)
"""The tuner's publishers of COMMAND and STATUS: a reader whose side of the match lags (a recorder in
a process busy starting up) gets the commands sent since the tuner's side matched it, up to 1000
of them, where a depth of 10 lost the first ones (every reliable subscription matches it)."""
KNEE_STREAM = QosSpec("reliable", "volatile", 1000)
"""KNEE_STATE and KNEE_LOAD: 2 s of samples at 500 Hz queued, so a whole cycle published at once (the
simulator as fast as possible) reaches a subscriber on the same executor (a device's default
reliable QoS matches it)."""


class Phase(IntEnum):
    """Controller phases in their fixed order."""

    STF = 0
    STE = 1
    SWF = 2
    SWE = 3


PHASE_NAMES: tuple[str, ...] = tuple(p.name for p in Phase)
N_PHASES = len(PHASE_NAMES)
BODY_WEIGHT_RANGE: tuple[float, float] = (0.05, 0.15)
"""Normalised body weights the system accepts (the paper's model units; source subject 0.10)."""
IMPEDANCE_COLUMNS: tuple[str, ...] = ("K", "B", "theta_e")
IMPEDANCE_UNITS: tuple[str, ...] = ("N m/rad", "N m s/rad", "rad")
FEATURE_COLUMNS: tuple[str, ...] = ("peak_angle", "duration")
FEATURE_UNITS: tuple[str, ...] = ("rad", "s")


def _deg(*v: float) -> tuple[float, ...]:
    return tuple(float(np.deg2rad(x)) for x in v)


def _read_only(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class FeatureSpec:
    """Target features, tolerances and failure bounds (reference facts, Sec. VII-C); the (4, 2)
    arrays are computed once and read-only."""

    target_peak_rad: tuple[float, float, float, float] = field(
        default=_deg(16.0, 6.0, 62.0, 4.0)  # type: ignore[assignment]
    )
    """Target peak knee flexion per phase (STF, STE, SWF, SWE), rad: a normative adult
    profile (16 deg loading flexion, 6 deg late-stance minimum, 62 deg swing peak, 4 deg
    before heel strike)."""
    target_duration_s: tuple[float, float, float, float] = (0.12, 0.45, 0.13, 0.30)
    """Target phase durations (STF, STE, SWF, SWE), s, for a 1.0 s gait cycle: the loading
    peak at 12 %, pre-swing flexion from 57 %, the swing peak at 70 %, heel strike at 100 %.
    (STE ends when the knee starts flexing for pre-swing, after its late-stance minimum.)"""
    tol_peak_rad: float = float(np.deg2rad(1.0))
    """In tolerance when |peak error| < this, rad (1 deg)."""
    tol_duration_s: float = 0.02
    """In tolerance when |duration error| < this, s."""
    fail_peak_rad: tuple[float, float, float, float] = field(
        default=_deg(14.0, 10.0, 12.0, 8.0)  # type: ignore[assignment]
    )
    """Failure when |peak error| >= this per phase, rad (2 x [7, 5, 6, 4] deg)."""
    fail_duration_s: float = 0.2
    """Failure when |duration error| >= this, s."""

    @functools.cached_property
    def targets(self) -> NDArray[np.float64]:
        """(4, 2) array of [peak rad, duration s]."""
        return _read_only(np.stack([self.target_peak_rad, self.target_duration_s], axis=1).astype(float))

    @functools.cached_property
    def failure_bounds(self) -> NDArray[np.float64]:
        """(4, 2) array of failure bounds [peak rad, duration s]."""
        return _read_only(np.stack([self.fail_peak_rad, np.full(N_PHASES, self.fail_duration_s)],
                                   axis=1).astype(float))

    @functools.cached_property
    def tolerances(self) -> NDArray[np.float64]:
        """(4, 2) array of tolerances [peak rad, duration s]."""
        return _read_only(np.tile([self.tol_peak_rad, self.tol_duration_s], (N_PHASES, 1)).astype(float))

    def to_dict(self) -> dict[str, Any]:
        return {"failure_bounds": self.failure_bounds.tolist(), "tolerances": self.tolerances.tolist(),
                "targets": self.targets.tolist()}


def validate_impedance(impedance: ArrayLike, name: str = "impedance") -> NDArray[np.float64]:
    """Return `impedance` as a float (4, 3) array or raise ValueError naming the problem.

    K and B must be finite and >= 0 (a physical spring and damper), theta_e finite.
    """
    arr = np.asarray(impedance, dtype=np.float64)
    if arr.shape != (N_PHASES, len(IMPEDANCE_COLUMNS)):
        raise ValueError(
            f"{name} must have shape (4, 3) = phases {PHASE_NAMES} x {IMPEDANCE_COLUMNS}, "
            f"got shape {arr.shape}"
        )
    for i, phase in enumerate(PHASE_NAMES):
        for j, col in enumerate(IMPEDANCE_COLUMNS):
            v = arr[i, j]
            if not np.isfinite(v):
                raise ValueError(f"{name}[{phase}, {col}] = {v} is not finite")
            if j < 2 and v < 0.0:
                raise ValueError(
                    f"{name}[{phase}, {col}] = {v} {IMPEDANCE_UNITS[j]} is negative; "
                    f"{col} must be >= 0"
                )
    return arr.copy()


PRESCRIBED_PATH = Path(__file__).resolve().parent / "data" / "prescribed_impedance.json"
"""The shipped calibration (written by ``python -m sim_nodes.prosthesis.calibrate``)."""


@dataclass(frozen=True)
class PrescribedImpedance:
    """Prescribed impedances and where they came from."""

    impedance: NDArray[np.float64]
    """(4, 3) [K, B, theta_e] per phase, physical units."""
    body_weight: float
    """Normalised body weight the set was calibrated at."""
    target_features: NDArray[np.float64]
    """(4, 2) [peak rad, duration s] targets it was calibrated to."""
    achieved_features: NDArray[np.float64]
    """(4, 2) features it produced in calibration."""
    provenance: dict[str, Any]
    """Script, date and settings of the calibration run."""


def load_prescribed(path: str | Path | None = None) -> PrescribedImpedance:
    """Read the prescribed impedance JSON (default: the shipped calibration)."""
    p = Path(path) if path is not None else PRESCRIBED_PATH
    with p.open() as f:
        d = json.load(f)
    return PrescribedImpedance(
        impedance=validate_impedance(d["impedance"], name=f"{p.name}: impedance"),
        body_weight=float(d["body_weight"]),
        target_features=np.asarray(d["target_features"], dtype=np.float64),
        achieved_features=np.asarray(d["achieved_features"], dtype=np.float64),
        provenance=dict(d["provenance"]),
    )


def prescribed_impedance(path: str | Path | None = None) -> NDArray[np.float64]:
    """Just the (4, 3) prescribed impedance array."""
    return load_prescribed(path).impedance
