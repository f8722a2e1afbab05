"""A gait cycle's features from its samples (targets, tolerances and bounds: `rlks_ros.contract`).

Feature of a phase = (peak angle in rad, duration in s):
- STF, SWF: the largest knee flexion in the phase (flexion peaks);
- STE, SWE: the smallest knee flexion in the phase (extension peaks);
- duration: time from the phase's start to its end within the gait cycle.
A cycle runs from one heel strike (the start of STF) to the next. Angles use this package's
convention, flexion positive (the lab's uses flexion negative).

The simulator (`sim_nodes.prosthesis.walker`) and the gait-cycle node (`rlks_ros.gait.stream`)
both compute a cycle's features here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rlks_ros.contract import N_PHASES, Phase

__all__ = ["CycleFeatures", "cycle_features", "phase_features"]


def _segments(phase: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    change = np.flatnonzero(np.diff(phase)) + 1
    return np.concatenate([[0], change]), np.concatenate([change, [len(phase)]])


def phase_features(
    t: NDArray[np.float64], theta: NDArray[np.float64], phase: NDArray[np.int64],
    t_end: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], int]:
    """Features of one gait cycle from its samples.

    ``t_end`` None: the samples are uniform (the simulator's steps), and a phase lasts its number of
    samples times the sample period ``t[1] - t[0]``. ``t_end`` given (a stream, whose samples may be
    jittered or missing): a phase lasts from its first sample's stamp to the next phase's first
    sample's, the last one to ``t_end`` (the stamp of the heel strike that ends the cycle).

    Returns (features (4, 2), present (4,), number of phase segments). A phase that never
    occurs has `present` False and features 0 (finite placeholders, never NaN).
    """
    feats = np.zeros((N_PHASES, 2))
    present = np.zeros(N_PHASES, dtype=bool)
    if len(t) == 0:
        return feats, present, 0
    starts, ends = _segments(phase)
    dt = t[1] - t[0] if len(t) > 1 else 0.0
    for s, e in zip(starts, ends, strict=True):
        ph = int(phase[s])
        seg = theta[s:e]
        peak = seg.max() if ph in (Phase.STF, Phase.SWF) else seg.min()
        if t_end is None:
            duration = (e - s) * dt
        else:
            duration = (t[e] if e < len(t) else t_end) - t[s]
        # A repeated phase keeps its first occurrence; the segment count flags the repeat.
        if not present[ph]:
            feats[ph] = (peak, duration)
            present[ph] = True
    return feats, present, len(starts)


@dataclass(frozen=True)
class CycleFeatures:
    """A gait cycle's features and whether its phases came as they should."""

    features: NDArray[np.float64]
    """(4, 2) [peak angle rad, duration s] per phase (0 for a missing phase)."""
    present: NDArray[np.bool_]
    segments: tuple[tuple[str, int, int], ...]
    """(phase name, first sample, end sample) of each phase segment in order."""
    reason: str
    """'' when the cycle ran STF, STE, SWF, SWE once each in that order; else
    ``missing_phase:<names>`` or ``phase_order`` (a phase repeated or out of order)."""


def cycle_features(t: NDArray[np.float64], theta: NDArray[np.float64], phase: NDArray[np.int64],
                   t_end: float | None = None) -> CycleFeatures:
    """`phase_features` (``t_end`` as there) and the check of the cycle's phase sequence."""
    phase = np.asarray(phase, dtype=np.int64)
    feats, present, n_segments = phase_features(t, theta, phase, t_end)
    segments: tuple[tuple[str, int, int], ...] = ()
    if len(phase):
        starts, ends = _segments(phase)
        segments = tuple((Phase(int(phase[s])).name, int(s), int(e))
                         for s, e in zip(starts, ends, strict=True))
    reason = ""
    if not present.all():
        reason = "missing_phase:" + ",".join(Phase(i).name for i in range(N_PHASES) if not present[i])
    elif n_segments != N_PHASES or [s[0] for s in segments] != [p.name for p in Phase]:
        reason = "phase_order"
    return CycleFeatures(feats, present, segments, reason)
