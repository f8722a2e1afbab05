"""How much the subject's strides vary (`walker.StrideVariability`), measured.

``python -m sim_nodes.prosthesis.variability [--cycles 200] [--seed 0]`` walks the source subject
(body weight 0.10) at the prescribed impedance for ``cycles`` strides at each level (0, 1 = typical,
2) and writes, per feature, the stride-to-stride SD, a robust SD (1.4826 x the median absolute
deviation: the phase machine's occasional late STF -> STE switch gives the durations heavy tails)
and the share of strides with a duration 50 ms or more off its median, to
``sim_nodes/prosthesis/data/variability.json``; it prints the table of the package README.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from rlks_ros.contract import PHASE_NAMES, prescribed_impedance
from sim_nodes.prosthesis.body import DATA_DIR
from sim_nodes.prosthesis.walker import ProsthesisWalker, StrideVariability, WalkerConfig

__all__ = ["measure_variability", "markdown_table", "VARIABILITY_PATH"]

VARIABILITY_PATH = DATA_DIR / "variability.json"
"""Where the measurement is kept (the README's table is made from it)."""


def measure_variability(levels: tuple[float, ...] = (0.0, 1.0, 2.0), cycles: int = 200,
                        seed: int = 0, body_weight: float = 0.10) -> dict[str, Any]:
    """Per level: the SD, the robust SD and the mean of every feature over ``cycles`` strides."""
    imp = prescribed_impedance()
    out: dict[str, Any] = {"body_weight": body_weight, "cycles": cycles, "seed": seed, "levels": {}}
    for level in levels:
        w = ProsthesisWalker(body_weight, WalkerConfig(variability=StrideVariability(level=level, seed=seed)))
        try:
            w.reset(imp)
            res = w.run_cycles(imp, cycles)
        finally:
            w.close()
        f = np.array([r.features for r in res if not r.failed])
        med = np.median(f, axis=0)
        out["levels"][f"{level:g}"] = {
            "failed": sum(r.failed for r in res),
            "sd": f.std(axis=0, ddof=1).tolist(),
            "robust_sd": (1.4826 * np.median(np.abs(f - med), axis=0)).tolist(),
            "mean": f.mean(axis=0).tolist(),
            "duration_outliers": float(np.mean(np.any(np.abs(f[:, :, 1] - med[:, 1]) >= 0.05, axis=1))),
        }
    return out


def markdown_table(m: dict[str, Any]) -> str:
    """The README's table: SD (robust SD) per feature and level."""
    head = " | ".join(f"{p} peak, deg" for p in PHASE_NAMES) + " | " + " | ".join(
        f"{p} duration, ms" for p in PHASE_NAMES)
    lines = [f"| level | {head} | strides with a duration >= 50 ms off |",
             "|---|" + "---|" * (2 * len(PHASE_NAMES) + 1)]
    for level, d in m["levels"].items():
        sd, rsd = np.asarray(d["sd"]), np.asarray(d["robust_sd"])
        peaks = [f"{np.rad2deg(sd[i, 0]):.2f} ({np.rad2deg(rsd[i, 0]):.2f})"
                 for i in range(len(PHASE_NAMES))]
        durs = [f"{1e3 * sd[i, 1]:.1f} ({1e3 * rsd[i, 1]:.1f})" for i in range(len(PHASE_NAMES))]
        share = f"{100 * d['duration_outliers']:.1f} %"
        lines.append(f"| {level} | " + " | ".join(peaks + durs) + f" | {share} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=VARIABILITY_PATH)
    args = ap.parse_args(argv)
    m = measure_variability(cycles=args.cycles, seed=args.seed)
    args.out.write_text(json.dumps(m, indent=1) + "\n")
    print(markdown_table(m))


if __name__ == "__main__":
    main()
