"""One registry of tuning modes (`rlks_ros.modes`): every CLI choice, the tuner node's parameter
constraint and every experiment's method list come from it."""

from __future__ import annotations

import pytest

from rlks_ros import modes
from rlks_ros.app.cli import build_parser
from rlks_ros.experiments import cartpole, gridworld, prosthesis
from rlks_ros.modes import DOMAINS, MODES, names, resolve
from rlks_ros.nodes.tuner_params import NODE_MODES, TunerNodeConfig


def test_every_spec_is_consistent():
    for m in MODES.values():
        assert m.domains <= set(DOMAINS), m.name
        assert m.guard <= m.domains and m.check <= m.guard, m.name
        assert m.uses_knowledge or not (m.guard or m.query), m.name  # nothing to watch or ask


def test_experiment_method_lists_come_from_the_registry():
    named_only = ("naive8", "model-adapt")
    assert prosthesis.PROSTHESIS_METHODS == tuple(m for m in names("prosthesis") if m not in named_only)
    assert "naive8" in prosthesis.ALLOWED_METHODS  # a control, run when named
    assert prosthesis.ALLOWED_METHODS == tuple(names("prosthesis", guarded=True))
    assert cartpole.ALLOWED_METHODS == tuple(names("cartpole", guarded=True))
    assert cartpole.PAPER_METHODS == tuple(names("cartpole", paper=True))
    assert gridworld.METHODS_GRIDWORLD == tuple(names("gridworld", guarded=True, checked=True))
    for lst in (gridworld.DEFAULT_METHODS, gridworld.WRONG_METHODS, gridworld.KNOWLEDGE_METHODS,
                gridworld.SOURCE_FREE_METHODS):
        for name in lst:
            assert resolve(name, "gridworld").name == name


def test_the_node_and_the_cli_take_their_modes_from_the_registry():
    assert NODE_MODES == tuple(names("node"))
    constraint = TunerNodeConfig.__dataclass_fields__["mode"].metadata["descriptor"]["additional_constraints"]
    assert constraint == "one of: " + ", ".join(names("node"))
    session = next(a for a in build_parser()._subparsers._group_actions[0].choices["session"]._actions
                   if a.dest == "mode")
    assert list(session.choices) == names("node")


def test_a_name_resolves_once_and_bad_names_say_what_is_allowed():
    r = resolve("ks-init+guard", "prosthesis")
    assert r.spec is MODES["ks-init"] and r.guard and not r.check and r.name == "ks-init+guard"
    assert resolve("ks-init+check", "gridworld").check
    with pytest.raises(ValueError, match="not allowed in prosthesis: one of"):
        resolve("rlks-shuffled", "prosthesis")
    with pytest.raises(ValueError, match=r"\+guard goes with 'rlks' only in \['gridworld'\]"):
        resolve("rlks+guard", "prosthesis")
    with pytest.raises(ValueError, match="nowhere"):
        resolve("naive+guard")
    assert modes.PRODUCT_MODE in names("node")


def test_naive8_is_naive_with_the_ks_modes_eight_inputs():
    """The control for the ks-* modes' wider input: their learner (all eight errors in), no knowledge."""
    from rlks_ros.tuning.learner import TunerConfig, mode_config

    base = TunerConfig()
    n8, ks, naive = (mode_config(base, m) for m in ("naive8", "ks-init", "naive"))
    assert not MODES["naive8"].uses_knowledge and MODES["naive8"].use is modes.Use.NONE
    assert n8.full_state and n8.dhdp == ks.dhdp and n8.dhdp.state_dim == 8
    assert n8.alpha0 is None and n8.knowledge_use == "shaping" == base.knowledge_use
    assert not naive.full_state and naive.dhdp.state_dim == 2
    assert "naive8" in names("prosthesis") and "naive8" not in names("node")
