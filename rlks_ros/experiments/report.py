"""`rlks report`: markdown tables from results.json files (the README's tables come from here)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rlks_ros.core.stats import (
    bootstrap_ci,
    geometric_mean_ci,
    paired_ratio_ci,
    rank_correlation_ci,
)
from rlks_ros.modes import Use, resolve

from .common import load_results, method_label, method_rank, summary_rows
from .gridworld import SOURCE_FREE_METHODS, TASK_CHANGES, split_method
from .learner_ablation import markdown_table
from .transfer_report import transfer_rows

__all__ = ["markdown_summary", "markdown_transfer", "report", "report_sections", "gridworld_source_rows",
           "markdown_gridworld", "markdown_glance", "with_totals"]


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


def markdown_person(records: Sequence[dict[str, Any]], pooled_only: bool = False) -> str:
    """A person's outcome, per target and method and pooled over the targets (records with the
    truth, `--truth`): declared successes; final impedances truly in tolerance, judged twice: by
    the person's long-run mean gait there (``person_*`` fields, where the records have them) and by
    the noise-free gait; the share of declared successes that are true (the person's mean where
    known); runs that ended further from the target than they started (either truth); the median
    gait cycles of declared successes. ``pooled_only``: only the rows of all targets together."""
    groups: dict[tuple[Any, str], list[dict[str, Any]]] = {}
    for r in records:
        if "truly_in_tolerance" in r and r["experiment"] == "prosthesis":  # not the figures' runs
            key = (r["target"], method_label(r["method"], r.get("alpha0")))
            if not pooled_only:
                groups.setdefault(key, []).append(r)
            groups.setdefault(("all", key[1]), []).append(r)
    person = any("person_in_tolerance" in r for r in records)
    head = ("| target | method | declared success | the person's mean in tolerance at the end "
            "| the noise-free gait in tolerance at the end | declared and true "
            "| ended worse than it started (person / noise-free) | median cycles (declared) |")
    out = [head, "|---|---|---|---|---|---|---|---|"] if person else [
        "| target | method | declared success | truly in tolerance at the end | declared and true "
        "| ended worse than it started | median cycles (declared) |", "|---|---|---|---|---|---|---|"]
    order = sorted(groups, key=lambda k: (k[0] == "all", 0.0 if k[0] == "all" else float(k[0]),
                                          method_rank(groups[k][0]["method"])))
    for key in order:
        rs = groups[key]
        n, declared = len(rs), [r for r in rs if r["success"]]
        true = sum(r["truly_in_tolerance"] for r in rs)
        worse = sum(r["worse_than_start"] for r in rs)
        med = _num(float(np.median([r["samples"] for r in declared]))) if declared else "-"
        if person:
            p_true = sum(bool(r.get("person_in_tolerance")) for r in rs)
            both = sum(bool(r.get("person_in_tolerance")) for r in declared)
            p_worse = sum(bool(r.get("person_worse_than_start")) for r in rs)
            out.append(f"| {_target(key[0])} | {key[1]} | {len(declared)}/{n} | {p_true}/{n} | {true}/{n} | "
                       f"{both}/{len(declared)} | {p_worse}/{n} / {worse}/{n} | {med} |")
        else:
            both = sum(r["truly_in_tolerance"] for r in declared)
            out.append(f"| {_target(key[0])} | {key[1]} | {len(declared)}/{n} | {true}/{n} | "
                       f"{both}/{len(declared)} | {worse}/{n} | {med} |")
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


# ------------------------------------------------------------------ gridworld: many source tasks
GRIDWORLD_TESTS = {"near": "near-optimal path", "return": "the paper's return test"}
"""The gridworld's two success tests: `near` (greedy path within 1.1 x the optimal in 5
evaluations in a row) and `return` (10 episodes averaging 90 % of the optimal return)."""


def as_test(r: dict[str, Any], test: str) -> dict[str, Any]:
    """A gridworld record seen through one success test (`success`, `episodes`, `samples`)."""
    if test == "return":
        return r
    if test != "near":
        raise ValueError(f"test = {test!r} is not allowed: choose one of {list(GRIDWORLD_TESTS)}")
    return dict(r, success=r["success_near"], episodes=r["episodes_near"], samples=r["samples_near"])


def _gw_rank(method: str) -> float:
    base, guarded, checked = split_method(method)
    return method_rank(base) + 0.25 * guarded + 0.5 * checked


def _change_rank(target: Any) -> int:
    return TASK_CHANGES.index(target) if target in TASK_CHANGES else len(TASK_CHANGES)


def paper_pair_records(records: Sequence[dict[str, Any]], knowledge: str = "source") -> list[dict[str, Any]]:
    """The runs of the paper's pair (the most similar by D) and the methods without knowledge."""
    return [r for r in records if r["experiment"] == "gridworld" and r.get("knowledge", "source") == knowledge
            and r.get("paper_pair") is not False]


def markdown_gridworld_pair(records: Sequence[dict[str, Any]]) -> str:
    """Per task change and method, on the paper's pair, both success tests: successes, the median
    episodes of the successful runs and the paired ratio to naive (runs where both succeeded)."""
    rows = {t: summary_rows([as_test(r, t) for r in records], "gridworld", "episodes")
            for t in GRIDWORLD_TESTS}
    near = {(r["target"], r["method"], r["alpha0"]): r for r in rows["near"]}
    out = ["| target | method | near-optimal: success | median episodes | ratio to naive [95% CI] (pairs) "
           "| paper's test: success | median episodes | ratio to naive [95% CI] (pairs) |",
           "|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows["return"], key=lambda r: (_change_rank(r["target"]), _gw_rank(r["method"]),
                                                   r["alpha0"] or 0)):
        line = f"| {r['target']} | {method_label(r['method'], r['alpha0'])} |"
        for x in (near[(r["target"], r["method"], r["alpha0"])], r):
            ratio = x.get("ratio_to_naive")
            line += (f" {x['successes']}/{x['runs']} | {_num(x['episodes_median'])} | "
                     f"{'-' if ratio is None else ratio.fmt(2)} |")
        out.append(line)
    return "\n".join(out)


def gridworld_source_rows(records: Sequence[dict[str, Any]], sources: dict[str, list[dict[str, Any]]],
                          test: str = "near") -> list[dict[str, Any]]:
    """Per task change (and over all of them, target "all") and knowledge method, over the source
    tasks: each source's paired geometric-mean ratio to naive (its 10 runs against naive's runs of
    the same seeds, a failed run counted at the budget, which favours the failing side); the
    geometric mean of those ratios with a bootstrap interval over the sources; how many sources
    are better or worse than naive (ratio interval below or above 1); Spearman's rho between D's
    rank (1 = the paper's most similar source) and the ratio, and between the benefit C and the
    ratio; and the geometric mean over the sources whose Q' reaches the target's goal greedily.
    `sources` is the selection's per-source data (results.meta.json: pairs -> change -> sources)."""
    recs = [as_test(r, test) for r in records if r["experiment"] == "gridworld"
            and r.get("knowledge", "source") == "source"]
    naive = {(r["target"], r["run"]): r["episodes"] for r in recs if r["method"] == "naive"}
    groups: dict[tuple, dict[int, list]] = {}
    for r in recs:
        if r["method"] in SOURCE_FREE_METHODS or r.get("source") is None:
            continue
        key = (r["target"], r["method"], r.get("alpha0"))
        groups.setdefault(key, {}).setdefault(r["source"], []).append(r)
    per_change: dict[tuple, list[dict[str, Any]]] = {}
    for (target, method, alpha0), by_source in groups.items():
        for k, runs in sorted(by_source.items()):
            info = sources[target][k]
            ratio = paired_ratio_ci([r["episodes"] for r in runs],
                                    [naive.get((target, r["run"]), np.nan) for r in runs])
            per_change.setdefault((target, method, alpha0), []).append({
                "source": k, "ratio": ratio, "successes": sum(bool(r["success"]) for r in runs),
                "runs": len(runs), "D_rank": info["D_rank"], "C": info["benefit_C"],
                "reaches": bool(info["greedy"]["reached"]), "target": target})
    if len({key[0] for key in per_change}) > 1:
        for (_, method, alpha0), items in list(per_change.items()):
            per_change.setdefault(("all", method, alpha0), []).extend(items)
    rows = []
    for (target, method, alpha0), items in sorted(per_change.items(), key=lambda kv: (
            _change_rank(kv[0][0]), _gw_rank(kv[0][1]), kv[0][2] or 0)):
        ratios = np.array([it["ratio"].value for it in items])
        good = [it["ratio"].value for it in items if it["reaches"]]
        rows.append({
            "target": target, "method": method, "alpha0": alpha0, "sources": len(items),
            "successes": sum(it["successes"] for it in items), "runs": sum(it["runs"] for it in items),
            "per_source": items, "median": float(np.median(ratios)),
            "low": float(np.min(ratios)), "high": float(np.max(ratios)),
            "geo": geometric_mean_ci(ratios),
            "better": sum(it["ratio"].high < 1 for it in items if it["ratio"].has_interval),
            "worse": sum(it["ratio"].low > 1 for it in items if it["ratio"].has_interval),
            "rho_D": rank_correlation_ci([it["D_rank"] for it in items], ratios),
            "rho_C": rank_correlation_ci([it["C"] for it in items], ratios),
            "reaching": len(good), "geo_reaching": geometric_mean_ci(good)})
    return rows


def markdown_gridworld_sources(rows: Sequence[dict[str, Any]]) -> str:
    """`gridworld_source_rows` as a markdown table."""
    out = ["| target | method | success | ratio per source: median [min, max] | geometric mean over "
           "sources [95% CI] (pairs) | sources better / worse | Spearman rho, D rank vs ratio [95% CI] "
           "(pairs) | rho, C vs ratio | sources where Q' reaches the goal: geometric mean [95% CI] (pairs) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['target']} | {method_label(r['method'], r['alpha0'])} | "
                   f"{r['successes']}/{r['runs']} | "
                   f"{r['median']:.2f} [{r['low']:.2f}, {r['high']:.2f}] | {r['geo'].fmt(2)} | "
                   f"{r['better']}/{r['worse']} of {r['sources']} | {r['rho_D'].fmt(2, sign=True)} | "
                   f"{r['rho_C'].fmt(2, sign=True, count=False)} | {r['geo_reaching'].fmt(2)} |")
    return "\n".join(out)


def markdown_gridworld_checks(sources: dict[str, list[dict[str, Any]]], pair_index: dict[str, int]) -> str:
    """Per task change and source: D, its rank, C, and what Q''s greedy episode on the target does."""
    out = ["| target | source | max D (Def. 2) | mean abs D | D rank | benefit C (eq. 69) | Q' greedy: "
           "reaches the goal | steps | residual |", "|---|---|---|---|---|---|---|---|---|"]
    for target in sorted(sources, key=_change_rank):
        for k, s in enumerate(sources[target]):
            g = s["greedy"]
            mark = " (paper's pair)" if k == pair_index.get(target) else ""
            out.append(f"| {target} | {k}{mark} | {s['D']:.3f} | {s['D_mean_abs']:.3f} | {s['D_rank']} | "
                       f"{s['benefit_C']:+.2f} | {'yes' if g['reached'] else 'no'} | {g['steps']} | "
                       f"{g['residual']:.2f} |")
    return "\n".join(out)


def _gridworld_meta(f: Path) -> dict[str, Any]:
    import json

    path = f.with_name(f.stem + ".meta.json")
    if not path.exists():
        raise ValueError(f"{str(f)!r}: the gridworld tables need the selection in {str(path)!r} (missing)")
    return json.loads(path.read_text())


def markdown_gridworld(records: Sequence[dict[str, Any]], meta: dict[str, Any],
                       f: Path | str = "") -> list[str]:
    """Every gridworld table of one results file: the paper's pair (both tests, pooled, transfer
    measures, oracle and wrong knowledge), the per-source checks, and the distribution over the
    source tasks under each test."""
    sources = {k: p["sources"] for k, p in meta["pairs"].items()}
    pair_index = {k: p["pair"][0] for k, p in meta["pairs"].items()}
    pair = paper_pair_records(records)
    parts = [f"#### gridworld, the paper's pair (most similar by D), both success tests ({f})\n\n"
             + markdown_gridworld_pair(pair)]
    for t, label in GRIDWORLD_TESTS.items():
        parts.append(f"#### gridworld, the paper's pair, all targets pooled, {label} ({f})\n\n"
                     + markdown_pooled([as_test(r, t) for r in pair], "gridworld", "episodes",
                                       float(meta["config"]["episodes"]), "episodes"))
    parts.append(f"#### gridworld, the paper's pair: transfer measures vs naive ({f})\n\n"
                 + markdown_transfer(pair, "gridworld", TAUS["gridworld"], CURVES["gridworld"]))
    for kind, title in (("oracle", "knowledge = the target's own Q*"),
                        ("wrong", "wrong knowledge (the source's goal moved)")):
        sub = paper_pair_records(records, kind)
        if sub:
            naive = [r for r in pair if r["method"] == "naive"]
            parts.append(f"#### gridworld, {title}, both success tests ({f})\n\n"
                         + markdown_gridworld_pair([dict(r, knowledge="source") for r in naive + sub]))
    parts.append(f"#### gridworld: every source's D, C and greedy check on the target ({f})\n\n"
                 + markdown_gridworld_checks(sources, pair_index))
    for t, label in GRIDWORLD_TESTS.items():
        parts.append(f"#### gridworld, every source task, {label}: ratio to naive over the sources ({f})\n\n"
                     + markdown_gridworld_sources(gridworld_source_rows(records, sources, t)))
    return parts


TAUS = {"gridworld": 10.0, "cartpole": 25.0, "prosthesis": 6.0}
BUDGETS = {"prosthesis": 200.0}
"""Where a failed run is counted at the budget in the pooled mean (gait cycles; the gridworld uses
its own run length, `config.episodes`)."""
CURVES = {"gridworld": "return", "cartpole": "trial length", "prosthesis": "phases in tolerance"}
VALUES = {"gridworld": [("episodes", "episodes")],
          "cartpole": [("samples", "samples"), ("samples_before", "samples before the last trial")],
          "prosthesis": [("samples", "gait cycles")]}


def report(path: str | Path) -> str:
    """Markdown tables for every experiment in a results.json (or a folder of them), each under a
    ``#### <title>`` heading (`report_sections`)."""
    return "\n\n".join(f"#### {title}\n\n{table}" for title, table in report_sections(path))


def report_sections(path: str | Path) -> list[tuple[str, str]]:
    """(title, markdown table) of every table of every results.json under ``path``; a title names
    its results file, so it is a stable key (the documentation's generated tables use it)."""
    p = Path(path)
    files = sorted(p.rglob("results.json")) if p.is_dir() else [p]
    parts: list[str] = []
    gridworlds: dict[int, list[tuple[Path, list[dict[str, Any]], dict[str, Any]]]] = {}
    for f in files:
        records = load_results(f)
        name = Path(p.name) / f.relative_to(p) if p.is_dir() else f  # the same title from any cwd
        if any(r.get("experiment") == "prosthesis_learner_ablation" for r in records):
            parts.append(f"#### prosthesis learner, one fix at a time ({name})\n\n" + markdown_table(records))
            continue
        if any(r.get("experiment") == "prosthesis_mode_validation" for r in records):
            parts.append(f"#### prosthesis knowledge modes on the validation data ({name})\n\n"
                         + markdown_table(records))
            continue
        if any(r.get("experiment") == "gridworld" for r in records):
            meta = _gridworld_meta(f)
            parts.extend(markdown_gridworld(records, meta, name))
            gridworlds.setdefault(meta["args"]["seed"], []).append((name, records, meta))
            continue
        for exp in sorted({r["experiment"] for r in records} & set(TAUS)):
            recs = [with_totals(r) for r in records if r.get("knowledge", "source") == "source"]
            for value, label in VALUES[exp]:
                parts.append(f"#### {exp}: {label} ({name})\n\n" + markdown_summary(recs, exp, value, label))
            parts.append(f"#### {exp}: all targets pooled ({name})\n\n"
                         + markdown_pooled(recs, exp, VALUES[exp][0][0], BUDGETS.get(exp), VALUES[exp][0][1]))
            if exp == "cartpole":
                parts.append(f"#### {exp}: {TOTAL_LABEL} ({name})\n\n"
                             + markdown_summary(recs, exp, "samples_total", "total samples"))
                parts.append(f"#### {exp}: all targets pooled, {TOTAL_LABEL} ({name})\n\n"
                             + markdown_pooled(recs, exp, "samples_total"))
            parts.append(f"#### {exp}: transfer measures vs naive ({name})\n\n"
                         + markdown_transfer(recs, exp, TAUS[exp], CURVES[exp]))
            if exp == "prosthesis" and any("truly_in_tolerance" in r for r in recs):
                parts.append(f"#### prosthesis: a person's outcome, declared and true ({name})\n\n"
                             + markdown_person(recs))
                parts.append(f"#### prosthesis: a person's outcome, all weights pooled ({name})\n\n"
                             + markdown_person(recs, pooled_only=True))
            for kind, title in (("oracle", "knowledge = the target's own Q*"),
                                ("wrong", "wrong knowledge (the source's goal moved)")):
                sub = [r for r in records if r.get("knowledge") == kind or
                       (r["method"] == "naive" and r["experiment"] == exp and
                        r.get("knowledge", "source") == "source")]
                if any(r.get("knowledge") == kind for r in sub):
                    parts.append(f"#### {exp}, {title} ({name})\n\n"
                                 + markdown_summary([dict(r, knowledge="source") for r in sub], exp,
                                                    VALUES[exp][0][0], VALUES[exp][0][1]))
    parts.extend(markdown_gridworld_studies(gridworlds))
    if p.is_dir() and all((p / name / "results.json").exists() for name in GLANCE_SOURCES.values()):
        parts.append(f"#### {GLANCE_TITLE} ({p.name})\n\n" + markdown_glance(p))
    out = []
    for part in parts:
        head, _, table = part.partition("\n\n")
        out.append((head.removeprefix("#### "), table))
    return out


TOTAL_LABEL = "total samples, the source's included"
"""The cart-pole's samples with the source samples every knowledge method took (`with_totals`)."""


def with_totals(r: dict[str, Any]) -> dict[str, Any]:
    """A cart-pole record with ``samples_total`` = its samples + the source samples it took."""
    if r.get("experiment") != "cartpole":
        return r
    return dict(r, samples_total=r["samples"] + r.get("source_samples", 0))


GLANCE_TITLE = "every knowledge mode and the model baseline at a glance"
GLANCE_SOURCES = {"gridworld": "gridworld", "cartpole": "cartpole", "cartpole_modes": "cartpole_modes",
                  "prosthesis": "prosthesis"}
"""The results folders the glance table reads (the cart-pole column merges the paper's methods and
the knowledge modes; naive comes from the first)."""


def _cell(row: dict[str, Any] | None) -> str:
    if row is None:
        return "-"
    cell = f"{row['successes']}/{row['runs']}, median {_num(row['median'])}"
    ratio = "-" if row["method"] == "naive" else row["ratio"].fmt(2)
    return cell if ratio == "-" else f"{cell}, {ratio}"


def markdown_glance(results: str | Path) -> str:
    """Per method (table order), pooled over each experiment's targets: successes, the median of
    the successful runs and the paired ratio to naive. The gridworld: episodes to a near-optimal
    path on the paper's pair; the cart-pole: total samples, the source's included; the
    prosthesis: gait cycles."""
    results = Path(results)
    load = {k: load_results(results / name / "results.json") for k, name in GLANCE_SOURCES.items()}
    columns = {
        "gridworld": pooled_rows([as_test(r, "near") for r in paper_pair_records(load["gridworld"])],
                                 "gridworld", "episodes"),
        "cartpole": pooled_rows([with_totals(r) for r in load["cartpole"]], "cartpole", "samples_total")
        + [row for row in pooled_rows([with_totals(r) for r in load["cartpole_modes"]], "cartpole",
                                      "samples_total") if row["method"] != "naive"],
        "prosthesis": pooled_rows(load["prosthesis"], "prosthesis", "samples"),
    }
    def key(row: dict[str, Any]) -> tuple[str, float | None]:  # ks-* carry their fixed alpha_0
        return row["method"], row["alpha0"] if resolve(row["method"]).spec.alpha_sweep else None

    by = {k: {key(r): r for r in rows} for k, rows in columns.items()}
    plain = {k for rows in by.values() for k in rows
             if resolve(k[0]).spec.name == k[0] and not resolve(k[0]).spec.shuffled
             and resolve(k[0]).spec.use is not Use.COST_SCALE}  # the modes, not the controls
    out = ["| method | windy gridworld: episodes to a near-optimal path (the paper's pair) | "
           "cart-pole: total samples | prosthesis: gait cycles |", "|---|---|---|---|"]
    for k in sorted(plain, key=lambda k: (method_rank(k[0]), k[1] or 0)):
        out.append(f"| {method_label(*k)} | " + " | ".join(_cell(by[c].get(k)) for c in by) + " |")
    return "\n".join(out)


def markdown_gridworld_studies(studies: dict[int, list[tuple[Path, list[dict[str, Any]], dict[str, Any]]]]
                               ) -> list[str]:
    """The sources of every gridworld results file drawn with the same seed (their task changes
    differ), pooled: the rows over all their targets of `gridworld_source_rows`."""
    parts = []
    for seed, group in sorted(studies.items()):
        targets = [t for _, _, meta in group for t in meta["pairs"]]
        if len(group) < 2 or len(set(targets)) < len(targets):
            continue
        records = [r for _, recs, _ in group for r in recs]
        sources = {t: p["sources"] for _, _, meta in group for t, p in meta["pairs"].items()}
        names = ", ".join(str(f) for f, _, _ in group)
        for t, label in GRIDWORLD_TESTS.items():
            rows = [r for r in gridworld_source_rows(records, sources, t) if r["target"] == "all"]
            parts.append(f"#### gridworld, every source task of {names} (seed {seed}), {label}\n\n"
                         + markdown_gridworld_sources(rows))
    return parts
