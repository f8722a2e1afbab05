"""Offline calibration of the prescribed impedance: `python -m sim_nodes.prosthesis.calibrate`.

Damped Gauss-Newton (Levenberg-Marquardt) on the 12 impedance parameters, in relative
coordinates p = p0 (1 + z), minimising the features' errors divided by their tolerances
(averaged over a few steady gait cycles after a fresh reset). The damping keeps the
solution close to the hand-found starting point, so the result stays a physically
ordinary impedance set. The result and its provenance go to data/prescribed_impedance.json.
`calibrate_impedance` is also used to find the best impedance at other body weights.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import platform
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb
from numpy.typing import ArrayLike, NDArray

from sim_nodes.prosthesis.features import FeatureSpec
from sim_nodes.prosthesis.phases import IMPEDANCE_COLUMNS, PHASE_NAMES, validate_impedance
from sim_nodes.prosthesis.prescribed import PRESCRIBED_PATH
from sim_nodes.prosthesis.walker import ProsthesisWalker, WalkerConfig

_D = float(np.pi / 180.0)
INITIAL_GUESS: tuple[tuple[float, float, float], ...] = (
    (900.0, 5.0, 10.0 * _D),
    (900.0, 10.0, 12.0 * _D),
    (100.0, 3.0, 50.0 * _D),
    (100.0, 12.0, 8.0 * _D),
)
"""Hand-found start (N m/rad, N m s/rad, rad): a regular gait near the normative profile."""


@dataclass(frozen=True)
class CalibrationConfig:
    """Settings of the offline calibration."""

    body_weight: float = 0.10
    """Normalised body weight to calibrate at (the source subject)."""
    n_cycles: int = 3
    """Gait cycles averaged per evaluation (after the walker's warm-up)."""
    max_iterations: int = 15
    """Levenberg-Marquardt iterations."""
    fd_step: float = 0.05
    """Relative finite-difference step of each parameter."""
    damping: float = 1.0
    """Initial Levenberg-Marquardt damping (on the relative coordinates)."""
    initial: tuple[tuple[float, float, float], ...] = field(default=INITIAL_GUESS)
    """Starting impedance (4 x 3)."""


def evaluate(
    impedance: ArrayLike, body_weight: float, n_cycles: int = 3,
    walker: ProsthesisWalker | None = None, config: WalkerConfig | None = None,
) -> tuple[NDArray[np.float64], bool]:
    """Mean features (4, 2) over `n_cycles` steady cycles after a reset, and whether any
    cycle failed."""
    w = walker or ProsthesisWalker(body_weight, config)
    if walker is not None:
        w.set_body_weight(body_weight)
    try:
        w.reset(impedance)
        results = w.run_cycles(impedance, n_cycles)
    finally:
        if walker is None:
            w.close()
    failed = any(r.failed for r in results)
    return np.mean([r.features for r in results], axis=0), failed


def calibrate_impedance(
    body_weight: float,
    initial: ArrayLike,
    spec: FeatureSpec | None = None,
    cfg: CalibrationConfig | None = None,
    walker_config: WalkerConfig | None = None,
    verbose: bool = False,
) -> dict[str, Any]:
    """Find an impedance meeting `spec`'s targets at `body_weight`, starting at `initial`."""
    spec = spec or FeatureSpec()
    cfg = cfg or CalibrationConfig()
    p0 = validate_impedance(initial, name="initial")
    targets, tol = spec.targets, spec.tolerances
    walker = ProsthesisWalker(body_weight, walker_config)

    def residual(z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        imp = np.maximum(p0 * (1.0 + z.reshape(4, 3)), 0.0)
        f, failed = evaluate(imp, body_weight, cfg.n_cycles, walker)
        r = ((f - targets) / tol).ravel()
        if failed:
            r = r + 100.0  # a failing gait is never an acceptable calibration point
        return r, f

    z = np.zeros(12)
    r, f = residual(z)
    lam = cfg.damping
    history = []
    try:
        for it in range(cfg.max_iterations):
            cost = float(r @ r)
            history.append(cost)
            if verbose:
                print(f"iter {it}: cost {cost:.3f} max|err/tol| {np.abs(r).max():.2f}")
            if np.all(np.abs(r) < 0.5):
                break
            jac = np.zeros((8, 12))
            for i in range(12):
                dz = z.copy()
                dz[i] += cfg.fd_step
                jac[:, i] = (residual(dz)[0] - r) / cfg.fd_step
            improved = False
            for _ in range(6):
                step = np.linalg.solve(jac.T @ jac + lam * np.eye(12), -jac.T @ r)
                step = np.clip(step, -0.2, 0.2)
                r_new, f_new = residual(z + step)
                if float(r_new @ r_new) < cost:
                    z, r, f = z + step, r_new, f_new
                    lam = max(lam / 3.0, 1e-3)
                    improved = True
                    break
                lam *= 4.0
            if not improved:
                break
    finally:
        walker.close()
    imp = np.maximum(p0 * (1.0 + z.reshape(4, 3)), 0.0)
    err = f - targets
    return {
        "impedance": imp,
        "features": f,
        "errors": err,
        "in_tolerance": bool(np.all(np.abs(err) < tol)),
        "cost_history": history,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=PRESCRIBED_PATH)
    ap.add_argument("--iterations", type=int, default=CalibrationConfig.max_iterations)
    args = ap.parse_args(argv)
    cfg = CalibrationConfig(max_iterations=args.iterations)
    spec = FeatureSpec()
    wcfg = WalkerConfig()
    res = calibrate_impedance(cfg.body_weight, cfg.initial, spec, cfg, wcfg, verbose=True)
    doc = {
        "description": "Prescribed FS-IC knee impedance meeting the target features at the "
        "source body weight. Rows STF, STE, SWF, SWE; columns K (N m/rad), B (N m s/rad), "
        "theta_e (rad, flexion positive). Features [peak rad, duration s].",
        "phases": list(PHASE_NAMES),
        "columns": list(IMPEDANCE_COLUMNS),
        "body_weight": cfg.body_weight,
        "impedance": np.round(res["impedance"], 6).tolist(),
        "target_features": spec.targets.tolist(),
        "achieved_features": np.round(res["features"], 6).tolist(),
        "errors": np.round(res["errors"], 6).tolist(),
        "in_tolerance": res["in_tolerance"],
        "provenance": {
            "script": "python -m sim_nodes.prosthesis.calibrate",
            "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "calibration": {k: v for k, v in asdict(cfg).items()},
            "walker": {k: v for k, v in asdict(wcfg).items() if not isinstance(v, dict)},
            "cost_history": [round(c, 4) for c in res["cost_history"]],
            "pybullet_api": pb.getAPIVersion(),
            "python": platform.python_version(),
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps({k: doc[k] for k in ("impedance", "achieved_features", "in_tolerance")}))
    return 0 if res["in_tolerance"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
