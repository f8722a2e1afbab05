"""Smoke runs of every `rlks` entry point with tiny budgets, as subprocesses (as a user runs them)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rlks_ros.experiments.common import load_results

RLKS = [sys.executable, "-m", "rlks_ros.app.cli"]


def rlks(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*RLKS, *args], capture_output=True, text=True, timeout=timeout)


def test_gridworld_experiment_writes_records_and_plot(tmp_path: Path) -> None:
    out = tmp_path / "gw"
    from rlks_ros.experiments import gridworld as gw

    methods = ["naive", "rlks", "cost-scaled", "ks-init", "ks-init+check", "ks-guided+guard"]
    p = rlks("experiment", "gridworld", "--quick", "--runs", "2", "--episodes", "30", "--jobs", "1",
             "--wrong", "--methods", ",".join(methods), "--out", str(out))
    assert p.returncode == 0, p.stderr
    records = load_results(out)
    source = [r for r in records if r["knowledge"] == "source"]
    wrong = [r for r in records if r["knowledge"] == "wrong"]
    assert {r["method"] for r in source} == set(methods)
    assert {r["method"] for r in wrong} == set(gw.WRONG_METHODS) - {"naive"}
    assert {r["target"] for r in records} == {"wind", "size"}
    # every knowledge method ran with each of the 3 sources (--quick), the others once per target
    for r in source:
        assert (r["source"] is None) == (r["method"] in gw.SOURCE_FREE_METHODS)
    assert {(r["target"], r["source"]) for r in source if r["method"] == "ks-init"} == {
        (t, k) for t in ("wind", "size") for k in range(3)}
    # the guard judged the moved goal's knowledge wrong in every guarded run
    assert all(r["guard_tripped_at"] is not None for r in wrong if r["method"].endswith("+guard"))
    assert all(r["guard_tripped_at"] is None for r in source if not r["method"].endswith("+guard"))
    for r in records:
        for key in ("experiment", "method", "alpha0", "target", "run", "seed", "success", "samples",
                    "episodes", "success_near", "samples_near", "episodes_near", "trace"):
            assert key in r
        assert len(r["trace"]["returns"]) == len(r["trace"]["greedy_steps"]) == 30
        assert ("check" in r) == r["method"].endswith("+check")
    for m in ("rlks", "cost-scaled"):
        assert {r["alpha0"] for r in source if r["method"] == m} == {0.5, 0.8}
    assert (out / "fig2_gridworld.png").stat().st_size > 10_000
    meta = json.loads((out / "results.meta.json").read_text())
    assert set(meta["pairs"]) == {"wind", "size"}
    assert all(len(p["sources"]) == 3 and "table" not in p["sources"][0] for p in meta["pairs"].values())
    assert "every source task, near-optimal path" in p.stdout
    # the per-episode series are in the side file, every results file small
    assert (out / "results.detail.json.gz").exists()
    from rlks_ros.experiments.report import report

    tables = report(out)
    assert "Spearman rho, D rank vs ratio" in tables and "(paper's pair)" in tables


def test_cartpole_experiment_and_replot(tmp_path: Path) -> None:
    out = tmp_path / "cp"
    p = rlks("experiment", "cartpole", "--runs", "1", "--targets", "0.5", "--max-trials", "4",
             "--success-steps", "200", "--jobs", "1", "--out", str(out), "--methods", "naive,rlks,qinit")
    assert p.returncode == 0, p.stderr
    records = load_results(out)
    runs = [r for r in records if r["experiment"] == "cartpole"]
    assert sorted((r["method"], r["alpha0"] or 0) for r in runs) == [
        ("naive", 0), ("qinit", 0), ("rlks", 0.5), ("rlks", 0.8)]
    for r in runs:
        assert r["episodes"] == len(r["trial_lengths"]) <= 4
        assert r["samples"] == sum(r["trial_lengths"])
        assert r["samples_before"] <= r["samples"]
        assert r["success"] == (r["trial_lengths"][-1] == 200)
    traj = [r for r in records if r["experiment"] == "cartpole_trajectories"]
    assert traj and all(len(r["trace"]["theta_x_u"]) > 0 for r in traj)
    assert "Cart-pole" in p.stdout
    for name in ("fig4_cartpole_samples.png", "fig5_cartpole_trajectories.png"):
        (out / name).unlink()
    p = rlks("plot", str(out / "results.json"))
    assert p.returncode == 0, p.stderr
    assert (out / "fig4_cartpole_samples.png").exists() and (out / "fig5_cartpole_trajectories.png").exists()


def test_cartpole_knowledge_modes_smoke(tmp_path: Path) -> None:
    out = tmp_path / "cpm"
    p = rlks("experiment", "cartpole", "--runs", "1", "--targets", "0.7", "--max-trials", "3",
             "--success-steps", "300", "--jobs", "1", "--no-trajectories", "--out", str(out),
             "--methods", "naive,model,ks-init,ks-guided,ks-init+guided")
    assert p.returncode == 0, p.stderr
    runs = {r["method"]: r for r in load_results(out)}
    assert set(runs) == {"naive", "model", "ks-init", "ks-guided", "ks-init+guided"}
    # the LQR of the source model balances the longer pole in its first trial, without learning
    assert runs["model"]["success"] and runs["model"]["episodes"] == 1
    assert runs["model"]["source_samples"] == 200 and len(runs["model"]["lqr_gain"]) == 4
    assert runs["ks-init"]["init_actor_mse"] < 0.05


def test_bench_cartpole_writes_its_numbers(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    p = rlks("bench", "cartpole", "--quick", "--runs", "1", "--targets", "0.5", "--jobs", "1",
             "--out", str(out))
    assert p.returncode == 0, p.stderr
    res = json.loads((out / "bench_cartpole.json").read_text())
    assert res["targets"] == [0.5]
    from rlks_ros.app.bench import STEP_MODES

    assert set(res["agent_step_us"]) == set(STEP_MODES) and min(res["agent_step_us"].values()) > 0
    entry = res["per_target"][0]
    assert "ratio_rlks_0.8_to_naive_median" in entry and "success_rate_naive" in entry
    # `bench steps` merges the per-mode times into the files and keeps what was there
    p = rlks("bench", "steps", "--quick", "--out", str(out), timeout=600)
    assert p.returncode == 0, p.stderr
    res2 = json.loads((out / "bench_cartpole.json").read_text())
    assert res2["per_target"] == res["per_target"] and res2["agent_step_us_ratio_to_naive"]["naive"] == 1.0
    gait = json.loads((out / "bench_gait.json").read_text())
    assert gait["tuner_step_ms"]["model"] > 0 and set(gait["tuner_step_ms"]) >= {"naive", "rlks", "ks-init"}


@pytest.mark.parametrize("args, field", [
    (("experiment", "cartpole", "--targets", "9.0"), "--targets"),
    (("experiment", "gridworld", "--targets", "moon"), "--targets"),
    (("experiment", "cartpole", "--methods", "magic"), "--methods"),
    (("experiment", "prosthesis", "--knowledge-weight", "-1"), "--knowledge-weight"),
    (("experiment", "prosthesis", "--learner", "clever"), "--learner"),
    (("experiment", "prosthesis", "--person-truth"), "--person-truth"),
    (("experiment", "prosthesis", "--confidence", "0.9"), "--confidence"),
    (("experiment", "prosthesis", "--person", "--confidence", "1.5"), "--confidence"),
    (("experiment", "prosthesis", "--person-set", "aim=0.4"), "--person-set"),
    (("experiment", "prosthesis", "--person", "--person-set", "estimate.nope=1"), "estimate.guard_band"),
    (("experiment", "prosthesis", "--person", "--person-set", "hold_confirmable=3"), "hold_confirmable"),
    (("experiment", "prosthesis", "--person", "--person-set", "estimate.guard_band=2"), "guard_band"),
    (("experiment", "prosthesis", "--person", "--person-set", "estimate.guard_band=null"), "guard_band"),
    (("experiment", "prosthesis", "--person", "--person-set", "estimate.prior_sd=[0.01]"), "prior_sd"),
    (("experiment", "prosthesis", "--safety-band", "20"), "--safety-band"),
    (("experiment", "prosthesis", "--source-library", "0.1,0.3"), "--source-library"),
    (("experiment", "prosthesis", "--source-library", "0.1,0.1"), "--source-library"),
    (("experiment", "prosthesis", "--library-noise", "own"), "--source-library"),
])
def test_bad_options_are_rejected_with_the_field_named(args: tuple[str, ...], field: str,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """In process (`rlks`'s own `main`, as the subprocess runs it): exit status 2 and the field named."""
    from rlks_ros.app.cli import main

    try:
        code = main([*args, "--out", "/nonexistent/never-written"])
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    assert code == 2
    assert field in capsys.readouterr().err


def test_prosthesis_experiment_smoke(tmp_path: Path) -> None:
    out = tmp_path / "pr"
    p = rlks("experiment", "prosthesis", "--quick", "--runs", "1", "--max-cycles", "6", "--jobs", "1",
             "--methods", "naive,rlks,pbrs,ks-init,model", "--alphas", "0.8", "--out", str(out), timeout=600)
    assert p.returncode == 0, p.stderr
    records = load_results(out)
    main = [r for r in records if r["experiment"] == "prosthesis"]
    assert sorted(r["method"] for r in main) == ["ks-init", "model", "naive", "pbrs", "rlks"]
    for r in main:
        assert 1 <= r["samples"] <= 6
        assert len(r["in_tolerance_phases"]) == r["samples"]
        assert np.asarray(r["final_impedance"]).shape == (4, 3)
    traj = [r for r in records if r["experiment"] == "prosthesis_trajectories"]
    assert traj and all(np.asarray(r["errors"]).shape[1:] == (4, 2) for r in traj)
    assert (out / "fig6_prosthesis_cycles.png").exists() and (out / "fig7_prosthesis_errors.png").exists()


def test_prosthesis_paper_learner_and_ablation_smoke(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    p = rlks("experiment", "prosthesis", "--quick", "--runs", "1", "--max-cycles", "5", "--jobs", "1",
             "--methods", "naive", "--learner", "paper", "--no-trajectories", "--out", str(out), timeout=600)
    assert p.returncode == 0, p.stderr
    meta = json.loads((out / "results.meta.json").read_text())
    assert meta["config"]["tuner"]["restart"] == "trial_start"
    assert meta["config"]["tuner"]["dhdp"]["weight_limit_mode"] == "unit"
    out = tmp_path / "ablation"
    p = rlks("experiment", "ablation", "--quick", "--jobs", "1", "--out", str(out), timeout=600)
    assert p.returncode == 0, p.stderr
    records = load_results(out)
    assert len({r["variant"] for r in records}) == 9 and all(r["samples"] <= 10 for r in records)
    assert "| paper |" in p.stdout and "| +replay (fixed) |" in p.stdout
    report = rlks("report", str(out))
    assert report.returncode == 0 and "one fix at a time" in report.stdout
    out = tmp_path / "modes"
    p = rlks("experiment", "ablation", "--modes", "--quick", "--jobs", "1", "--out", str(out), timeout=600)
    assert p.returncode == 0, p.stderr
    records = load_results(out)
    modes = {"naive", "rlks", "ks-init", "ks-guided", "ks-init+guided", "model"}
    assert {r["variant"] for r in records} == modes
    assert "| mode |" in p.stdout


def test_bench_stream_writes_its_match(tmp_path: Path) -> None:
    p = rlks("bench", "stream", "--cycles", "4", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    res = json.loads((tmp_path / "stream_match.json").read_text())
    assert res["cycles"] == 4 and len(res["entries"]) == 12  # 3 weights x 2 rates x 2 phase sources
    assert all(e["cycles_walked"] == 4 and e["unmatched"] == 0 for e in res["entries"])


def test_bench_gait_writes_speed(tmp_path: Path) -> None:
    p = rlks("bench", "gait", "--cycles", "5", "--quick", "--solver", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    res = json.loads((tmp_path / "bench_gait.json").read_text())
    assert res["n_cycles"] == 5 and res["cycles_per_second"] > 0
    assert res["seconds_per_cycle"] / res["bare_seconds_per_cycle"] == pytest.approx(res["ratio_to_bare"])
    assert set(res["tuner_step_ms"]) == {"naive", "model"} and min(res["tuner_step_ms"].values()) > 0
    # the naive learner acts first: its decision is a part of its step
    assert 0 < res["tuner_decision_ms"]["naive"] <= res["tuner_step_ms"]["naive"]
    assert res["product_decision_ms"]["cycles"] == 9 and res["product_decision_ms"]["p99_ms"] > 0
    row = res["solver_check"]["iterations"]["10"]  # one case at 10 iterations against the plant's 50
    assert res["solver_check"]["cases"] == 2 and 0 <= row["max_peak_deg"] < 1 and row["time_ratio"] > 0


def test_every_command_of_the_parser_has_its_handler_in_the_table():
    from rlks_ros.app.cli import COMMANDS, build_parser

    top = build_parser()._subparsers._group_actions[0]
    keys = set()
    for name, parser in top.choices.items():
        subs = [a for a in parser._actions if isinstance(a, type(top))]
        keys |= {(name, s) for s in subs[0].choices} if subs else {(name,)}
    assert keys == set(COMMANDS)


@pytest.mark.parametrize("period", ["0", "-1", "nan", "fast"])
def test_a_bad_stub_plant_period_is_refused_with_its_value(period: str, capsys) -> None:
    from rlks_ros.app.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["bench", "ros", "--period", period])
    assert f"{period!r}" in capsys.readouterr().err
    assert build_parser().parse_args(["bench", "ros", "--period", "0.25"]).period == 0.25


@pytest.mark.parametrize("argv", [("bag", "info"), ("bag", "plot"), ("replay",), ("replay", "--retune")])
def test_a_missing_bag_is_a_clear_error(argv: tuple[str, ...], tmp_path: Path, capsys) -> None:
    from rlks_ros.app.cli import main

    missing = tmp_path / "no_such.mcap"
    head = 2 if argv[0] == "bag" else 1
    assert main([*argv[:head], str(missing), *argv[head:]]) == 2
    err = capsys.readouterr().err
    assert f"bag {str(missing)!r} does not exist" in err


def test_a_persons_study_records_both_truths(tmp_path: Path) -> None:
    """``--variability 1 --person --truth --person-truth``: each record carries the noise-free truth
    and the person's long-run mean (its SE, the share of failed strides) at the final impedance, the
    two worse-than-start flags (a run without success ends exactly at its start), and the loop's
    settings in the study's config."""
    out = tmp_path / "person"
    p = rlks("experiment", "prosthesis", "--quick", "--runs", "1", "--max-cycles", "8", "--jobs", "1",
             "--targets", "0.1", "--methods", "naive,model+guard", "--variability", "1", "--person",
             "--truth", "--person-truth", "--confidence", "0.975", "--person-set", "estimate.guard_band=0.25",
             "--person-set", "max_hold=5", "--no-trajectories", "--out", str(out),
             timeout=600)
    assert p.returncode == 0, p.stderr
    records = load_results(out)
    assert sorted(r["method"] for r in records) == ["model+guard", "naive"]
    for r in records:
        assert np.asarray(r["person_final_errors"]).shape == np.asarray(r["person_final_se"]).shape == (4, 2)
        assert np.all(np.asarray(r["person_final_se"]) > 0) and 0.0 <= r["person_failed_share"] <= 1.0
        assert isinstance(r["person_in_tolerance"], bool) and isinstance(r["person_worse_than_start"], bool)
        assert isinstance(r["truly_in_tolerance"], bool)
        if not r["success"]:  # left where it started: exactly the start, never worse
            assert r["final_impedance"] == r["initial_impedance"]
            assert not r["worse_than_start"] and not r["person_worse_than_start"]
    meta = json.loads((out / "results.meta.json").read_text())
    assert meta["config"]["person"]["estimate"]["confidence"] == 0.975
    person = meta["config"]["person"]
    assert person["estimate"]["guard_band"] == 0.25 and person["max_hold"] == 5
    assert meta["config"]["person_truth_cycles"] > 0 and meta["config"]["variability"] == 1.0
