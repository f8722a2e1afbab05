"""Transfer measures of finished runs, from their records: the paper's similarity D and benefit C,
and Taylor & Stone's jump-start and total reward, each against the naive run of the same seed.

- C (eq. 69, Definition 3): J^N - Q^N with J^N the discounted cost of steps 1..N-1 of the naive
  run and Q^N that of the shaped cost R' of the transfer run (runs share initial weights and
  initial states, so both start from the same place).
- D (Definition 2): J_i - Q_i of the naive and the transfer critic on fixed probe pairs after
  trial i = 1..K (actor-critic) -- the max over probes and trials is compared with tau.
- jump-start: mean of the first k trial lengths (cart-pole) or episode returns (gridworld) minus
  the naive run's; total reward: the area under the learning curve relative to naive (cart-pole:
  over the first 50 trials), the median over pairs (one lucky naive run makes a mean meaningless).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np
from rich.table import Table

from rlks_ros.core.stats import bootstrap_ci
from rlks_ros.core.transfer import benefit, jump_start, similarity, transfer_ratio

from .common import method_label, method_rank, out_console

__all__ = ["transfer_rows", "print_transfer"]


CARTPOLE_TRIALS = 50
"""Cart-pole learning curves are compared over their first 50 trials; a run that succeeded
earlier is padded with its successful trial's length (it keeps balancing)."""


def _curve(r: dict[str, Any]) -> list[float]:
    if r.get("experiment") == "gridworld":  # episode returns, in the run's trace
        return r["trace"]["returns"]
    if "in_tolerance_phases" in r:  # prosthesis: phases in tolerance per cycle (4 after success)
        c = list(r["in_tolerance_phases"])
        return c + [4] * (200 - len(c)) if r["success"] else c
    lengths = list(r["trial_lengths"][:CARTPOLE_TRIALS])
    if r["success"] and len(lengths) < CARTPOLE_TRIALS:
        lengths += [r["trial_lengths"][-1]] * (CARTPOLE_TRIALS - len(lengths))
    return lengths


def transfer_rows(records: Sequence[dict[str, Any]], experiment: str, tau: float,
                  k: int = 10) -> list[dict[str, Any]]:
    """One row per (target, method, alpha0) other than naive, paired with naive by run."""
    recs = [r for r in records if r["experiment"] == experiment and r.get("knowledge", "source") == "source"]
    naive = {(r["target"], r["run"]): r for r in recs if r["method"] == "naive"}
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in recs:
        if r["method"] != "naive":
            groups[(r["target"], r["method"], r.get("alpha0"))].append(r)
    rows = []
    for (target, method, alpha0), group in sorted(groups.items(), key=lambda kv: (
            str(kv[0][0]), method_rank(kv[0][1]), kv[0][2] or 0)):
        C, D, js, tr = [], [], [], []
        for r in group:
            base = naive.get((target, r["run"]))
            if base is None:
                continue
            js.append(jump_start(_curve(r), _curve(base), k))
            tr.append(transfer_ratio(_curve(r), _curve(base)))
            if "n_step_cost" in r:
                C.append(float(benefit(base["n_step_cost"], r["n_step_shaped_cost"])))
            if r.get("probe_q") and base.get("probe_q"):
                n = min(len(r["probe_q"]), len(base["probe_q"]))
                if n:
                    D.append(float(similarity(np.asarray(base["probe_q"][:n]),
                                              np.asarray(r["probe_q"][:n])).max()))
        row = {"target": target, "method": method, "alpha0": alpha0, "pairs": len(js),
               "jump_start": bootstrap_ci(js, unit="pairs"),
               "transfer_ratio": bootstrap_ci(tr, statistic="median", unit="pairs")}
        if C:
            row["C"] = bootstrap_ci(C, unit="pairs")
            row["C_positive"] = int(np.sum(np.asarray(C) > 0))
        if D:
            row["D_max"] = float(np.max(D))
            row["similar_runs"] = int(np.sum(np.asarray(D) < tau))
        rows.append(row)
    return rows


def print_transfer(rows: Sequence[dict[str, Any]], title: str, curve_name: str) -> Table:
    table = Table(title=title)
    cols = ["target", "method", f"jump-start ({curve_name}) (pairs)", "area vs naive (median)"]
    has_c = any("C" in r for r in rows)
    has_d = any("D_max" in r for r in rows)
    if has_c:
        cols += ["benefit C (eq. 69)", "C > 0"]
    if has_d:
        cols += ["max D (Def. 2)", "D < tau"]
    for c in cols:
        table.add_column(c, justify="left" if c == "method" else "right")
    for r in rows:
        js, trr = r["jump_start"], r["transfer_ratio"]
        cells = [f"{r['target']:g}" if isinstance(r["target"], float) else str(r["target"]),
                 method_label(r["method"], r["alpha0"]),
                 js.fmt(2, sign=True), "-" if not np.isfinite(trr.value) else f"{trr.value:+.0%}"]
        if has_c:
            c = r.get("C")
            cells += [c.fmt(3, sign=True, count=False) if c else "-",
                      f"{r.get('C_positive', 0)}/{r['pairs']}" if c else "-"]
        if has_d:
            cells += [f"{r['D_max']:.3f}" if "D_max" in r else "-",
                      f"{r.get('similar_runs', 0)}/{r['pairs']}" if "D_max" in r else "-"]
        table.add_row(*cells)
    out_console.print(table)
    return table
