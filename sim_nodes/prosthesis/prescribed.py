"""The prescribed impedance set: calibrated data shipped in data/prescribed_impedance.json.

Written by `python -m sim_nodes.prosthesis.calibrate`; the file records the impedance
(4 x 3 [K N m/rad, B N m s/rad, theta_e rad] per phase STF, STE, SWF, SWE), the body
weight it was calibrated at, the target and achieved features, and its provenance.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_nodes.prosthesis.phases import validate_impedance

DATA_DIR = Path(__file__).resolve().parent / "data"
PRESCRIBED_PATH = DATA_DIR / "prescribed_impedance.json"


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
