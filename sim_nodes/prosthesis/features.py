"""Gait features per phase, the target knee profile, tolerances and failure bounds.

Feature of a phase = (peak angle in rad, duration in s):
- STF, SWF: the largest knee flexion in the phase (flexion peaks);
- STE, SWE: the smallest knee flexion in the phase (extension peaks);
- duration: time from the phase's start to its end within the gait cycle.
Angles use this package's convention, flexion positive (the lab's uses flexion negative).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sim_nodes.prosthesis.phases import N_PHASES, Phase


def _deg(*v: float) -> tuple[float, ...]:
    return tuple(float(np.deg2rad(x)) for x in v)


@dataclass(frozen=True)
class FeatureSpec:
    """Target features, tolerances and failure bounds (reference facts, Sec. VII-C)."""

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

    @property
    def targets(self) -> NDArray[np.float64]:
        """(4, 2) array of [peak rad, duration s]."""
        return np.stack([self.target_peak_rad, self.target_duration_s], axis=1).astype(float)

    @property
    def failure_bounds(self) -> NDArray[np.float64]:
        """(4, 2) array of failure bounds [peak rad, duration s]."""
        return np.stack(
            [self.fail_peak_rad, np.full(N_PHASES, self.fail_duration_s)], axis=1
        ).astype(float)

    @property
    def tolerances(self) -> NDArray[np.float64]:
        """(4, 2) array of tolerances [peak rad, duration s]."""
        return np.tile([self.tol_peak_rad, self.tol_duration_s], (N_PHASES, 1)).astype(float)


def phase_features(
    t: NDArray[np.float64], theta: NDArray[np.float64], phase: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_], int]:
    """Features of one gait cycle from its samples.

    Returns (features (4, 2), present (4,), number of phase segments). A phase that never
    occurs has `present` False and features 0 (finite placeholders, never NaN).
    """
    feats = np.zeros((N_PHASES, 2))
    present = np.zeros(N_PHASES, dtype=bool)
    if len(t) == 0:
        return feats, present, 0
    change = np.flatnonzero(np.diff(phase)) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(t)]])
    dt = t[1] - t[0] if len(t) > 1 else 0.0
    for s, e in zip(starts, ends, strict=True):
        ph = int(phase[s])
        seg = theta[s:e]
        peak = seg.max() if ph in (Phase.STF, Phase.SWF) else seg.min()
        # A repeated phase keeps its first occurrence; the segment count flags the repeat.
        if not present[ph]:
            feats[ph] = (peak, (e - s) * dt)
            present[ph] = True
    return feats, present, len(starts)
