"""Is the plant worth tuning? Feature sensitivity, body-weight transfer, start difficulty, speed.

`sensitivity_report` sweeps each phase's K, B and theta_e over +-`frac` of the prescribed
value (others fixed) and records that phase's peak and duration (mean of steady cycles
after a reset), whether every point walked regularly (no failure flag, exactly one
STF -> STE -> SWF -> SWE cycle per gait cycle), whether the response is smooth (no
adjacent step larger than `jump_factor` times the mean step and 2 tolerances), monotone,
and whether it moves by more than the tolerance. It also evaluates the prescribed set at
other body weights, and the target-meeting set there when data/body_weight_calibration.json
has one. `initial_tolerance_fraction` measures how often a randomly perturbed start is
already in tolerance; `benchmark_speed` measures cycles per second.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from typing import Any

import numpy as np
import pybullet as pb
from numpy.typing import ArrayLike

from rlks_ros.contract import (
    FEATURE_COLUMNS,
    IMPEDANCE_COLUMNS,
    PHASE_NAMES,
    FeatureSpec,
    prescribed_impedance,
)
from sim_nodes.prosthesis.body import DATA_DIR
from sim_nodes.prosthesis.walker import ProsthesisWalker, WalkerConfig


def _features(walker: ProsthesisWalker, imp, n_cycles: int):
    walker.reset(imp)
    res = walker.run_cycles(imp, n_cycles)
    failed = [r.reason for r in res if r.failed]
    failed += [f"segments:{len(r.phase_sequence)}" for r in res
               if not r.failed and len(r.phase_sequence) != len(PHASE_NAMES)]
    return np.mean([r.features for r in res], axis=0), failed


def sensitivity_report(
    body_weight: float = 0.10,
    frac: float = 0.2,
    n_points: int = 5,
    n_cycles: int = 3,
    impedance: ArrayLike | None = None,
    body_weights: tuple[float, ...] = (0.08, 0.12),
    phases: tuple[int, ...] = (0, 1, 2, 3),
    jump_factor: float = 3.0,
    config: WalkerConfig | None = None,
) -> dict[str, Any]:
    """Sensitivity of each phase's features to its own parameters (JSON-ready dict)."""
    if n_points < 3 or n_points % 2 == 0:
        raise ValueError(f"n_points = {n_points!r} must be odd and >= 3")
    spec = FeatureSpec()
    tol = spec.tolerances[0]
    base = np.asarray(impedance if impedance is not None else prescribed_impedance(), float)
    walker = ProsthesisWalker(body_weight, config)
    scales = np.linspace(-frac, frac, n_points)
    try:
        f0, fail0 = _features(walker, base, n_cycles)
        report: dict[str, Any] = {
            "body_weight": body_weight, "frac": frac, "scales": scales.tolist(),
            "tolerance": {"peak_rad": float(tol[0]), "duration_s": float(tol[1])},
            "base_features": f0.tolist(), "base_failures": fail0,
            "target_features": spec.targets.tolist(), "phases": {},
        }
        all_ok = True
        for ph in phases:
            name = PHASE_NAMES[ph]
            entry: dict[str, Any] = {"params": {}}
            moved = np.zeros(2, dtype=bool)
            for j, pname in enumerate(IMPEDANCE_COLUMNS):
                vals = np.zeros((n_points, 2))
                failures: list[str] = []
                for k, s in enumerate(scales):
                    imp = base.copy()
                    imp[ph, j] *= 1.0 + s
                    f, fl = (f0, fail0) if s == 0 else _features(walker, imp, n_cycles)
                    vals[k] = f[ph]
                    failures += fl
                steps = np.abs(np.diff(vals, axis=0))
                span = np.abs(vals[-1] - vals[0])
                smooth = [
                    bool(np.all(steps[:, c] <= max(jump_factor * steps[:, c].mean(), 2 * tol[c])))
                    for c in range(2)
                ]
                d = np.diff(vals, axis=0)
                monotone = [bool(np.all(d[:, c] >= -tol[c] / 2) or np.all(d[:, c] <= tol[c] / 2))
                            for c in range(2)]
                responds = [bool(np.ptp(vals[:, c]) > tol[c]) for c in range(2)]
                moved |= np.array(responds)
                entry["params"][pname] = {
                    "values": (base[ph, j] * (1 + scales)).tolist(),
                    FEATURE_COLUMNS[0]: vals[:, 0].tolist(),
                    FEATURE_COLUMNS[1]: vals[:, 1].tolist(),
                    "change_minus": (vals[0] - f0[ph]).tolist(),
                    "change_plus": (vals[-1] - f0[ph]).tolist(),
                    "span": span.tolist(),
                    "smooth": smooth, "monotone": monotone, "responds": responds,
                    "regular": not failures, "failures": failures,
                }
                all_ok &= all(smooth) and not failures
            entry["peak_responds"] = bool(moved[0])
            entry["duration_responds"] = bool(moved[1])
            all_ok &= bool(moved.all())
            report["phases"][name] = entry
        report["all_requirements_met"] = bool(all_ok)
        report["body_weight_transfer"] = _transfer(walker, base, body_weight, body_weights,
                                                   n_cycles, spec)
    finally:
        walker.close()
    return report


def _transfer(walker, base, bw0, body_weights, n_cycles, spec) -> dict[str, Any]:
    """Errors of the source impedance at each body weight, and of the target-meeting set
    found there by calibration (data/body_weight_calibration.json), when present."""
    calibrated: dict[str, Any] = {}
    path = DATA_DIR / "body_weight_calibration.json"
    if path.exists():
        calibrated = json.loads(path.read_text()).get("body_weights", {})
    out = {}
    tol = spec.tolerances
    for bw in body_weights:
        walker.set_body_weight(bw)
        f_src, fl_src = _features(walker, base, n_cycles)
        e_src = f_src - spec.targets
        entry: dict[str, Any] = {
            "source_impedance_errors": e_src.tolist(),
            "source_in_tolerance": bool(np.all(np.abs(e_src) < tol)) and not fl_src,
        }
        cal = calibrated.get(f"{bw:.2f}")
        if cal is not None:
            imp = np.asarray(cal["impedance"], dtype=float)
            f_cal, fl_cal = _features(walker, imp, n_cycles)
            e_cal = f_cal - spec.targets
            entry.update({
                "calibrated_impedance": imp.tolist(),
                "calibrated_relative_change": (imp / base - 1.0).tolist(),
                "calibrated_errors": e_cal.tolist(),
                "calibrated_in_tolerance": bool(np.all(np.abs(e_cal) < tol)) and not fl_cal,
            })
        out[f"{bw:.2f}"] = entry
    walker.set_body_weight(bw0)
    return out


def initial_tolerance_fraction(
    n_starts: int = 100, noise: float = 0.1, body_weight: float = 0.10, seed: int = 0,
    impedance: ArrayLike | None = None, config: WalkerConfig | None = None,
) -> dict[str, Any]:
    """How hard is the tuning task at the start? For `n_starts` impedances drawn like the
    environment does (prescribed x (1 + U(-noise, noise)) per parameter), the fraction whose
    first gait cycle after reset is in tolerance, per phase and for all four together."""
    spec = FeatureSpec()
    base = np.asarray(impedance if impedance is not None else prescribed_impedance(), float)
    rng = np.random.default_rng(seed)
    walker = ProsthesisWalker(body_weight, config)
    inside = np.zeros((n_starts, len(PHASE_NAMES)), dtype=bool)
    peak_in = np.zeros_like(inside)
    dur_in = np.zeros_like(inside)
    errors = np.zeros((n_starts, len(PHASE_NAMES), 2))
    failed = 0
    try:
        for i in range(n_starts):
            imp = base * (1.0 + rng.uniform(-noise, noise, size=base.shape))
            walker.reset(imp)
            r = walker.run_cycle(imp)
            err = r.features - spec.targets
            errors[i] = err
            failed += bool(r.failed)
            ok = np.abs(err) < spec.tolerances
            peak_in[i], dur_in[i] = ok[:, 0], ok[:, 1]
            inside[i] = ok.all(axis=1) & (not r.failed)
    finally:
        walker.close()
    return {
        "n_starts": n_starts, "noise": noise, "body_weight": body_weight,
        "in_tolerance_fraction": dict(zip(PHASE_NAMES, inside.mean(axis=0).tolist(),
                                          strict=True)),
        "all_phases_in_tolerance_fraction": float(inside.all(axis=1).mean()),
        "peak_in_tolerance_fraction": peak_in.mean(axis=0).tolist(),
        "duration_in_tolerance_fraction": dur_in.mean(axis=0).tolist(),
        "mean_abs_error": np.abs(errors).mean(axis=0).tolist(),
        "failed_starts": failed,
    }


def solver_check(iterations: tuple[int, ...] = (10, 15, 20, 30),
                 body_weights: tuple[float, ...] = (0.08, 0.10, 0.12), random_starts: int = 5,
                 n_cycles: int = 3, seed: int = 0) -> dict[str, Any]:
    """How far fewer solver iterations move the features from today's plant (``WalkerConfig()``):
    per body weight the prescribed impedance and ``random_starts`` random ones (each entry +-20 %),
    the mean features of ``n_cycles`` steady cycles after a reset (3 x 6 = 18 cases by default).
    For each count: the largest change of a peak (deg) and of a duration (ms) over the cases, whether
    any case failed or walked another phase sequence, and the cycle's wall time against today's."""
    rng = np.random.default_rng(seed)
    p = prescribed_impedance()
    imps = [p] + [p * (1 + rng.uniform(-0.2, 0.2, p.shape)) for _ in range(random_starts)]
    base = WalkerConfig()

    def features(cfg: WalkerConfig) -> tuple[list[np.ndarray], list[list[str]], float]:
        out, failures, seconds = [], [], 0.0
        for bw in body_weights:
            walker = ProsthesisWalker(bw, cfg)
            try:
                for imp in imps:
                    t0 = time.perf_counter()
                    f, failed = _features(walker, imp, n_cycles)
                    seconds += time.perf_counter() - t0
                    out.append(f)
                    failures.append(failed)
            finally:
                walker.close()
        return out, failures, seconds

    ref, ref_failed, ref_s = features(base)
    rows = {}
    for n in iterations:
        got, failed, sec = features(replace(base, solver_iterations=int(n)))
        d = np.abs(np.asarray(got) - np.asarray(ref))
        rows[str(n)] = {"max_peak_deg": float(np.degrees(d[:, :, 0].max())),
                        "max_duration_ms": float(1e3 * d[:, :, 1].max()),
                        "failures_differ": failed != ref_failed, "time_ratio": sec / ref_s}
    return {"cases": len(ref), "body_weights": list(body_weights), "n_cycles": n_cycles,
            "reference_iterations": base.solver_iterations, "iterations": rows}


def benchmark_speed(
    n_cycles: int = 40, body_weight: float = 0.10, impedance: ArrayLike | None = None,
    config: WalkerConfig | None = None, repeats: int = 3,
) -> dict[str, Any]:
    """Gait cycles per second of simulation in DIRECT mode on this core, and the plant-time floor
    it is measured against in the same run.

    Two walkers of the same config are reset alike; being deterministic, they walk the same
    ``n_cycles`` bit for bit. One walks them as the plant does (``seconds_per_cycle``). The other
    walks them with its joint-torque calls recorded, is put back to its state after the reset
    (``pybullet.saveState`` / ``restoreState``) and replays those calls with no controller logic: per
    step the same ``getJointStates``, ``getContactPoints``, ``setJointMotorControlArray`` and
    ``stepSimulation`` calls (``bare_seconds_per_cycle``). The replay is checked to end in the
    plant's own final state. Each is the median of ``repeats`` timed passes (the plant re-walking
    from a restored state too)."""
    imp = np.asarray(impedance if impedance is not None else prescribed_impedance(), float)
    walker, twin = ProsthesisWalker(body_weight, config), ProsthesisWalker(body_weight, config)
    try:
        t0 = time.perf_counter()
        twin.reset(imp)
        t_reset = time.perf_counter() - t0
        forces, res = _recorded_cycles(twin, imp, n_cycles)
        plant = [_timed_cycles(walker, imp, n_cycles) for _ in range(repeats)]
        bare = [_timed_replay(twin, forces) for _ in range(repeats)]
    finally:
        walker.close()
        twin.close()
    elapsed = float(np.median([p[0] for p in plant]))
    bare_s = float(np.median(bare))
    sim_time = float(sum(r.duration_s for r in res))
    return {
        "n_cycles": n_cycles,
        "repeats": repeats,
        "cycles_per_second": n_cycles / elapsed,
        "real_time_factor": sim_time / elapsed,
        "seconds_per_cycle": elapsed / n_cycles,
        "bare_seconds_per_cycle": bare_s / n_cycles,
        "ratio_to_bare": elapsed / bare_s,
        "steps_per_cycle": len(forces) / n_cycles,
        "reset_seconds": t_reset,
        "failed_cycles": sum(r.failed for r in res),
        "dt": walker.config.dt,
        "solver_iterations": walker.config.solver_iterations,
    }


def _bullet(walker: ProsthesisWalker) -> tuple[int, int, list[int], int, int]:
    h = walker._h
    assert h is not None
    return walker._client, h.body, walker._joints, h.ground, h.feet[0]


def _recorded_cycles(walker: ProsthesisWalker, imp: np.ndarray, n_cycles: int) -> tuple[list, list]:
    """Walk ``n_cycles`` recording every joint-torque call; afterwards the walker's physics is back
    at its state before them (a saved state, kept on the walker for the replay)."""
    cid = walker._client
    walker._bare_start = pb.saveState(physicsClientId=cid)
    forces: list[list[float]] = []
    call = pb.setJointMotorControlArray

    def recording(*args: Any, **kwargs: Any) -> Any:
        forces.append(list(kwargs["forces"]))
        return call(*args, **kwargs)

    pb.setJointMotorControlArray = recording
    try:
        res = walker.run_cycles(imp, n_cycles)
    finally:
        pb.setJointMotorControlArray = call
    walker._bare_end = _base_state(walker)
    return forces, res


def _base_state(walker: ProsthesisWalker) -> tuple:
    cid, body, joints, _, _ = _bullet(walker)
    return tuple(s[:2] for s in pb.getJointStates(body, joints, physicsClientId=cid))


def _timed_cycles(walker: ProsthesisWalker, imp: np.ndarray, n_cycles: int) -> tuple[float, list]:
    """Seconds for the plant to walk ``n_cycles`` after a reset (untimed; the walker is
    deterministic, so every pass walks the same cycles)."""
    walker.reset(imp)
    t0 = time.perf_counter()
    res = walker.run_cycles(imp, n_cycles)
    return time.perf_counter() - t0, res


def _timed_replay(walker: ProsthesisWalker, forces: list[list[float]]) -> float:
    """Seconds for the recorded steps' Bullet calls alone, from the recording's start state; the
    replay must end where the recording did (else it did not replay the same cycles)."""
    cid, body, joints, ground, foot = _bullet(walker)
    pb.restoreState(stateId=walker._bare_start, physicsClientId=cid)
    get_states, get_contacts = pb.getJointStates, pb.getContactPoints
    set_array, step, torque = pb.setJointMotorControlArray, pb.stepSimulation, pb.TORQUE_CONTROL
    t0 = time.perf_counter()
    for f in forces:  # the plant's calls, in the plant's form
        get_states(body, joints, cid)
        get_contacts(body, ground, foot, -1, cid)
        set_array(body, joints, torque, forces=f, physicsClientId=cid)
        step(cid)
    elapsed = time.perf_counter() - t0
    if _base_state(walker) != walker._bare_end:
        raise RuntimeError("benchmark_speed: the replayed Bullet calls did not reproduce the recorded "
                           "cycles (the plant is not deterministic here)")
    return elapsed

if __name__ == "__main__":
    print(json.dumps(benchmark_speed(), indent=2))
    print(json.dumps(initial_tolerance_fraction(), indent=1))
    print(json.dumps(sensitivity_report(), indent=1))
