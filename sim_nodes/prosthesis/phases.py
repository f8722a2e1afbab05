"""Gait phases of the finite-state impedance controller and the impedance array layout.

Phases are always ordered STF, STE, SWF, SWE (stance flexion, stance extension, swing
flexion, swing extension); every (4, ...) array in this package follows that order.
An impedance set is a (4, 3) array of [K, B, theta_e] per phase:

- K: stiffness, N m/rad (>= 0)
- B: damping, N m s/rad (>= 0)
- theta_e: equilibrium knee angle, rad, flexion positive (0 = straight knee)

The knee extension torque is T = K (theta - theta_e) + B omega (paper, Sec. VII-C), with
theta the knee flexion angle and omega its rate; positive T extends the knee, so the law
is a spring-damper pulling theta toward theta_e.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray


class Phase(IntEnum):
    """Controller phases in their fixed order."""

    STF = 0
    STE = 1
    SWF = 2
    SWE = 3


PHASE_NAMES: tuple[str, ...] = tuple(p.name for p in Phase)
N_PHASES = len(PHASE_NAMES)
IMPEDANCE_COLUMNS: tuple[str, ...] = ("K", "B", "theta_e")
IMPEDANCE_UNITS: tuple[str, ...] = ("N m/rad", "N m s/rad", "rad")
FEATURE_COLUMNS: tuple[str, ...] = ("peak_angle", "duration")
FEATURE_UNITS: tuple[str, ...] = ("rad", "s")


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
