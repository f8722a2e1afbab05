"""Safety envelope of the impedance commands (ROS-free): bounds and a rate limit per parameter.

Every command the tuner publishes passes :meth:`SafetyEnvelope.apply`:

1. a proposal with a non-finite entry (or of the wrong shape) is rejected as a whole: the
   command stays at the current impedance (``ok`` False, ``reason`` says why), so a NaN never
   reaches the device;
2. rate limit: each parameter moves at most ``max_step`` x |prescribed| from the current
   impedance (default 10 % of |prescribed| per gait cycle);
3. bounds: each parameter stays within prescribed +- ``band`` x |prescribed| (default 50 %),
   and stiffness K and damping B never go below 0.

The bounds win over the rate limit: should the current impedance lie outside the bounds (a
device started outside the envelope), the command is brought inside the bounds at once and the
rate limit of that parameter is exceeded (``rate_exceeded`` says so). Arrays are (4, 3): phases
STF, STE, SWF, SWE x [K N m/rad, B N m s/rad, theta_e rad]. ``clipped`` flags (4, 3) the
parameters whose proposal the envelope changed (TunerStatus.clipped is its phase-major
flattening, index 3 * phase + j).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SafetyLimits", "SafetyEnvelope", "SafetyResult"]

SHAPE = (4, 3)


@dataclass(frozen=True)
class SafetyLimits:
    """Fractions of |prescribed| per parameter."""

    band: float = 0.5
    """Bounds: prescribed +- band x |prescribed| (K and B also >= 0)."""
    max_step: float = 0.1
    """Largest change of a parameter per command (gait cycle), x |prescribed|."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.band) and 0.0 <= self.band <= 10.0):
            raise ValueError(f"safety band = {self.band!r} is not allowed: use 0 .. 10 (fraction)")
        if not (np.isfinite(self.max_step) and 0.0 < self.max_step <= 10.0):
            raise ValueError(f"safety max_step = {self.max_step!r} is not allowed: use (0, 10] (fraction)")


@dataclass(frozen=True)
class SafetyResult:
    """What the envelope made of one proposal."""

    command: np.ndarray
    """(4, 3) the impedance to send."""
    clipped: np.ndarray
    """(4, 3) bool: the proposal of this parameter was changed (rate limit, bound, or rejected)."""
    ok: bool
    """False when the proposal was rejected as a whole (non-finite, wrong shape)."""
    reason: str = ""
    """Why the proposal was rejected or clipped; empty when it passed unchanged."""
    rate_exceeded: bool = False
    """The bounds forced a change larger than the rate limit (current impedance out of bounds)."""

    @property
    def clipped_flat(self) -> list[bool]:
        """Phase-major 12 flags, as TunerStatus.clipped."""
        return [bool(v) for v in self.clipped.reshape(-1)]


def _as_impedance(name: str, value: np.ndarray) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.size != 12:
        raise ValueError(f"{name} has {arr.size} values: expected 4 phases x [K, B, theta_e]")
    return arr.reshape(SHAPE)


class SafetyEnvelope:
    """Bounds and rate limit around a prescribed impedance (module docstring)."""

    def __init__(self, prescribed: np.ndarray, limits: SafetyLimits | None = None) -> None:
        self.limits = limits or SafetyLimits()
        p = _as_impedance("prescribed impedance", prescribed)
        if not np.all(np.isfinite(p)):
            raise ValueError("prescribed impedance contains non-finite values")
        self.prescribed = p.copy()
        width = self.limits.band * np.abs(p)
        self.lower = p - width
        self.lower[:, :2] = np.maximum(self.lower[:, :2], 0.0)
        self.upper = p + width
        self.max_delta = self.limits.max_step * np.abs(p)
        self._rate_allowance = self.max_delta * (1 + 1e-12) + 1e-15  # `rate_exceeded` beyond rounding

    def contains(self, impedance: np.ndarray) -> bool:
        """True when ``impedance`` is finite and within the bounds."""
        arr = np.asarray(impedance, dtype=np.float64)
        if arr.size != 12 or not np.all(np.isfinite(arr)):
            return False
        arr = arr.reshape(SHAPE)
        return bool(np.all(arr >= self.lower) and np.all(arr <= self.upper))

    def clip_to_bounds(self, impedance: np.ndarray) -> np.ndarray:
        """``impedance`` clipped into the bounds (no rate limit); ValueError when non-finite."""
        arr = _as_impedance("impedance", impedance)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"impedance contains non-finite values: {arr.tolist()}")
        return np.clip(arr, self.lower, self.upper)

    def apply(self, current: np.ndarray, proposed: np.ndarray) -> SafetyResult:
        """The command to send instead of ``proposed`` when the device is at ``current``."""
        cur = _as_impedance("current impedance", current)
        if not np.isfinite(cur).all():
            raise ValueError(f"current impedance contains non-finite values: {cur.tolist()}")
        prop = np.asarray(proposed, dtype=np.float64)
        if prop.size != 12:
            return SafetyResult(cur.clip(self.lower, self.upper), np.ones(SHAPE, dtype=bool), False,
                                f"proposal has {prop.size} values, not 12: rejected, holding")
        prop = prop.reshape(SHAPE)
        finite = np.isfinite(prop)
        if not finite.all():
            return SafetyResult(cur.clip(self.lower, self.upper), np.ones(SHAPE, dtype=bool), False,
                                f"non-finite proposal ({_names(~finite)}): rejected, holding")
        limited = prop.clip(cur - self.max_delta, cur + self.max_delta)
        command = limited.clip(self.lower, self.upper)
        clipped = command != prop
        rate_exceeded = bool((np.abs(command - cur) > self._rate_allowance).any())
        reasons = []
        if clipped.any() or rate_exceeded:
            rate, bound = limited != prop, command != limited
            if rate.any():
                reasons.append(f"rate limit ({_names(rate)})")
            if bound.any():
                reasons.append(f"bounds ({_names(bound)})")
            if rate_exceeded:
                reasons.append("current impedance outside the bounds: moved inside at once")
        return SafetyResult(command, clipped, True, "; ".join(reasons), rate_exceeded)

    def step_toward(self, current: np.ndarray, target: np.ndarray) -> SafetyResult:
        """One rate-limited step from ``current`` toward ``target`` (e.g. the trial's initial
        impedance after a failure); ``command`` equals the bounded target once it is reached."""
        return self.apply(current, target)

    def reached(self, command: np.ndarray, target: np.ndarray) -> bool:
        """True when ``command`` is the bounded ``target`` (exactly)."""
        return bool(np.array_equal(np.asarray(command).reshape(SHAPE), self.clip_to_bounds(target)))


_PHASES = ("STF", "STE", "SWF", "SWE")
_COLUMNS = ("K", "B", "theta_e")


def _names(mask: np.ndarray) -> str:
    idx = np.flatnonzero(mask).tolist()  # row-major: phase, then column
    names = [f"{_PHASES[i // 3]}.{_COLUMNS[i % 3]}" for i in idx[:4]]
    more = f" +{len(idx) - 4}" if len(idx) > 4 else ""
    return ", ".join(names) + more
