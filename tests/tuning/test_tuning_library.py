"""A knowledge library and its source selector (`tuning.library`), on toy linear plants (no simulator):
the selector's rule, the loop switching sources, the library file and `rlks knowledge build / list`."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_tuning_model import P, reversed_model, toy_plant, true_model

from rlks_ros.core.knowledge import KnowledgeLibrary, SquaredNextStateKnowledge, load_knowledge
from rlks_ros.tuning.learner import TunerConfig, mode_config
from rlks_ros.tuning.library import (
    SelectionConfig,
    SourceSelector,
    coupled_for_loop,
    library_models,
    source_name,
)
from rlks_ros.tuning.loop import LoopConfig, TuningLoop, run_tuning


def with_noise(model, var: float):
    model.prediction_variance = np.full(8, var)
    return model


def test_the_selector_switches_only_on_clear_evidence() -> None:
    """Exact: the scores are -2 log-likelihoods of the steps under each source (sum of r^2 / v +
    log v per feature). The selector keeps the first source until ``min_steps`` steps are scored
    and another source's score is lower by more than the margin; then it switches once."""
    wrong, right = with_noise(reversed_model(1.0), 1e-4), with_noise(true_model(), 1e-4)
    sel = SourceSelector({"wrong": wrong, "right": right})
    assert sel.name == "wrong" and sel.choose(0) is None  # nothing seen: the first source
    rng = np.random.default_rng(0)
    x = np.zeros(8)
    u = rng.uniform(-1, 1, 12)
    x_next = right.predict(x[None], u[None])[0]
    sel.observe_step(x, u, x_next, np.zeros(8))
    r = x_next - wrong.predict(x[None], u[None])[0]
    assert sel.score[0] == pytest.approx(np.sum(r**2 / 1e-4 + math.log(1e-4)), rel=1e-12)
    assert sel.score[1] == pytest.approx(8 * math.log(1e-4), rel=1e-12)
    assert sel.choose(1) is None  # one step: under min_steps
    sel.observe_step(x_next, u, right.predict(x_next[None], u[None])[0], np.zeros(8))
    switch = sel.choose(2)
    assert switch is not None and (switch.previous, switch.source, switch.steps) == ("wrong", "right", 2)
    assert sel.name == "right" and sel.model is right and sel.history == [switch]
    assert sel.choose(3) is None  # no new evidence: it stays
    # a non-finite observation is not scored
    sel.observe_step(x, np.full(12, np.nan), x, np.zeros(8))
    assert sel.steps == 2


def test_the_margin_holds_the_source_when_the_evidence_is_weak() -> None:
    """Two sources that differ by less than the noise: over 20 noisy steps the selector does not
    switch away from the first, whichever of the two the steps follow."""
    a, b = with_noise(true_model(), 0.05), with_noise(true_model(), 0.05)
    b.weights[:, 8:20] *= 1.02  # 2 % apart
    rng = np.random.default_rng(1)
    for truth in (a, b):
        sel = SourceSelector({"a": a, "b": b})
        x = np.zeros(8)
        for k in range(20):
            u = rng.uniform(-1, 1, 12)
            x_next = truth.predict(x[None], u[None])[0] + rng.normal(0, math.sqrt(0.05), 8)
            sel.observe_step(x, u, x_next, np.zeros(8))
            sel.choose(k)
            x = x_next
        assert sel.name == "a" and not sel.history


def test_own_noise_lets_a_noisier_source_explain_a_miss_away() -> None:
    """Why the default compares the sources on the first source's noise: with each source's own noise,
    a wrong source that fits its own subject badly (large prediction variance) wins over the right one
    on a large step; on the common noise the right one wins."""
    right = with_noise(true_model(), 1e-3)
    wrong = with_noise(reversed_model(1.0), 1.0)
    u = np.random.default_rng(2).uniform(-1, 1, 12)
    x_next = right.predict(np.zeros((1, 8)), u[None])[0]
    picks = {}
    for noise in ("own", "common"):
        sel = SourceSelector({"right": right, "wrong": wrong}, SelectionConfig(noise=noise, min_steps=1))
        sel.observe_step(np.zeros(8), u, x_next + 0.1, np.zeros(8))  # off by 0.1 for both
        picks[noise] = int(np.argmin(sel.score))
    assert picks == {"own": 1, "common": 0}
    with pytest.raises(ValueError, match="SelectionConfig.noise = 'mine'"):
        SelectionConfig(noise="mine")
    with pytest.raises(ValueError, match="SelectionConfig.margin"):
        SelectionConfig(margin=-1.0)


def test_the_loop_switches_to_the_source_that_explains_the_subject() -> None:
    """The model tuner starts on the library's first source (a wrong one, which does not converge
    within the budget alone), switches to the right one from the steps' outcomes and then tunes the
    subject; every decision names the source planned with, and the switch is flagged once."""
    cfg = LoopConfig(learner=mode_config(TunerConfig(), "model"))
    alone = TuningLoop(P, cfg, model=with_noise(reversed_model(1.0), 1e-4))
    plant = toy_plant(P * 1.1)
    alone.set_initial(P)
    assert not run_tuning(alone, plant, plant(P), max_cycles=40).success

    sel = SourceSelector({"wrong": with_noise(reversed_model(1.0), 1e-4),
                          "right": with_noise(true_model(), 1e-4)})
    loop = TuningLoop(P, cfg, library=sel)
    plant = toy_plant(P * 1.1)
    loop.set_initial(P)
    decisions = [loop.handle(plant(P))]
    while not decisions[-1].success and len(decisions) < 40:
        decisions.append(loop.handle(plant(decisions[-1].command)))
    assert decisions[-1].success and loop.tuner.model is sel.models[1]
    switched = [d for d in decisions if d.source_switched]
    assert len(switched) == 1 and switched[0].source == "right"
    assert "switched from wrong to right" in switched[0].message
    first = decisions.index(switched[0])
    assert {d.source for d in decisions[:first]} == {"wrong"}
    assert {d.source for d in decisions[first:]} == {"right"}
    with pytest.raises(ValueError, match="not both"):
        TuningLoop(P, cfg, model=true_model(), library=SourceSelector({"a": true_model()}))


def test_a_library_file_round_trips_and_names_its_sources(tmp_path) -> None:
    def source(name: str, model) -> SquaredNextStateKnowledge:
        return SquaredNextStateKnowledge(model, meta={"name": name, "source": "test"})

    lib = KnowledgeLibrary([source("a", true_model()), source("b", reversed_model(0.5))])
    back = load_knowledge(lib.save(tmp_path / "lib.npz"))
    assert isinstance(back, KnowledgeLibrary) and back.names == ["a", "b"]
    assert back.fingerprint() == lib.fingerprint()
    assert np.array_equal(library_models(back)["b"].B, reversed_model(0.5).B)
    assert set(coupled_for_loop(back)) == {"library"}
    assert coupled_for_loop(back)["library"].names == ["a", "b"]
    assert coupled_for_loop(back["a"])["model"] is not None
    assert source_name(back) == "" and source_name(back["b"]) == "b"
    with pytest.raises(ValueError, match="not one Q'"):
        lib.value(np.zeros((1, 8)), np.zeros((1, 12)))
    with pytest.raises(ValueError, match=r"named \['a', 'a'\]"):
        KnowledgeLibrary([source("a", true_model()), source("a", true_model())])
    with pytest.raises(KeyError, match="'c' is not in the library"):
        lib["c"]
    bad = KnowledgeLibrary([SquaredNextStateKnowledge(reversed_model(1.0).__class__(
        np.zeros((2, 6)), 2, 3), meta={"name": "small"})])
    with pytest.raises(ValueError, match="library source 'small'"):
        library_models(bad)


def test_knowledge_build_and_list_make_and_show_a_library(tmp_path, capsys) -> None:
    """`rlks knowledge build` adds simulated sources (a name given twice replaces that source in its
    place), `rlks knowledge list` shows them, the first marked; bad input names the field."""
    from rlks_ros.app.cli import main

    lib = tmp_path / "lib.npz"
    sim = ["--samples", "16", "--variability", "0"]
    assert main(["knowledge", "build", str(lib), "--weight", "0.1", *sim]) == 0
    assert main(["knowledge", "build", str(lib), "--weight", "0.12", "--samples", "14"]) == 2
    err = capsys.readouterr().err  # 3 of its 14 cycles in the box failed
    assert "samples = 14: 11 of the source's cycles in the box of starts did not fail" in err
    assert main(["knowledge", "build", str(lib), "--weight", "0.12", "--samples", "20"]) == 0
    assert main(["knowledge", "build", str(lib), "--weight", "0.1", "--samples", "15", *sim[2:]]) == 0
    kn = load_knowledge(lib)
    assert isinstance(kn, KnowledgeLibrary) and kn.names == ["0.1", "0.12"]
    assert kn["0.1"].meta["samples"] == 15
    capsys.readouterr()
    assert main(["knowledge", "list", str(lib)]) == 0
    out = capsys.readouterr().out
    assert "0* 0.1" in out and "1  0.12" in out and "body weight 0.12" in out
    assert main(["knowledge", "list", str(tmp_path / "none.npz")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["knowledge", "build", str(lib), "--variability", "9"]) == 2
    assert "--variability = 9.0" in capsys.readouterr().err
    # a source fitted to a recorded session, named by the bag's stem
    sample = Path(__file__).resolve().parents[2] / "bags" / "sample_session.mcap"
    assert main(["knowledge", "build", str(lib), "--bag", str(sample)]) == 0
    kn = load_knowledge(lib)
    assert kn.names == ["0.1", "0.12", "sample_session"] and kn["sample_session"].meta["source"] == "bag"
    assert main(["knowledge", "build", str(lib), "--bag", str(tmp_path / "none.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    single = tmp_path / "single.npz"
    kn["0.1"].save(single)
    assert main(["knowledge", "list", str(single)]) == 2
    assert "not a library" in capsys.readouterr().err
