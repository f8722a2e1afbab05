"""Figures drawn from results.json records (never from in-memory state)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rlks_ros.core.stats import bootstrap_ci  # noqa: E402

from .common import GUARD_SUFFIX, method_label, method_rank  # noqa: E402

__all__ = ["gridworld_figure", "cartpole_samples_figure", "trajectory_figure", "prosthesis_error_figure",
           "draw_all"]

COLORS = {"naive": "#444444", "pretrained": "#1f77b4", "rlks(a0=0.5)": "#ff7f0e",
          "rlks(a0=0.8)": "#d62728", "pbrs": "#2ca02c", "qinit": "#9467bd"}


def _label(r: dict[str, Any]) -> str:
    return method_label(r["method"], r.get("alpha0"))


def _order(labels: Sequence[str]) -> list[str]:
    def key(lab: str) -> tuple[float, str]:
        base = lab.split("(")[0] + (GUARD_SUFFIX if lab.endswith(GUARD_SUFFIX) else "")
        return (method_rank(base), lab)

    return sorted(set(labels), key=key)


def _smooth(y: np.ndarray, w: int) -> np.ndarray:
    if w <= 1 or y.shape[-1] < w:
        return y
    k = np.ones(w) / w
    return np.apply_along_axis(lambda v: np.convolve(v, k, mode="valid"), -1, y)


def gridworld_figure(records: Sequence[dict[str, Any]], path: str | Path, window: int = 10) -> Path:
    """Fig. 2: average episode return of `window` consecutive episodes, mean over runs with a
    95 % band (normal approximation), one panel per task change, on the paper's pair (the most
    similar source by D)."""
    recs = [r for r in records if r["experiment"] == "gridworld" and r.get("knowledge", "source") == "source"
            and r.get("paper_pair") is not False]
    changes = [c for c in ("wind", "size", "classic") if any(r["target"] == c for r in recs)]
    titles = {"wind": "(a) changed wind", "size": "(b) changed size and goal",
              "classic": "Sutton & Barto's 7 x 10 grid, changed wind"}
    fig, axes = plt.subplots(1, len(changes), figsize=(6 * len(changes), 4), squeeze=False)
    for ax, change in zip(axes[0], changes, strict=True):
        groups: dict[str, list] = defaultdict(list)
        for r in recs:
            if r["target"] == change:
                groups[_label(r)].append(r["trace"]["returns"])
        for lab in _order(groups):
            y = _smooth(np.asarray(groups[lab], dtype=float), window)
            m = y.mean(0)
            half = 1.96 * y.std(0, ddof=1) / np.sqrt(len(y)) if len(y) > 1 else np.zeros_like(m)
            x = np.arange(window, window + m.size)
            ax.plot(x, m, color=COLORS.get(lab), label=f"{lab} (n={len(y)})")
            ax.fill_between(x, m - half, m + half, color=COLORS.get(lab), alpha=0.2)
        ax.set_title(titles[change])
        ax.set_xlabel("episode")
        ax.set_ylabel(f"mean return of {window} episodes")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def cartpole_samples_figure(records: Sequence[dict[str, Any]], path: str | Path,
                            experiment: str = "cartpole", value: str = "samples",
                            xlabel: str = "half pole length l (m)", ylabel: str | None = None) -> Path:
    """Fig. 4 / Fig. 6: mean samples to success per target and method over the successful runs
    (95 % bootstrap interval), and below it the success rate of each method."""
    recs = [r for r in records if r["experiment"] == experiment]
    targets = sorted({r["target"] for r in recs})
    labels = _order([_label(r) for r in recs])
    width = 0.8 / max(len(labels), 1)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    for k, lab in enumerate(labels):
        for i, t in enumerate(targets):
            group = [r for r in recs if r["target"] == t and _label(r) == lab]
            if not group:
                continue
            ok = [float(r[value]) for r in group if r["success"]]
            est = bootstrap_ci(ok)
            x = i + (k - (len(labels) - 1) / 2) * width
            first = i == 0
            if np.isfinite(est.value):  # error bars only where the interval has >= 5 runs
                yerr = [[est.value - est.low], [est.high - est.value]] if est.has_interval else None
                ax.bar(x, est.value, width, color=COLORS.get(lab), label=lab if first else None,
                       yerr=yerr, capsize=2, error_kw={"lw": 0.8})
            ax2.bar(x, len(ok) / len(group), width, color=COLORS.get(lab))
    ax.set_ylabel(ylabel or f"{value.replace('_', ' ')} to success\n(mean of successful runs, 95% CI)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    ax2.set_ylim(0, 1.05)
    ax2.set_ylabel("success rate")
    ax2.grid(axis="y", alpha=0.3)
    ax2.set_xticks(range(len(targets)), [f"{t:g}" for t in targets])
    ax2.set_xlabel(xlabel)
    fig.tight_layout()
    return _save(fig, path)


def trajectory_figure(records: Sequence[dict[str, Any]], path: str | Path,
                      experiment: str = "cartpole_trajectories") -> Path:
    """Fig. 5: pole angle, cart position and control during training; one column per method."""
    recs = [r for r in records if r["experiment"] == experiment and r.get("trace")]
    labels = _order([_label(r) for r in recs])
    by_label = {_label(r): r for r in recs}
    names = ("pole angle (deg)", "cart position (m)", "control u")
    cols = max(len(labels), 1)
    fig, axes = plt.subplots(3, cols, figsize=(2.8 * cols + 1, 6.5), sharex=True, sharey="row",
                             squeeze=False)
    for c, lab in enumerate(labels):
        r = by_label[lab]
        tr = np.asarray(r["trace"]["theta_x_u"], dtype=float)
        t = np.arange(len(tr)) * 0.02
        tr[:, 0] = np.degrees(tr[:, 0])
        for j in range(3):
            ax = axes[j, c]
            ax.plot(t, tr[:, j], lw=0.6, color=COLORS.get(lab))
            for s in r["trace"]["trial_starts"][1:]:
                ax.axvline(s * 0.02, color="#bbbbbb", lw=0.4, zorder=0)
            ax.grid(alpha=0.3)
        status = "balanced" if r["success"] else "not yet"
        axes[0, c].set_title(f"{lab}\n{r['episodes']} trials, {status}", fontsize=9)
        axes[-1, c].set_xlabel("training time (s)")
    for j, name in enumerate(names):
        axes[j, 0].set_ylabel(name)
    if recs:
        fig.suptitle(f"Cart-pole l = {recs[0]['target']:g} m during training, every trial from 5 deg "
                     "(grey lines: trial starts)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def prosthesis_error_figure(records: Sequence[dict[str, Any]], path: str | Path,
                            experiment: str = "prosthesis_trajectories") -> Path:
    """Fig. 7: per-phase peak-angle and duration errors over the gait cycles of tuning, one
    line per method, with the tolerance band."""
    recs = [r for r in records if r["experiment"] == experiment and r.get("errors")]
    phases = ("STF", "STE", "SWF", "SWE")
    fig, axes = plt.subplots(2, 4, figsize=(14, 5.5), sharex=True)
    for r in sorted(recs, key=lambda q: _order([_label(v) for v in recs]).index(_label(q))):
        e = np.asarray(r["errors"], dtype=float)  # (cycles + 1, 4, 2)
        k = np.arange(len(e))
        for p in range(4):
            axes[0, p].plot(k, np.degrees(e[:, p, 0]), lw=0.9, color=COLORS.get(_label(r)),
                            label=_label(r) + (" (ok)" if r["success"] else "") if p == 0 else None)
            axes[1, p].plot(k, 1e3 * e[:, p, 1], lw=0.9, color=COLORS.get(_label(r)))
    for p, name in enumerate(phases):
        axes[0, p].axhspan(-1, 1, color="#cccccc", alpha=0.4, zorder=0)
        axes[1, p].axhspan(-20, 20, color="#cccccc", alpha=0.4, zorder=0)
        axes[0, p].set_title(name)
        axes[1, p].set_xlabel("gait cycle")
        for ax in axes[:, p]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("peak-angle error (deg)")
    axes[1, 0].set_ylabel("duration error (ms)")
    if recs:
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(f"Tuning at body weight {recs[0]['target']:g}, starting 10 % above the prescribed "
                     "impedance (grey: tolerance)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def draw_all(records: Sequence[dict[str, Any]], out_dir: str | Path) -> list[Path]:
    """Every figure the records support, into `out_dir`."""
    out = Path(out_dir)
    made = []
    kinds = {r["experiment"] for r in records}
    if "gridworld" in kinds:
        made.append(gridworld_figure(records, out / "fig2_gridworld.png"))
    if "cartpole" in kinds:
        made.append(cartpole_samples_figure(records, out / "fig4_cartpole_samples.png"))
        made.append(cartpole_samples_figure(records, out / "fig4_cartpole_samples_before.png",
                                            value="samples_before"))
    if "cartpole_trajectories" in kinds:
        made.append(trajectory_figure(records, out / "fig5_cartpole_trajectories.png"))
    if "prosthesis" in kinds:
        made.append(cartpole_samples_figure(records, out / "fig6_prosthesis_cycles.png", "prosthesis",
                                            xlabel="normalised body weight (source 0.10)",
                                            ylabel="gait cycles to success\n"
                                                   "(mean of successful runs, 95% CI)"))
    if "prosthesis_trajectories" in kinds:
        made.append(prosthesis_error_figure(records, out / "fig7_prosthesis_errors.png"))
    return made
