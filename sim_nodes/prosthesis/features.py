"""Gait features per phase from a simulated gait cycle (targets and bounds: `rlks_ros.contract`).

Feature of a phase = (peak angle in rad, duration in s):
- STF, SWF: the largest knee flexion in the phase (flexion peaks);
- STE, SWE: the smallest knee flexion in the phase (extension peaks);
- duration: time from the phase's start to its end within the gait cycle.
Angles use this package's convention, flexion positive (the lab's uses flexion negative).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rlks_ros.contract import N_PHASES, Phase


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
