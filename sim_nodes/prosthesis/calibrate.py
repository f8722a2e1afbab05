"""Offline calibration of the prescribed impedance: `python -m sim_nodes.prosthesis.calibrate`.

Damped Gauss-Newton (Levenberg-Marquardt) on the 12 impedance parameters, in relative
coordinates p = p0 (1 + z), minimising the features' errors divided by their tolerances
(averaged over a few steady gait cycles after a fresh reset) plus a prior w * z that keeps
the solution near the designed starting set (mostly its stiffnesses: B and theta_e do most
of the fitting). The result and its provenance go to data/prescribed_impedance.json.

The same routine, started from the prescribed set, finds the target-meeting impedance at
other body weights (`--body-weights 0.08 0.12`, written to data/body_weight_calibration.json):
a heavier subject loads the stance knee more, so the stance impedance that meets the same
targets is stiffer (see the README for the numbers).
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
from numpy.typing import ArrayLike, NDArray

from rlks_ros.contract import IMPEDANCE_COLUMNS, PHASE_NAMES, PRESCRIBED_PATH, FeatureSpec, validate_impedance
from sim_nodes.prosthesis._pybullet import pb
from sim_nodes.prosthesis.body import DATA_DIR
from sim_nodes.prosthesis.walker import ProsthesisWalker, WalkerConfig

_D = float(np.pi / 180.0)
INITIAL_GUESS: tuple[tuple[float, float, float], ...] = (
    (140.0, 11.0, 3.5 * _D),
    (450.0, 64.0, 2.3 * _D),
    (165.0, 7.0, 55.0 * _D),
    (285.0, 24.0, 7.0 * _D),
)
"""Designed start (N m/rad, N m s/rad, rad). The stiffnesses set where each phase works:
STF K near (about 1.5x) the buckling stiffness of the loaded knee, so stance flexion is
governed by load; a heavily damped STE (B/K ~ 0.14 s) whose damping times pre-swing; a
stiff SWF spring (the swing peak time follows its frequency); a stiff, damped SWE."""
BODY_WEIGHT_PATH = DATA_DIR / "body_weight_calibration.json"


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
    prior_weight: tuple[float, float, float] = (3.0, 0.5, 0.5)
    """Weight of the prior residual w * z on each parameter's relative change z from the
    starting set, per column (K, B, theta_e): a change of 1/w costs as much as one
    tolerance of feature error. It keeps the stiffness structure of the design (every
    phase's features respond to its own parameters) while B and theta_e do the fitting."""
    stop_at: float = 0.5
    """Stop when every feature error is below this fraction of its tolerance."""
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
    """Find an impedance meeting `spec`'s targets at `body_weight`, starting at `initial`.

    Returns impedance, features, errors (features - targets), in_tolerance, failed and
    cost_history (feature part of the cost, sum of squared errors / tolerance)."""
    spec = spec or FeatureSpec()
    cfg = cfg or CalibrationConfig()
    p0 = validate_impedance(initial, name="initial")
    targets, tol = spec.targets, spec.tolerances
    prior = np.tile(np.asarray(cfg.prior_weight, dtype=np.float64), 4)
    walker = ProsthesisWalker(body_weight, walker_config)

    def params(z: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.maximum(p0 * (1.0 + z.reshape(4, 3)), 0.0)

    def residual(z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
        f, failed = evaluate(params(z), body_weight, cfg.n_cycles, walker)
        r = ((f - targets) / tol).ravel()
        if failed:
            r = r + 100.0  # a failing gait is never an acceptable calibration point
        return np.concatenate([r, prior * z]), f, failed

    z = np.zeros(12)
    r, f, failed = residual(z)
    lam = cfg.damping
    history: list[float] = []
    n_res = len(r)
    try:
        for it in range(cfg.max_iterations + 1):
            cost = float(r @ r)
            history.append(float(r[:8] @ r[:8]))
            if verbose:
                print(f"iter {it}: cost {cost:.3f} max|err/tol| {np.abs(r[:8]).max():.2f}")
            if np.all(np.abs(r[:8]) < cfg.stop_at) or it == cfg.max_iterations:
                break
            jac = np.zeros((n_res, 12))
            for i in range(12):
                dz = z.copy()
                dz[i] += cfg.fd_step
                jac[:, i] = (residual(dz)[0] - r) / cfg.fd_step
            improved = False
            for _ in range(6):
                step = np.linalg.solve(jac.T @ jac + lam * np.eye(12), -jac.T @ r)
                step = np.clip(step, -0.2, 0.2)
                r_new, f_new, failed_new = residual(z + step)
                if float(r_new @ r_new) < cost:
                    z, r, f, failed = z + step, r_new, f_new, failed_new
                    lam = max(lam / 3.0, 1e-3)
                    improved = True
                    break
                lam *= 4.0
            if not improved:
                break
    finally:
        walker.close()
    err = f - targets
    return {
        "impedance": params(z),
        "features": f,
        "errors": err,
        "in_tolerance": bool(np.all(np.abs(err) < tol)) and not failed,
        "failed": bool(failed),
        "cost_history": history,
    }


def _provenance(cfg: CalibrationConfig, wcfg: WalkerConfig) -> dict[str, Any]:
    return {
        "script": "python -m sim_nodes.prosthesis.calibrate",
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "calibration": {k: v for k, v in asdict(cfg).items()},
        "walker": {k: v for k, v in asdict(wcfg).items() if not isinstance(v, dict)},
        "gait_period_s": wcfg.gait.period_s,
        "pybullet_api": pb.getAPIVersion(),
        "python": platform.python_version(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=PRESCRIBED_PATH)
    ap.add_argument("--iterations", type=int, default=CalibrationConfig.max_iterations)
    ap.add_argument("--body-weights", type=float, nargs="*", default=[0.08, 0.12],
                    help="also calibrate at these body weights (from the prescribed set)")
    ap.add_argument("--body-weight-out", type=Path, default=BODY_WEIGHT_PATH)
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
        "provenance": {**_provenance(cfg, wcfg),
                       "cost_history": [round(c, 4) for c in res["cost_history"]]},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps({k: doc[k] for k in ("impedance", "achieved_features", "in_tolerance")}))
    ok = res["in_tolerance"]
    if args.body_weights:
        p10 = np.round(res["impedance"], 6)
        entries = {}
        for bw in args.body_weights:
            f_src, failed_src = evaluate(p10, bw, cfg.n_cycles, config=wcfg)
            cal = calibrate_impedance(bw, p10, spec, CalibrationConfig(
                body_weight=bw, max_iterations=args.iterations), wcfg, verbose=True)
            entries[f"{bw:.2f}"] = {
                "body_weight": bw,
                "source_impedance_errors": np.round(f_src - spec.targets, 6).tolist(),
                "source_impedance_failed": bool(failed_src),
                "source_in_tolerance": bool(np.all(np.abs(f_src - spec.targets)
                                                   < spec.tolerances)) and not failed_src,
                "impedance": np.round(cal["impedance"], 6).tolist(),
                "relative_change_from_source": np.round(cal["impedance"] / p10 - 1.0,
                                                        4).tolist(),
                "achieved_features": np.round(cal["features"], 6).tolist(),
                "errors": np.round(cal["errors"], 6).tolist(),
                "in_tolerance": cal["in_tolerance"],
            }
            ok = ok and cal["in_tolerance"]
        bdoc = {
            "description": "Target-meeting impedance at other body weights, calibrated from "
            "the prescribed (0.10) set with the same routine and targets. The 0.10 set's "
            "errors at each weight are in source_impedance_errors.",
            "source_impedance": p10.tolist(),
            "target_features": spec.targets.tolist(),
            "body_weights": entries,
            "provenance": _provenance(cfg, wcfg),
        }
        args.body_weight_out.write_text(json.dumps(bdoc, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
