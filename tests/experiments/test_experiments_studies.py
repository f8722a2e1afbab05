"""`rlks experiment all`: every study's command gives the settings its committed folder records, and a
quick run of a few studies writes their folders, the tables and the wall times."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import pytest

from rlks_ros.app import cli
from rlks_ros.experiments import cartpole as cp
from rlks_ros.experiments import gridworld as gw
from rlks_ros.experiments import prosthesis as pr
from rlks_ros.experiments import runner
from rlks_ros.experiments.studies import STUDIES, TIMING_FILE, study_argv

RESULTS = Path(__file__).resolve().parents[2] / "results"


def _captured(monkeypatch: pytest.MonkeyPatch, argv: list[str]) -> tuple[str, tuple, dict]:
    seen: dict = {}
    for kind in ("gridworld", "cartpole", "prosthesis", "ablation"):
        def fake(*a, _kind=kind, **k):
            seen.update(kind=_kind, args=a, kwargs=k)
        monkeypatch.setattr(runner, f"run_{kind}", fake)
    assert cli.main(argv) == 0
    return seen["kind"], seen["args"], seen["kwargs"]


def _normalised(kind: str, config: dict) -> dict:
    if kind == "cartpole":
        return cp.CartPoleConfig.from_dict(config).to_dict()
    if kind == "gridworld":
        return asdict(gw.GridworldConfig(**config))
    return pr.ProsthesisConfig.from_dict(config).to_dict()


@pytest.mark.parametrize("name", list(STUDIES))
def test_study_command_gives_the_committed_settings(name: str, monkeypatch: pytest.MonkeyPatch,
                                                    tmp_path: Path) -> None:
    meta = json.loads((RESULTS / name / "results.meta.json").read_text())
    records = json.loads((RESULTS / name / "results.json").read_text())
    kind, a, k = _captured(monkeypatch, study_argv(name, tmp_path))
    if kind == "ablation":
        runs, _out, _engine = a
        assert meta["experiment"] == ("prosthesis_mode_validation" if k["modes"] else
                                      "prosthesis_learner_ablation")
        assert runs == meta["args"]["runs"] and not k["quick"]
        made = pr.ProsthesisConfig()
        if k["learn_first"]:
            made = replace(made, tuner=replace(made.tuner, act_first=False))
        assert _normalised("prosthesis", meta["config"]) == made.to_dict()
        return
    assert kind == meta["experiment"]
    runs, seed, third, _out, _engine, methods, alphas, cfg = a
    args = {"runs": runs, "seed": seed, "methods": methods, "alphas": alphas}
    args["changes" if kind == "gridworld" else "targets"] = third
    if kind == "gridworld":
        args |= {"oracle": k["oracle"], "wrong": k["wrong"]}
    assert args == meta["args"]
    built = asdict(cfg) if kind == "gridworld" else cfg.to_dict()
    assert _normalised(kind, built) == _normalised(kind, meta["config"])
    if kind != "gridworld":
        has_trajectories = any(r["experiment"].endswith("_trajectories") for r in records)
        assert k["trajectories"] == has_trajectories


def test_every_committed_study_is_listed() -> None:
    folders = {str(p.parent.relative_to(RESULTS)) for p in RESULTS.rglob("results.json")}
    assert folders == set(STUDIES)


def test_quick_all_writes_studies_tables_and_times(tmp_path: Path) -> None:
    out = tmp_path / "all"
    assert cli.main(["experiment", "all", "--quick", "--jobs", "1", "--out", str(out),
                     "--only", "cartpole_alpha_step,prosthesis_opposite_source/from_0.12"]) == 0
    names = {"cartpole_alpha_step", "prosthesis_opposite_source/from_0.12"}
    for name in names:
        assert (out / name / "results.json").is_file()
    timing = json.loads((out / TIMING_FILE).read_text())
    assert set(timing["studies_s"]) == names
    assert timing["wall_time_s"] >= sum(timing["studies_s"].values())
    # the floor: the cycles the prosthesis runs simulated (each at least its tuning cycles) times a
    # bare cycle of the same run, over the one worker
    records = json.loads((out / "prosthesis_opposite_source/from_0.12" / "results.json").read_text())
    assert timing["plant_cycles"] >= sum(r["samples"] for r in records) > 0
    assert timing["floor_s"] == pytest.approx(timing["plant_cycles"] * timing["bare_seconds_per_cycle"])
    assert timing["workers"] == 1 and timing["wall_over_floor"] > 1
    assert timing["shared_runs"]["records"] >= len(records)
    table = (out / "REPORT.md").read_text()
    assert "ks-init+guard" in table and "rlks" in table


def test_all_names_a_wrong_study(tmp_path: Path) -> None:
    assert cli.main(["experiment", "all", "--only", "gridworld,nope", "--out", str(tmp_path)]) == 2


def test_a_run_without_a_source_is_one_job_in_every_study_and_the_records_agree() -> None:
    """A mode without a source (naive, naive8) reads none of the source's settings, so its job
    carries the defaults there (`prosthesis.job_config`) and two studies that differ only in the
    source share its runs (`rlks experiment all` runs them once). Held against the committed records:
    every run of such a mode that two studies share is the same record in both (timings aside)."""
    from dataclasses import replace

    from rlks_ros.experiments.engine import TIMING_FIELDS, job_key
    from rlks_ros.modes import Use, resolve

    a = pr.ProsthesisConfig()
    b = replace(a, source_samples=200, source_phase_shift=1, source_library=(0.1, 0.07), ks_alpha0=0.5)
    keys = {cfg: {(j["method"], j["run"]): job_key(pr.run_one, j)
                  for j in pr.build_jobs(["naive", "naive8", "model", "ks-init"], [], [0.08], 2, 0, cfg)}
            for cfg in (a, b)}
    for (method, run), key in keys[a].items():
        assert (key == keys[b][(method, run)]) == (method in ("naive", "naive8")), method
    shared: dict = {}
    checked = 0
    for meta_path in sorted(RESULTS.rglob("results.meta.json")):
        meta = json.loads(meta_path.read_text())
        if meta["experiment"] != "prosthesis":
            continue
        cfg = pr.ProsthesisConfig.from_dict(meta["config"])
        for r in json.loads((meta_path.parent / "results.json").read_text()):
            spec = resolve(r["method"], "prosthesis").spec
            if r["experiment"] != "prosthesis" or spec.use is not Use.NONE or spec.uses_knowledge:
                continue
            job = {"method": r["method"], "alpha0": None, "target": r["target"], "run": r["run"],
                   "seed": r["seed"], "config": pr.job_config(r["method"], cfg)}
            record = {k: v for k, v in r.items() if k not in TIMING_FIELDS}
            key = job_key(pr.run_one, job)
            if key in shared:
                assert record == shared[key][1], (shared[key][0], str(meta_path.parent), key)
                checked += 1
            else:
                shared[key] = (str(meta_path.parent), record)
    assert checked >= 100  # 140 when this was written: naive runs five studies share


def test_the_fixed_learner_acts_first_in_every_study(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """The fixed learner acts first by default and in every study's command (each committed config
    says so: `test_study_command_gives_the_committed_settings`); ``--learn-first`` puts the update
    first; the paper's learner always updates first."""
    *_, cfg = _captured(monkeypatch, ["experiment", "prosthesis", "--out", str(tmp_path)])[1]
    assert cfg.tuner.act_first
    *_, cfg = _captured(monkeypatch, ["experiment", "prosthesis", "--learn-first", "--out", str(tmp_path)])[1]
    assert not cfg.tuner.act_first
    paper = ["experiment", "prosthesis", "--learner", "paper", "--out", str(tmp_path)]
    *_, cfg = _captured(monkeypatch, paper)[1]
    assert not cfg.tuner.act_first  # the paper's learner learns first
    assert not [name for name in STUDIES if "--learn-first" in study_argv(name, tmp_path)]


def test_the_study_list_prints_each_command_as_it_runs(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["experiment", "all", "--list"]) == 0
    lines = dict(line.split(": ", 1) for line in capsys.readouterr().out.splitlines())
    assert set(lines) == set(STUDIES)
    for name, command in lines.items():
        assert command == "rlks " + " ".join(study_argv(name, Path("results")))
