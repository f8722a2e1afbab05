"""`rlks report`: markdown tables from results.json files (the README's tables come from here)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rlks_ros.core.stats import bootstrap_ci, paired_ratio_ci

from .common import load_results, method_label, method_rank, summary_rows
from .learner_ablation import markdown_table
from .transfer_report import transfer_rows

__all__ = ["markdown_summary", "markdown_transfer", "report"]


def _num(x: float, digits: int = 0) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:,.{digits}f}"


def _pct(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:+.0%}"


def _target(t: Any) -> str:
    return f"{t:g}" if isinstance(t, float) else str(t)


def markdown_summary(records: Sequence[dict[str, Any]], experiment: str, value: str = "samples",
                     label: str = "samples") -> str:
    """Per target and method: successes, mean `value` over successful runs with its interval and
    number of runs, median, and the paired ratio to naive with its number of pairs."""
    rows = summary_rows(records, experiment, value=value)
    out = [f"| target | method | success | mean {label} [95% CI] (runs) | median | "
           "ratio to naive [95% CI] (pairs) |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        ratio = r.get("ratio_to_naive")
        out.append(f"| {_target(r['target'])} | {method_label(r['method'], r['alpha0'])} | "
                   f"{r['successes']}/{r['runs']} | {r[value].fmt(0)} | {_num(r[f'{value}_median'])} | "
                   f"{'-' if ratio is None else ratio.fmt(2)} |")
    return "\n".join(out)


def pooled_rows(records: Sequence[dict[str, Any]], experiment: str, value: str = "samples",
                budget: float | None = None) -> list[dict[str, Any]]:
    """All targets together, per method: successes, the mean `value` with failed runs counted at
    `budget` (when given), the paired geometric-mean ratio to naive over every pair where both
    succeeded, and how many runs did better than their naive run."""
    recs = [r for r in records if r["experiment"] == experiment]
    naive = {(r["target"], r["run"]): r for r in recs if r["method"] == "naive"}
    groups: dict[tuple, list] = {}
    for r in recs:
        groups.setdefault((r["method"], r.get("alpha0")), []).append(r)
    rows = []
    order = sorted(groups.items(), key=lambda kv: (method_rank(kv[0][0]),
                                                   kv[0][1] or 0))
    for (method, alpha0), group in order:
        row: dict[str, Any] = {"method": method, "alpha0": alpha0, "runs": len(group),
                               "successes": sum(bool(r["success"]) for r in group)}
        if budget is not None:
            row["mean_budgeted"] = bootstrap_ci([r[value] if r["success"] else budget for r in group])
        ok = [float(r[value]) for r in group if r["success"]]
        row["median"] = float(np.median(ok)) if ok else float("nan")
        if method != "naive":
            a, b, better = [], [], 0
            for r in group:
                base = naive.get((r["target"], r["run"]))
                if base is None:
                    continue
                a.append(r[value] if r["success"] else np.nan)
                b.append(base[value] if base["success"] else np.nan)
                better += int(r["success"] and (not base["success"] or r[value] < base[value]))
            row["ratio"] = paired_ratio_ci(a, b)
            row["better"] = (better, len(a))
        rows.append(row)
    return rows


def markdown_pooled(records: Sequence[dict[str, Any]], experiment: str, value: str = "samples",
                    budget: float | None = None, label: str | None = None) -> str:
    """`pooled_rows` as a markdown table."""
    head = "| method | success | median of successes | "
    head += f"mean {label or value} (failures = {budget:g}) [95% CI] (runs) | " if budget is not None else ""
    head += "paired ratio to naive [95% CI] (pairs) | better than its naive run |"
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in pooled_rows(records, experiment, value, budget):
        line = (f"| {method_label(r['method'], r['alpha0'])} | {r['successes']}/{r['runs']} | "
                f"{_num(r['median'])} | ")
        if budget is not None:
            line += f"{r['mean_budgeted'].fmt(0)} | "
        if r["method"] == "naive":
            line += "- | - |"
        else:
            line += f"{r['ratio'].fmt(2)} | {r['better'][0]}/{r['better'][1]} |"
        out.append(line)
    return "\n".join(out)


def markdown_transfer(records: Sequence[dict[str, Any]], experiment: str, tau: float, curve: str) -> str:
    rows = transfer_rows(records, experiment, tau)
    has_c = any("C" in r for r in rows)
    has_d = any("D_max" in r for r in rows)
    head = f"| target | method | jump-start ({curve}) [95% CI] (pairs) | area vs naive (median) |"
    sep = "|---|---|---|---|"
    if has_c:
        head += " benefit C (eq. 69) | C > 0 |"
        sep += "---|---|"
    if has_d:
        head += " max D (Def. 2) | D < tau |"
        sep += "---|---|"
    out = [head, sep]
    for r in rows:
        js, tr = r["jump_start"], r["transfer_ratio"]
        line = (f"| {_target(r['target'])} | {method_label(r['method'], r['alpha0'])} | "
                f"{js.fmt(2, sign=True)} | {_pct(tr.value)} |")
        if has_c:
            line += (f" {r['C'].fmt(3, sign=True, count=False)} | {r['C_positive']}/{r['pairs']} |"
                     if "C" in r else " - | - |")
        if has_d:
            line += (f" {r['D_max']:.2f} | {r['similar_runs']}/{r['pairs']} |" if "D_max" in r
                     else " - | - |")
        out.append(line)
    return "\n".join(out)


TAUS = {"gridworld": 10.0, "cartpole": 25.0, "prosthesis": 6.0}
BUDGETS = {"prosthesis": 200.0, "gridworld": 200.0}
"""Where a failed run is counted at the budget in the pooled mean (gait cycles, episodes)."""
CURVES = {"gridworld": "return", "cartpole": "trial length", "prosthesis": "phases in tolerance"}
VALUES = {"gridworld": [("episodes", "episodes")],
          "cartpole": [("samples", "samples"), ("samples_before", "samples before the last trial")],
          "prosthesis": [("samples", "gait cycles")]}


def report(path: str | Path) -> str:
    """Markdown tables for every experiment in a results.json (or a folder of them)."""
    p = Path(path)
    files = sorted(p.rglob("results.json")) if p.is_dir() else [p]
    parts = []
    for f in files:
        records = load_results(f)
        if any(r.get("experiment") == "prosthesis_learner_ablation" for r in records):
            parts.append(f"#### prosthesis learner, one fix at a time ({f})\n\n" + markdown_table(records))
            continue
        if any(r.get("experiment") == "prosthesis_mode_validation" for r in records):
            parts.append(f"#### prosthesis knowledge modes on the validation data ({f})\n\n"
                         + markdown_table(records))
            continue
        for exp in sorted({r["experiment"] for r in records} & set(TAUS)):
            recs = [r for r in records if r.get("knowledge", "source") == "source"]
            for value, label in VALUES[exp]:
                parts.append(f"#### {exp}: {label} ({f})\n\n" + markdown_summary(recs, exp, value, label))
            parts.append(f"#### {exp}: all targets pooled ({f})\n\n"
                         + markdown_pooled(recs, exp, VALUES[exp][0][0], BUDGETS.get(exp), VALUES[exp][0][1]))
            parts.append(f"#### {exp}: transfer measures vs naive ({f})\n\n"
                         + markdown_transfer(recs, exp, TAUS[exp], CURVES[exp]))
            for kind, title in (("oracle", "knowledge = the target's own Q*"),
                                ("wrong", "wrong knowledge (the source's goal moved)")):
                sub = [r for r in records if r.get("knowledge") == kind or
                       (r["method"] == "naive" and r["experiment"] == exp and
                        r.get("knowledge", "source") == "source")]
                if any(r.get("knowledge") == kind for r in sub):
                    parts.append(f"#### {exp}, {title} ({f})\n\n"
                                 + markdown_summary([dict(r, knowledge="source") for r in sub], exp,
                                                    VALUES[exp][0][0], VALUES[exp][0][1]))
    return "\n\n".join(parts)
