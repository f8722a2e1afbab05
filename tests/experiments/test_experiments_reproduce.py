"""The committed results are the code's: a few of their runs, re-run from their recorded
(config, seed), give the same record. (If the method changes on purpose, the full runs under
results/ have to be made again; this test says so.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rlks_ros.experiments.common import load_results

ROOT = Path(__file__).resolve().parents[2] / "results"


def _load(name: str) -> tuple[list[dict], dict]:
    folder = ROOT / name
    if not (folder / "results.json").exists():
        pytest.skip(f"no committed results in {folder}")
    records = load_results(folder)
    return records, json.loads((folder / "results.meta.json").read_text())


def _shortest(records: list[dict], experiment: str, method: str) -> dict:
    recs = [r for r in records if r["experiment"] == experiment and r["method"] == method]
    return min(recs, key=lambda r: r["samples"])


@pytest.mark.parametrize("method", ["naive", "rlks", "pbrs"])
def test_cartpole_runs_reproduce(method: str) -> None:
    from rlks_ros.experiments.cartpole import run_one

    records, meta = _load("cartpole")
    rec = _shortest(records, "cartpole", method)
    again = run_one(rec["method"], rec["alpha0"], rec["target"], rec["run"], rec["seed"], meta["config"])
    assert again["trial_lengths"] == rec["trial_lengths"]
    assert np.allclose(again["probe_q"], rec["probe_q"], rtol=0, atol=1e-12)


@pytest.mark.parametrize("folder, method", [("cartpole_modes", "ks-init+guided"),
                                            ("cartpole_modes", "model+guard"),
                                            ("cartpole_wrong_knowledge", "model+guard")])
def test_cartpole_knowledge_mode_runs_reproduce(folder: str, method: str) -> None:
    from rlks_ros.experiments.cartpole import run_one

    records, meta = _load(folder)
    rec = _shortest(records, "cartpole", method)
    again = run_one(rec["method"], rec["alpha0"], rec["target"], rec["run"], rec["seed"], meta["config"])
    assert again["trial_lengths"] == rec["trial_lengths"]
    assert again.get("guard_tripped_at") == rec.get("guard_tripped_at")


@pytest.mark.parametrize("method", ["rlks", "ks-init", "model"])
def test_prosthesis_run_reproduces(method: str) -> None:
    from rlks_ros.experiments.prosthesis import run_one

    records, meta = _load("prosthesis")
    rec = _shortest(records, "prosthesis", method)
    again = run_one(rec["method"], rec["alpha0"], rec["target"], rec["run"], rec["seed"], meta["config"])
    assert again["samples"] == rec["samples"]
    assert again["in_tolerance_phases"] == rec["in_tolerance_phases"]
    assert np.allclose(again["final_impedance"], rec["final_impedance"], rtol=1e-12, atol=0)


def test_pretrained_runs_reproduce_from_one_pretraining() -> None:
    """The pretrained baseline's learner is tuned on the source once per process and copied: two
    targets of one run index, run one after the other, give their committed records, and the second
    run's learner is not the first one's after its tuning."""
    from rlks_ros.experiments.prosthesis import _pretrain, pretrain, run_one

    records, meta = _load("prosthesis")
    rec = _shortest(records, "prosthesis", "pretrained")
    other = next(r for r in records if r["method"] == "pretrained" and r["run"] == rec["run"]
                 and r["target"] != rec["target"] and r["experiment"] == "prosthesis")
    _pretrain.cache_clear()
    for r in (rec, other):
        again = run_one(r["method"], r["alpha0"], r["target"], r["run"], r["seed"], meta["config"])
        assert (again["samples"], again["final_impedance"]) == (r["samples"], r["final_impedance"])
    assert _pretrain.cache_info().hits == 1
    a, _ = pretrain(meta["config"], 1, 2)
    a.agent.trials[:] = 99
    b, _ = pretrain(meta["config"], 1, 2)
    assert not np.any(b.agent.trials == 99)


def test_ks_init_fits_once_for_the_targets_of_a_run_index() -> None:
    """ks-init's actor and critic fits depend on the run's seed and source, not its target: the
    second target of a run index takes the weights fitted for the first (`learner._FITTED`, keyed by
    every input of the fits), and both runs give their committed records."""
    from rlks_ros.experiments.prosthesis import run_one
    from rlks_ros.tuning import learner

    records, meta = _load("prosthesis")
    rec = _shortest(records, "prosthesis", "ks-init")
    other = min((r for r in records if r["method"] == "ks-init" and r["run"] == rec["run"]
                 and r["target"] != rec["target"] and r["experiment"] == "prosthesis"),
                key=lambda r: r["samples"])
    learner._FITTED.clear()
    for r in (rec, other):
        again = run_one(r["method"], r["alpha0"], r["target"], r["run"], r["seed"], meta["config"])
        assert (again["samples"], again["final_impedance"]) == (r["samples"], r["final_impedance"])
    assert len(learner._FITTED) == 1  # one fit, then a hit


def test_source_samples_are_handed_out_as_copies() -> None:
    from rlks_ros.tasks.prosthesis import collect_source_samples

    X, U, Xn = collect_source_samples(0.10, 3, 5)
    X[:] = np.nan
    X2, U2, _ = collect_source_samples(0.10, 3, 5)
    assert np.all(np.isfinite(X2)) and np.array_equal(U, U2)


def test_the_source_walks_levels_are_its_cycles_at_the_impedances_walked() -> None:
    from rlks_ros.tasks.prosthesis import collect_source_levels, collect_source_samples

    X, U, Xn = collect_source_samples(0.10, 4, 5, {"variability": 1.0})
    E, A = collect_source_levels(0.10, 4, 5, {"variability": 1.0})
    # no cycle of this short walk failed: the levels are its first cycle and each step's next one,
    # and the impedances walked differ by the steps taken (none reached the envelope's limits)
    assert E.shape == (5, 4, 2) and A.shape == (5, 4, 3)
    assert np.array_equal(E[0], X[0]) and np.array_equal(E[1:], Xn) and np.array_equal(E[1:-1], X[1:])
    assert np.allclose(np.diff(A, axis=0), U, atol=1e-12) and np.abs(A[0]).max() < 10  # init noise: 20 %
    E[:] = np.nan
    assert np.isfinite(collect_source_levels(0.10, 4, 5, {"variability": 1.0})[0]).all()  # copies


def test_the_source_box_walks_one_cycle_at_each_impedance_drawn_in_the_box_of_starts() -> None:
    """`collect_source_box`: the offsets of the impedances walked lie in the box of starts (+-20 %
    of prescribed is 4 steps of 5 %), each cycle is the person's stride at its impedance (the same
    stride the plant walks there, seed for seed), the same arguments give the same cycles, as copies;
    the levels fit takes them, and the box is refused with the steps fit, by name."""
    from dataclasses import replace

    from rlks_ros.contract import prescribed_impedance
    from rlks_ros.experiments.prosthesis import ProsthesisConfig, source_model
    from rlks_ros.tasks.prosthesis import collect_source_box
    from rlks_ros.tuning.task import normalised_state
    from sim_nodes.prosthesis.plant import GaitPlant

    env = {"init_noise": 0.2, "variability": 1.0}
    E, A = collect_source_box(0.10, 6, 5, env)
    assert E.shape[1:] == (4, 2) and A.shape == (E.shape[0], 4, 3) and 4 <= E.shape[0] <= 6
    assert np.abs(A).max() <= 4.0 + 1e-9 and np.abs(A).max() > 2.0
    p = prescribed_impedance()
    with GaitPlant(0.10, p, variability=1.0, seed=5) as plant:
        first = plant.run(p + A[0] * 0.05 * np.abs(p))
    assert np.allclose(normalised_state(first.errors, ProsthesisConfig().task.spec), E[0], atol=1e-12)
    E[:] = np.nan
    E2, A2 = collect_source_box(0.10, 6, 5, env)
    assert np.isfinite(E2).all() and np.array_equal(A, A2)
    box = replace(ProsthesisConfig(), source_design="box", model_fit="levels", source_samples=20)
    assert source_model(box, 0.10, 5, env).B.shape == (8, 12)
    with pytest.raises(ValueError, match="source_design = 'box' needs model_fit = 'levels'"):
        source_model(replace(box, model_fit="steps"), 0.10, 5, env)
    with pytest.raises(ValueError, match=r"source_design = 'grid' is not allowed: one of \('walk', 'box'\)"):
        source_model(replace(box, source_design="grid"), 0.10, 5, env)


def test_the_session_builds_its_coupled_knowledge_as_the_studies_of_a_person_do() -> None:
    """One path: the coupled F_s a session or `rlks knowledge build` simulates (`build_source_knowledge`)
    is the studies' box design (`--source-design box`, their starts' box of 20 %) fitted on the levels,
    bit for bit; ``design`` ``walk`` gives the random walk's, and another design, or the box with the
    steps fit, is refused by name (`knowledge.prosthesis.check_design`, the studies' check too)."""
    from dataclasses import replace

    from rlks_ros.app.knowledge import build_source_knowledge
    from rlks_ros.experiments.prosthesis import ProsthesisConfig, source_model
    from rlks_ros.knowledge.prosthesis import COUPLED_BOX

    cfg = replace(ProsthesisConfig(), source_design="box", model_fit="levels", source_samples=20)
    assert cfg.init_noise == COUPLED_BOX
    built = build_source_knowledge(0.10, 20, 5, {"variability": 1.0}, coupled=True)
    study = source_model(cfg, 0.10, 5, {"init_noise": cfg.init_noise, "variability": 1.0})
    assert built.meta["design"] == "box" and built.meta["fit"] == "levels"
    assert np.array_equal(built.model.weights, study.weights)
    walk = build_source_knowledge(0.10, 20, 5, {"variability": 1.0}, coupled=True, design="walk")
    assert "design" not in walk.meta and not np.array_equal(walk.model.weights, built.model.weights)
    with pytest.raises(ValueError, match="design = 'grid' is not allowed"):
        build_source_knowledge(0.10, 8, 5, coupled=True, design="grid")
    with pytest.raises(ValueError, match="design = 'box' needs fit = 'levels', got 'steps'"):
        build_source_knowledge(0.10, 20, 5, coupled=True, fit="steps")  # as the studies refuse it


def test_a_model_fit_that_is_none_of_the_fits_is_refused_by_name() -> None:
    from rlks_ros.experiments.prosthesis import ProsthesisConfig, source_model

    with pytest.raises(ValueError, match=r"model_fit = 'both' is not allowed: one of \('steps', 'levels'\)"):
        source_model(ProsthesisConfig(model_fit="both"), 0.10, 0, {})


def test_gridworld_run_reproduces() -> None:
    from rlks_ros.experiments import gridworld as gw

    records, meta = _load("gridworld")
    cfg = gw.GridworldConfig(**meta["config"])
    pair = gw.select_pair("size", cfg, max(meta["args"]["alphas"]), meta["args"]["seed"])
    committed = meta["pairs"]["size"]["sources"]
    for k, s in enumerate(pair["sources"]):  # every source's D, C and greedy check on the target
        assert {key: v for key, v in s.items() if key != "table"} == committed[k]
    wrong = gw.wrong_jobs(meta["args"]["alphas"], ["size"], 1, meta["args"]["seed"], cfg, {"size": pair})
    paper = pair["pair"][0]
    other = next(k for k in range(len(pair["sources"])) if k != paper)
    runs = (("rlks", "source", paper, gw._pair_for_job(pair)),
            ("ks-guided", "source", other, gw._pair_for_job(pair, other)),
            ("ks-init+check", "source", other, gw._pair_for_job(pair, other)),
            ("ks-init+guard", "wrong", paper, wrong[0]["pair"]))
    for method, knowledge, source, job_pair in runs:
        rec = next(r for r in records if r["method"] == method and r["target"] == "size"
                   and r["knowledge"] == knowledge and r["source"] == source)
        again = gw.run_one(rec["method"], rec["alpha0"], rec["target"], rec["run"], rec["seed"],
                           meta["config"], job_pair, rec["source"], rec["paper_pair"])
        assert again["trace"] == rec["trace"]
        assert (again["episodes"], again["episodes_near"]) == (rec["episodes"], rec["episodes_near"])
        assert again["guard_tripped_at"] == rec["guard_tripped_at"]
        assert again.get("check") == rec.get("check")


@pytest.mark.parametrize("folder, method", [
    ("prosthesis_person", "model"),
    pytest.param("prosthesis_person_twice", "model", marks=pytest.mark.full),
    pytest.param("prosthesis_person", "ks-init+guided", marks=pytest.mark.full)])
def test_a_persons_run_reproduces(folder: str, method: str) -> None:
    """A run of a person (strides that vary, the mean-gait rule, the safeguard, the truth from the
    noise-free plant) gives its committed record: cycles, outcome and truth exactly, the final
    impedance to 1e-11 (relative; records made days apart differ by up to 2e-12). The product's mode
    in the suite (about 12 s: the source's cycles and the truth's 120); ``pytest -m full`` adds twice
    the variability and a learner."""
    from rlks_ros.experiments.prosthesis import run_one

    records, meta = _load(folder)
    rec = _shortest(records, "prosthesis", method)
    again = run_one(rec["method"], rec["alpha0"], rec["target"], rec["run"], rec["seed"], meta["config"])
    for key in ("samples", "success", "truly_in_tolerance", "person_in_tolerance", "worse_than_start",
                "person_failed_share"):
        assert again[key] == rec[key], key
    assert np.allclose(again["final_impedance"], rec["final_impedance"], rtol=1e-11, atol=0)
