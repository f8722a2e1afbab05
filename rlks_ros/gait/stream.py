"""The gait cycles of a knee's stream of samples, each one checked before it becomes features.

A powered knee streams its joint state (knee angle and velocity, at 200-500 Hz) and, where it has a
load cell, the load on its foot; some devices also publish their controller's phase. `CycleSegmenter`
turns such a stream into gait cycles, heel strike to heel strike:

- the phase of each sample is the device's where the sample carries one, else the phase machine's
  (`phases.PhaseMachine`, the same rules and thresholds the simulated knee's controller switches
  with), from the knee angle, its velocity and the load;
- a cycle ends at the next heel strike (STF right after a swing phase) and its features are
  `features.cycle_features` of its samples, durations from their stamps. After the stream starts
  or resumes after a gap, a cycle starts only at a heel strike seen whole: STF after a swing
  sample of the device's phase, or the phase machine's third heel strike (its first may be a
  stance it joined midway, its second late by the phases it ran out of step; seen in the tests);
- every cycle is checked, and what fails a check is named, never hidden in plausible-looking
  features:

  - **the measurement** (`StreamCycle.invalid`): a stamp not later than the one before (a duplicate
    or a reordered sample; the sample is dropped), a non-finite value (dropped), a gap between
    samples longer than `StreamLimits.max_gap_periods` sample periods, more than
    `StreamLimits.max_missing` of the samples the cycle's duration implies missing. Such a cycle
    says nothing about the gait: the tuner holds the impedance and learns nothing from it;
  - **the gait** (`StreamCycle.failure`): a missing or repeated phase, or a cycle shorter or longer
    than `StreamLimits.cycle_s` (a cycle still open at the upper bound is closed there as
    ``timeout``, as the simulated walker reports one, and the next heel strike starts the next).
    The measurement is fine and the gait failed: the tuner treats it as the device's failed cycle.

`StampPairing` pairs each joint-state sample with the load (and, from a device that publishes it,
the phase) sample of the same stamp (the topics arrive in any interleaving); a joint state whose
partners do not come within a few samples is dropped, and the cycle counts it as missing.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rlks_ros.contract import N_PHASES, Phase
from rlks_ros.gait.features import cycle_features
from rlks_ros.gait.phases import PhaseMachine, PhaseMachineConfig

__all__ = ["KneeSample", "StreamLimits", "StreamCycle", "CycleSegmenter", "StampPairing", "NO_PHASE"]

NO_PHASE = -1
"""`KneeSample.phase` of a device that does not publish its phase."""

_SWING = (int(Phase.SWF), int(Phase.SWE))
_SYNC_STRIKES = 2
"""Heel strikes the phase machine reports after a start or a gap before one starts a cycle."""


@dataclass(frozen=True)
class KneeSample:
    """One sample of the knee's stream."""

    stamp_ns: int
    """The sample's time stamp, ns (the device's clock)."""
    theta: float
    """Knee flexion, rad (flexion positive, the contract's convention)."""
    omega: float
    """Knee flexion rate, rad/s."""
    load: float = math.nan
    """Load on the prosthetic foot, a fraction of body weight (NaN: the device has no load signal;
    then it must publish its phase)."""
    phase: int = NO_PHASE
    """The device's controller phase (`contract.Phase`), or `NO_PHASE`."""


@dataclass(frozen=True)
class StreamLimits:
    """The checks of a stream's cycles (`CycleSegmenter`)."""

    rate_hz: float = 500.0
    """The stream's nominal sample rate, Hz (the phase machine's step is its period)."""
    max_missing: float = 0.05
    """Largest fraction of a cycle's samples (its duration x the rate) that may be missing."""
    max_gap_periods: float = 2.5
    """Longest interval between two samples, in sample periods (2.5: one missing sample in a row
    at most, so a phase boundary moves by at most one period)."""
    cycle_s: tuple[float, float] = (0.4, 1.8)
    """Plausible cycle durations, s (the simulated walker's timeout is 1.8 s)."""
    phase: PhaseMachineConfig = field(default_factory=PhaseMachineConfig)
    """The phase rules for a device that does not publish its phase."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz >= 50.0):
            raise ValueError(f"StreamLimits.rate_hz = {self.rate_hz!r} is not allowed: >= 50 Hz")
        if not (math.isfinite(self.max_missing) and 0.0 <= self.max_missing < 1.0):
            raise ValueError(f"StreamLimits.max_missing = {self.max_missing!r} is not allowed: [0, 1)")
        if not (math.isfinite(self.max_gap_periods) and self.max_gap_periods > 1.0):
            raise ValueError(f"StreamLimits.max_gap_periods = {self.max_gap_periods!r} is not allowed: > 1")
        lo, hi = self.cycle_s
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise ValueError(f"StreamLimits.cycle_s = {self.cycle_s!r} is not allowed: 0 < low < high")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class StreamCycle:
    """One gait cycle of the stream, heel strike to heel strike."""

    index: int
    """Cycles closed by the segmenter, from 0."""
    start_ns: int
    """Stamp of its heel strike."""
    end_ns: int
    """Stamp of the heel strike that ended it (for a ``timeout``: of the sample that closed it)."""
    features: NDArray[np.float64]
    """(4, 2) [peak angle rad, duration s] per phase; 0 where `invalid` (nothing to trust)."""
    samples: int
    """Samples it was computed from."""
    expected: int
    """Samples its duration implies at the nominal rate."""
    invalid: str = ""
    """'' when the measurement passed every check; else why not (module docstring)."""
    failure: str = ""
    """'' when the gait passed every check; else the gait's failure (module docstring)."""

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9


class CycleSegmenter:
    """The checked gait cycles of one knee's stream (module docstring): `push` each sample in the
    order it arrived; it returns the cycle the sample ended, if any."""

    def __init__(self, limits: StreamLimits | None = None) -> None:
        self.limits = limits or StreamLimits()
        self._pm = PhaseMachine(self.limits.phase, self.limits.period_s)
        self._max_gap_ns = self.limits.max_gap_periods * self.limits.period_s * 1e9
        self._last_ns: int | None = None
        self._prev_phase: int | None = None
        self._strikes = 0
        self._open = False
        self._ns: list[int] = []
        self._theta: list[float] = []
        self._phase: list[int] = []
        self._damage: list[str] = []
        self.index = 0
        self.dropped = 0
        """Samples dropped (out of order or non-finite)."""

    def _note(self, what: str) -> None:
        if self._open and what not in self._damage:
            self._damage.append(what)

    def push(self, sample: KneeSample) -> StreamCycle | None:
        ns = int(sample.stamp_ns)
        if self._last_ns is not None and ns <= self._last_ns:
            self.dropped += 1
            self._note("stamps out of order")
            return None
        own_phase = sample.phase != NO_PHASE
        values = (sample.theta, sample.omega) if own_phase else (sample.theta, sample.omega, sample.load)
        bad = None
        if own_phase and sample.phase not in range(N_PHASES):
            bad = "a phase outside 0-3"
        elif not all(math.isfinite(v) for v in values):
            bad = "non-finite values"
        if bad is not None:
            self.dropped += 1
            self._last_ns = ns
            self._note(bad)
            return None
        if self._last_ns is not None and ns - self._last_ns > self._max_gap_ns:
            self._note("a gap between samples")
            self._prev_phase, self._strikes = None, 0  # nothing before the gap says where a cycle starts
            self._pm.reset(Phase.SWE)
        self._last_ns = ns
        if own_phase:
            phase = int(sample.phase)
            strike = phase == Phase.STF and self._prev_phase in _SWING
        else:
            p, strike = self._pm.update(float(sample.theta), float(sample.omega), float(sample.load))
            phase = int(p)
            if strike and self._strikes < _SYNC_STRIKES:
                # the phase machine's first heel strike after a start or a gap may be the load of a
                # stance it joined midway, and the one after it late by the phases it then ran
                # out of step: cycles start from its third
                strike, self._strikes = False, self._strikes + 1
        self._prev_phase = phase
        out = None
        if strike:
            if self._open:
                out = self._close(ns)
            self._open, self._damage = True, []
            self._ns, self._theta, self._phase = [], [], []
        elif self._open and (ns - self._ns[0]) * 1e-9 > self.limits.cycle_s[1]:
            out = self._close(ns, timeout=True)  # no heel strike in time: wait for the next one
            self._open = False
        if self._open:
            self._ns.append(ns)
            self._theta.append(float(sample.theta))
            self._phase.append(phase)
        return out

    def _close(self, end_ns: int, timeout: bool = False) -> StreamCycle:
        lim = self.limits
        ns0 = self._ns[0]
        t = (np.asarray(self._ns, dtype=np.int64) - ns0) * 1e-9
        duration = (end_ns - ns0) * 1e-9
        expected = max(1, round(duration * lim.rate_hz))
        n = len(self._ns)
        invalid = list(self._damage)
        missing = expected - n
        if missing > lim.max_missing * expected:
            invalid.append(f"{missing} of {expected} samples missing")
        cf = cycle_features(t, np.asarray(self._theta), np.asarray(self._phase, dtype=np.int64), duration)
        lo, hi = lim.cycle_s
        if timeout:
            failure = "timeout"
        elif not lo <= duration <= hi:
            failure = f"cycle of {duration:.3f} s outside [{lo:g}, {hi:g}] s"
        else:
            failure = cf.reason
        reason = "; ".join(invalid)
        cycle = StreamCycle(self.index, ns0, end_ns, np.zeros((N_PHASES, 2)) if reason else cf.features,
                            n, expected, reason, "" if reason else failure)
        self.index += 1
        return cycle


class StampPairing:
    """Joint-state samples paired with the load and/or the phase sample of the same stamp, in the
    joint states' order (module docstring). ``load``, ``phase``: which partners a sample needs;
    ``window``: joint states that may wait for them. `state` and `partner` return the samples they
    completed, as `KneeSample`s (load NaN and phase `NO_PHASE` where not paired)."""

    def __init__(self, window: int = 8, load: bool = True, phase: bool = False) -> None:
        if window < 1:
            raise ValueError(f"StampPairing window = {window!r} is not allowed: >= 1")
        if not (load or phase):
            raise ValueError("StampPairing: pair the joint state with a load, a phase or both")
        self.window = int(window)
        self.kinds = tuple(k for k, on in (("load", load), ("phase", phase)) if on)
        self._states: deque[tuple[int, float, float]] = deque()
        self._partners: dict[str, dict[int, float]] = {k: {} for k in self.kinds}
        self.dropped = 0
        """Joint states dropped because a partner never came."""

    def state(self, stamp_ns: int, theta: float, omega: float) -> list[KneeSample]:
        self._states.append((int(stamp_ns), float(theta), float(omega)))
        return self._flush()

    def partner(self, kind: str, stamp_ns: int, value: float) -> list[KneeSample]:
        """The ``kind`` ('load' or 'phase') sample of ``stamp_ns``."""
        got = self._partners[kind]
        got[int(stamp_ns)] = value
        while len(got) > 4 * self.window:
            del got[next(iter(got))]
        return self._flush()

    def load(self, stamp_ns: int, load: float) -> list[KneeSample]:
        return self.partner("load", stamp_ns, float(load))

    def phase(self, stamp_ns: int, phase: int) -> list[KneeSample]:
        return self.partner("phase", stamp_ns, int(phase))

    def _flush(self) -> list[KneeSample]:
        out = []
        while self._states:
            ns, theta, omega = self._states[0]
            if all(ns in self._partners[k] for k in self.kinds):
                got = {k: self._partners[k].pop(ns) for k in self.kinds}
                out.append(KneeSample(ns, theta, omega, float(got.get("load", math.nan)),
                                      int(got.get("phase", NO_PHASE))))
            elif len(self._states) > self.window:
                self.dropped += 1
            else:
                break
            self._states.popleft()
        return out
