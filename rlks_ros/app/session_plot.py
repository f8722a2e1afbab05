"""A picture of a tuning session, drawn from its bag: `rlks bag plot BAG`, and the PNG a session
writes beside its bag.

Per phase (columns STF, STE, SWF, SWE): the peak-angle error (deg) and the duration error (ms)
against the gait cycle with the tolerance band shaded, and the commanded stiffness K, damping B
and equilibrium angle theta_e against the cycle. Failed cycles are marked with a red x, the first
cycle of success with a green line, resets with a grey dashed line (from TunerStatus.events).
With the person loop (TunerStatus.estimate_cycles > 0) the raw strides are drawn light and the
tuner's estimate of the mean gait at each impedance over them, with its band of +- 1.96 standard
errors.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rlks_msgs.msg import TunerStatus  # noqa: E402

from rlks_ros.bag import read_messages  # noqa: E402
from rlks_ros.contract import APPLIED, COMMAND, FEATURES, PHASE_NAMES, STATUS, FeatureSpec  # noqa: E402
from rlks_ros.rosutil import estimate_of  # noqa: E402

__all__ = ["SessionTrace", "read_trace", "plot_session"]


class SessionTrace:
    """The per-cycle series of a bag: features (errors), commands, status flags."""

    def __init__(self) -> None:
        self.cycles: list[int] = []
        self.errors: list[np.ndarray] = []  # (4, 2) [peak rad, duration s]
        self.fell: list[bool] = []
        self.command_cycles: list[int] = []
        self.commands: list[np.ndarray] = []  # (4, 3)
        self.initial: np.ndarray | None = None
        self.success_cycle: int | None = None
        self.reset_cycles: list[int] = []
        self.estimate_cycles: list[int] = []
        self.mean: list[np.ndarray] = []  # (4, 2) the estimated mean errors [peak deg, duration ms]
        self.se: list[np.ndarray] = []  # (4, 2) their standard errors


def _is(topic: str, name: str) -> bool:
    return topic == name or topic.endswith("/" + name)


def read_trace(path: str | Path) -> SessionTrace:
    """The series of one subject's topics (the first namespace found) in a session bag."""
    t = SessionTrace()
    seen: set[int] = set()
    for m in read_messages(path):
        msg = m.message
        if msg is None:
            continue
        if _is(m.topic, FEATURES) and msg.cycle not in seen:
            seen.add(msg.cycle)
            t.cycles.append(int(msg.cycle))
            t.errors.append(np.stack([msg.peak_angle_error, msg.duration_error], axis=1))
            t.fell.append(bool(msg.fell))
        elif _is(m.topic, COMMAND):
            t.command_cycles.append(int(msg.cycle))
            t.commands.append(np.stack([msg.stiffness, msg.damping, msg.equilibrium_angle], axis=1))
        elif _is(m.topic, APPLIED) and t.initial is None:
            t.initial = np.stack([msg.stiffness, msg.damping, msg.equilibrium_angle], axis=1)
        elif _is(m.topic, STATUS):
            if msg.success and t.success_cycle is None:
                t.success_cycle = int(msg.cycle)
            if msg.events & TunerStatus.EVENT_RESET:
                t.reset_cycles.append(int(msg.cycle))
            est = estimate_of(msg)
            if est is not None and not msg.awaiting_approval:
                t.estimate_cycles.append(int(msg.cycle))
                t.mean.append(est[0])
                t.se.append(est[1])
    return t


def plot_session(path: str | Path, out: str | Path | None = None, spec: FeatureSpec | None = None) -> Path:
    """Draw the session in bag ``path`` to ``out`` (default: the bag's path with .png); returns it."""
    path = Path(path)
    out = Path(out) if out is not None else path.with_suffix(".png")
    spec = spec or FeatureSpec()
    t = read_trace(path)
    if not t.cycles:
        raise ValueError(f"bag {str(path)!r} holds no gait_features message: nothing to draw")
    k = np.asarray(t.cycles)
    err = np.asarray(t.errors)
    fell = np.asarray(t.fell, dtype=bool)
    tol = spec.tolerances
    rows = [("peak error (deg)", np.rad2deg(err[:, :, 0]), np.rad2deg(tol[:, 0])),
            ("duration error (ms)", 1e3 * err[:, :, 1], 1e3 * tol[:, 1])]
    kc = np.asarray(t.command_cycles) + 1  # a command answering cycle k is applied from k + 1
    cmd = np.asarray(t.commands) if t.commands else np.zeros((0, 4, 3))
    if t.initial is not None:
        kc, cmd = np.concatenate([[k[0]], kc]), np.concatenate([t.initial[None], cmd])
    params = [("K (N m/rad)", cmd[:, :, 0]), ("B (N m s/rad)", cmd[:, :, 1]),
              ("theta_e (deg)", np.rad2deg(cmd[:, :, 2]))]
    ke = np.asarray(t.estimate_cycles)
    est = len(ke) > 0
    mean, se = np.asarray(t.mean), np.asarray(t.se)
    fig, axes = plt.subplots(5, 4, figsize=(14, 11), sharex=True)
    for p, phase in enumerate(PHASE_NAMES):
        for r, (label, values, band) in enumerate(rows):
            ax = axes[r, p]
            ax.axhspan(-band[p], band[p], color="#2ca02c", alpha=0.15, lw=0)
            ax.plot(k, values[:, p], ".-", color="#1f77b4", lw=0.6 if est else 1, ms=3,
                    alpha=0.35 if est else 1)
            if est:
                m, s = mean[:, p, r], 1.96 * se[:, p, r]
                ax.fill_between(ke, m - s, m + s, step="mid", color="#9467bd", alpha=0.3, lw=0)
                ax.step(ke, m, where="mid", color="#9467bd", lw=1.2)
            if fell.any():
                ax.plot(k[fell], values[fell, p], "x", color="#d62728", ms=6)
            ax.axhline(0.0, color="#888888", lw=0.5)
            if p == 0:
                ax.set_ylabel(label)
        for r, (label, values) in enumerate(params, start=2):
            ax = axes[r, p]
            if len(kc):
                ax.step(kc, values[:, p], where="post", color="#ff7f0e", lw=1.2)
            ax.ticklabel_format(axis="y", useOffset=False)
            if p == 0:
                ax.set_ylabel(label)
        axes[0, p].set_title(phase)
        axes[-1, p].set_xlabel("gait cycle")
        for ax in axes[:, p]:
            if t.success_cycle is not None:
                ax.axvline(t.success_cycle, color="#2ca02c", lw=1)
            for c in t.reset_cycles:
                ax.axvline(c, color="#777777", lw=1, ls="--")
    what = f"success at cycle {t.success_cycle}" if t.success_cycle is not None else "no success"
    fig.suptitle(f"{path.name}: {len(k)} gait cycles, {int(fell.sum())} failed, {what}\n"
                 "(green band: tolerance; red x: failed cycle; green line: success; dashed: reset"
                 + ("; purple: the estimated mean gait +- 1.96 SE; light blue: the strides"
                    if est else "") + ")")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
