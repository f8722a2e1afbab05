"""Shared machinery of the experiments: run seeds, parallel runs with a progress bar,
long-form results.json records, and the printed summary table.

A record is one run: ``experiment, method, alpha0, target, run, seed, success, samples,
episodes`` plus whatever the figure needs (curves, trajectories). Plots and tables are made
from results.json, never from in-memory state, so a figure can be redrawn from a file.
"""

from __future__ import annotations

import gzip
import json
import time
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from rlks_ros.core.stats import bootstrap_ci, paired_ratio_ci, rate_ci
from rlks_ros.experiments.engine import Engine, execute
from rlks_ros.modes import GUARD_SUFFIX, MODES, resolve

__all__ = [
    "METHODS",
    "ALPHA_METHODS",
    "method_rank",
    "GUARD_SUFFIX",
    "run_seed",
    "expand_jobs",
    "method_label",
    "run_jobs",
    "save_results",
    "load_results",
    "summary_rows",
    "print_summary",
    "parse_methods",
]

console = Console(stderr=True)
out_console = Console(width=None if Console().is_terminal else 120)
"""Tables go to stdout; in a log (no terminal) they are laid out 120 columns wide."""

METHODS = tuple(MODES)
"""Method names used in every output, in table order (`rlks_ros.modes`). A knowledge method with the
negative-transfer guard on is named with the suffix `+guard` (`ks-init+guard`) and listed after its
method."""
ALPHA_METHODS = tuple(name for name, m in MODES.items() if m.alpha_sweep)
"""Methods run once per alpha_0 of `--alphas` (the others have one fixed weight or none)."""


def method_rank(method: str) -> float:
    """Table order of a method name (unknown names last; a guarded or checked method after its method)."""
    try:
        m = resolve(method)
    except ValueError:
        return 99.0
    return METHODS.index(m.spec.name) + (0.5 if m.guard else 0.0) + (0.75 if m.check else 0.0)


def run_seed(seed: int, run: int) -> int:
    """The seed of run `run` of an experiment started with `seed`.

    The same (seed, run) is used by every method and target, so runs with the same index share
    their initial weights and initial states (paired comparisons).
    """
    return int(np.random.SeedSequence([seed, run]).generate_state(1)[0])


def expand_jobs(methods: Sequence[str], alphas: Sequence[float], targets: Sequence[Any], runs: int,
                seed: int, **fields: Any) -> list[dict[str, Any]]:
    """One job per (target, run, method, alpha0): rlks once per alpha_0, every other method once;
    the run seed is shared across methods and targets (`run_seed`). `fields` go into every job."""
    jobs = []
    for target in targets:
        for run in range(runs):
            s = run_seed(seed, run)
            for method in methods:
                for a in (alphas if resolve(method).spec.alpha_sweep else [None]):
                    jobs.append({"method": method, "alpha0": a, "target": target, "run": run, "seed": s,
                                 **fields})
    return jobs


def method_label(method: str, alpha0: float | None) -> str:
    m = resolve(method)
    if m.spec.alpha_sweep and alpha0 is not None:
        return f"{m.spec.name}(a0={alpha0:g})" + method[len(m.spec.name):]
    return method


def parse_methods(spec: str | None, allowed: Sequence[str]) -> list[str]:
    if spec is None:
        return list(allowed)
    out = [m.strip() for m in spec.split(",") if m.strip()]
    bad = [m for m in out if m not in allowed]
    if bad:
        raise ValueError(f"--methods = {spec!r}: {bad} not allowed; choose from {list(allowed)}")
    return out


def run_jobs(fn: Callable[..., dict[str, Any]], jobs: Sequence[dict[str, Any]], workers: int | Engine,
             description: str) -> list[dict[str, Any]]:
    """Run fn(**job) for every job on ``workers`` (a process count, or an `engine.Engine`: local
    pool or Ray, with a record store for resuming), with a progress bar; keeps job order."""
    engine = workers if isinstance(workers, Engine) else Engine(workers=int(workers))
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    timer = Timer()
    every = max(1, len(jobs) // 20)
    with Progress(*columns, console=console, transient=False, disable=not console.is_terminal) as progress:
        task = progress.add_task(description, total=len(jobs))

        def done(k: int) -> None:
            progress.update(task, completed=k)
            if not console.is_terminal and (k % every == 0 or k == len(jobs)):
                console.print(f"{description}: {k}/{len(jobs)} done, {timer.seconds():.0f} s")

        return execute(fn, jobs, engine, done)


DETAIL_FIELDS = ("probe_q", "trace")
"""Per-trial series kept out of results.json (critic values on the probe pairs, Fig. 5 traces):
they go to the gzip side file ``results.detail.json.gz``, and `load_results` puts them back."""


def _record_key(r: dict[str, Any]) -> list[Any]:
    return [r.get(k) for k in ("experiment", "method", "alpha0", "target", "run", "knowledge")]


def _detail_path(path: Path) -> Path:
    return path.with_name(path.stem + ".detail.json.gz")


def save_results(records: list[dict[str, Any]], out_dir: str | Path, meta: dict[str, Any] | None = None,
                 name: str = "results.json") -> Path:
    """Write the records (a JSON list, one object per run), their `DETAIL_FIELDS` to the gzip
    side file (when any record has them), and a sidecar with the settings."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    main = [{k: v for k, v in r.items() if k not in DETAIL_FIELDS} for r in records]
    detail = [{"index": i, "key": _record_key(r), **{k: r[k] for k in DETAIL_FIELDS if k in r}}
              for i, r in enumerate(records) if any(k in r for k in DETAIL_FIELDS)]
    path.write_text(json.dumps(main, indent=None, separators=(",", ":")) + "\n")
    side = _detail_path(path)
    if detail:
        text = json.dumps(detail, separators=(",", ":")).encode()
        side.write_bytes(gzip.compress(text, compresslevel=9, mtime=0))
    elif side.exists():
        side.unlink()
    if meta is not None:
        (out / (path.stem + ".meta.json")).write_text(json.dumps(meta, indent=2, default=str) + "\n")
    return path


def load_results(path: str | Path) -> list[dict[str, Any]]:
    """The records of a results.json, with their `DETAIL_FIELDS` from the side file if present."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    data = json.loads(p.read_text())
    if not isinstance(data, list):
        raise ValueError(f"{str(p)!r} is not a results file: expected a JSON list of run records")
    side = _detail_path(p)
    if side.exists():
        for d in json.loads(gzip.decompress(side.read_bytes())):
            i = d.pop("index")
            key = d.pop("key")
            if i >= len(data) or _record_key(data[i]) != key:
                raise ValueError(f"{str(side)!r} does not match {str(p)!r} at record {i}")
            data[i].update(d)
    return data


def _group(records: Iterable[dict[str, Any]], experiment: str | None) -> dict[tuple, list[dict]]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        if experiment is None or r.get("experiment") == experiment:
            groups[(r["target"], r["method"], r.get("alpha0"))].append(r)
    return groups


def summary_rows(records: Sequence[dict[str, Any]], experiment: str | None = None,
                 value: str = "samples", baseline: str = "naive") -> list[dict[str, Any]]:
    """One row per (target, method, alpha0): success rate (`Estimate`, Wilson interval), the mean
    `value` over successful runs with a bootstrap interval (`Estimate`), its median, and the paired
    geometric-mean ratio to `baseline` over the pairs where both succeeded (`Estimate` of pairs).
    Intervals need at least `stats.MIN_N` runs or pairs."""
    groups = _group(records, experiment)
    rows = []
    for (target, method, alpha0), recs in sorted(groups.items(), key=lambda kv: (
            kv[0][0], method_rank(kv[0][1]), kv[0][2] or 0)):
        ok = [r for r in recs if r["success"]]
        vals = [float(r[value]) for r in ok]
        row = {"target": target, "method": method, "alpha0": alpha0, "runs": len(recs),
               "successes": len(ok), "success": rate_ci(len(ok), len(recs)),
               value: bootstrap_ci(vals),
               f"{value}_median": float(np.median(vals)) if vals else float("nan")}
        base = groups.get((target, baseline, None))
        if base is not None and method != baseline:
            by_run = {r["run"]: r for r in base}
            a = [float(r[value]) if r["success"] else np.nan for r in recs]
            b = [float(by_run[r["run"]][value]) if r["run"] in by_run and by_run[r["run"]]["success"]
                 else np.nan for r in recs]
            row["ratio_to_" + baseline] = paired_ratio_ci(a, b)
        rows.append(row)
    return rows


def print_summary(rows: Sequence[dict[str, Any]], title: str, value: str = "samples",
                  console_: Console | None = None) -> Table:
    """Print the summary rows as a table (mean with 95 % bootstrap interval over successful runs,
    success count, paired ratio to naive with its number of pairs)."""
    table = Table(title=title)
    for col in ("target", "method", "success", f"mean {value} [95% CI] (runs)", "median",
                "ratio to naive [95% CI] (pairs)"):
        table.add_column(col, justify="right" if col != "method" else "left")
    for r in rows:
        ratio = r.get("ratio_to_naive")
        table.add_row(
            f"{r['target']:g}" if isinstance(r["target"], float) else str(r["target"]),
            method_label(r["method"], r["alpha0"]),
            f"{r['successes']}/{r['runs']}",
            r[value].fmt(0),
            _fmt(r[f"{value}_median"]),
            "-" if ratio is None else ratio.fmt(2),
        )
    (console_ or out_console).print(table)
    return table


def _fmt(x: float, digits: int = 0) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:,.{digits}f}"


class Timer:
    """Wall-clock timer for the records' metadata."""

    def __init__(self) -> None:
        self.start = time.perf_counter()

    def seconds(self) -> float:
        return time.perf_counter() - self.start
