"""The knowledge server: answers, refusals, info, and knowledge fitted from a recorded bag."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand
from rlks_msgs.srv import GetKnowledgeInfo, QueryKnowledge
from test_ros_helpers import PRESCRIBED, synthetic_knowledge

from rlks_ros.bag import McapBagWriter
from rlks_ros.contract import FeatureSpec
from rlks_ros.core.knowledge import values_by_agent
from rlks_ros.knowledge.sources import knowledge_from_bag, levels_from_bag, transitions_from_bag
from rlks_ros.nodes.knowledge_server import KnowledgeServer, KnowledgeServerConfig
from rlks_ros.rosutil import fill_impedance


def call(spin, client, request):
    assert spin(client.service_is_ready, timeout=5.0)
    future = client.call_async(request)
    assert spin(future.done, timeout=5.0)
    return future.result()


def test_query_answers_unweighted_values_per_phase(ros_context, executor, spin):
    kn = synthetic_knowledge(1)
    server = KnowledgeServer(knowledge=kn, context=ros_context)
    client_node = Node("asker", context=ros_context)
    executor.add_node(server)
    executor.add_node(client_node)
    query = client_node.create_client(QueryKnowledge, "query_knowledge")
    info = client_node.create_client(GetKnowledgeInfo, "get_knowledge_info")

    rng = np.random.default_rng(0)
    states, actions = rng.uniform(-1, 1, (8, 2)), rng.uniform(-1, 1, (8, 3))
    phases = [0, 1, 2, 3] * 2
    req = QueryKnowledge.Request(batch=8, state_dim=2, action_dim=3, states=states.reshape(-1).tolist(),
                                 actions=actions.reshape(-1).tolist(), phases=phases)
    resp = call(spin, query, req)
    assert resp.success and resp.knowledge_version == kn.fingerprint()
    expected = np.array([kn.value_for(p, states[i:i + 1], actions[i:i + 1])[0] for i, p in enumerate(phases)])
    assert np.allclose(resp.values, expected, rtol=0, atol=1e-15)
    assert np.array_equal(resp.values, values_by_agent(kn, states, actions, np.array(phases)))
    assert np.allclose(resp.values, kn.value(states, actions))  # rows r % 4 = phase r % 4

    for bad, text in (
        ({"batch": 8, "state_dim": 3}, "state_dim"),
        ({"batch": 7}, "values for batch"),
        ({"phases": [0, 1, 2, 9] * 2}, "phase indices"),
        ({"phases": [0, 1]}, "phase indices for batch"),
        ({"batch": 0}, "batch"),
    ):
        r = QueryKnowledge.Request(batch=8, state_dim=2, action_dim=3, states=req.states,
                                   actions=req.actions, phases=phases)
        for k, v in bad.items():
            setattr(r, k, v)
        resp = call(spin, query, r)
        assert not resp.success and text in resp.message and len(resp.values) == 0

    i = call(spin, info, GetKnowledgeInfo.Request())
    assert i.available and i.knowledge_version == kn.fingerprint() and i.kind == "squared_next_state"
    assert (i.state_dim, i.action_dim, i.num_phases) == (2, 3, 4)


def write_source_bag(path, n=20, seed=0):
    """A recorded 'session' on a linear plant: x_{k+1} = A x_k + B u_k per phase."""
    limits = FeatureSpec()
    A = np.array([[0.7, 0.1], [0.0, 0.8]])
    B = np.array([[0.2, 0.0, -0.1], [0.0, 0.15, 0.05]])
    rng = np.random.default_rng(seed)
    scale = 0.05 * np.abs(PRESCRIBED)
    x = rng.uniform(-0.3, 0.3, (4, 2))
    p = PRESCRIBED.copy()
    with McapBagWriter(path) as w:
        for k in range(n):
            applied = ImpedanceCommand(cycle=k)
            fill_impedance(applied, p)
            w.write("/applied_impedance", applied)
            err = x * limits.failure_bounds
            f = GaitFeatures(cycle=k, peak_angle=[0.2] * 4, duration=[0.2] * 4,
                             peak_angle_error=err[:, 0].tolist(), duration_error=err[:, 1].tolist())
            w.write("/gait_features", f)
            u = rng.uniform(-1, 1, (4, 3))
            p = p + u * scale
            x = x @ A.T + u @ B.T
    return A, B


def test_knowledge_fitted_from_a_recorded_session(tmp_path, ros_context):
    path = tmp_path / "source.mcap"
    A, B = write_source_bag(path)
    kn = knowledge_from_bag(path)
    assert kn.meta["source"] == "bag" and kn.meta["transitions"] == 19
    for p in range(4):
        w = kn.sources[p].model.weights
        assert np.allclose(w[:, :2], A, atol=1e-6) and np.allclose(w[:, 2:5], B, atol=1e-6)
    server = KnowledgeServer(context=ros_context, parameter_overrides=[
        Parameter("source_bag", value=str(path)), Parameter("save_to", value=str(tmp_path / "k.npz"))])
    try:
        assert server.version == kn.fingerprint()
    finally:
        server.destroy_node()
    server = KnowledgeServer(KnowledgeServerConfig(knowledge_file=str(tmp_path / "k.npz")),
                             context=ros_context)
    try:
        assert server.version == kn.fingerprint()
        assert server.describe_parameter("knowledge_file").read_only
    finally:
        server.destroy_node()
    empty = KnowledgeServer(context=ros_context)  # no file, no bag: serves nothing, and says why
    try:
        assert empty.knowledge is None and "knowledge_file" in empty._error
        assert not hasattr(empty, "_build")  # it never simulates (no PyBullet in the server)
    finally:
        empty.destroy_node()
    coupled = knowledge_from_bag(path, coupled=True)  # on the levels: every cycle at its impedance
    E, A_off = levels_from_bag(path)
    assert coupled.meta["fit"] == "levels" and E.shape == (20, 4, 2) and not A_off[0].any()
    assert np.allclose(np.diff(A_off, axis=0), transitions_from_bag(path)[1], atol=1e-9)
    assert knowledge_from_bag(path, coupled=True, fit="steps").meta["fit"] == "steps"
    with pytest.raises(ValueError, match="fit = 'both' is not allowed"):
        knowledge_from_bag(path, coupled=True, fit="both")
    short = tmp_path / "short.mcap"
    write_source_bag(short, n=5)
    with pytest.raises(ValueError, match="at least 7"):
        knowledge_from_bag(short)


@pytest.fixture(scope="module")
def coupled_knowledge():
    from rlks_ros.app.knowledge import build_source_knowledge

    return build_source_knowledge(0.10, 30, 0, coupled=True)


def test_the_server_is_the_hub_a_coupled_mode_fetches_its_model_from(ros_context, executor, spin,
                                                                     coupled_knowledge):
    """The tuner's default (the product's mode) without a knowledge_file waits for the coupled F_s
    from the knowledge server, holding the cycles that come before it, then handles them with it."""
    from rlks_msgs.srv import GetKnowledge
    from test_ros_helpers import StubPlant

    from rlks_ros.modes import PRODUCT_MODE
    from rlks_ros.nodes.tuner import CycleState, Tuner, TunerNodeConfig
    from rlks_ros.rosutil import start_lifecycle

    tuner = start_lifecycle(Tuner(TunerNodeConfig(), context=ros_context))
    plant = StubPlant(ros_context)
    executor.add_node(tuner)
    executor.add_node(plant.node)
    assert tuner.cfg.mode == PRODUCT_MODE and tuner.loop is None
    plant.publish_applied()
    assert plant.exchange(spin, 0, timeout=1.0) is None  # no server yet: the cycle waits
    assert tuner.state is CycleState.WAITING_FOR_KNOWLEDGE
    assert "get_knowledge not available" in tuner.knowledge.coupled_problem
    server = KnowledgeServer(coupled=coupled_knowledge, context=ros_context)
    executor.add_node(server)
    assert spin(lambda: plant.command_for(0) is not None, timeout=5.0)  # the held cycle, handled
    assert tuner.knowledge_version == coupled_knowledge.fingerprint() and tuner.loop.model is not None
    assert plant.exchange(spin, 1) is not None
    # what the fetch answers: the coupled model, and a clear refusal for anything else
    asker = Node("asker", context=ros_context)
    executor.add_node(asker)
    fetch = asker.create_client(GetKnowledge, "get_knowledge")
    resp = call(spin, fetch, GetKnowledge.Request(which="coupled"))
    assert resp.available and resp.knowledge_version == coupled_knowledge.fingerprint() and len(resp.data)
    resp = call(spin, fetch, GetKnowledge.Request(which="policy"))
    assert not resp.available and "'coupled'" in resp.message and "'policy'" in resp.message
    resp = call(spin, fetch, GetKnowledge.Request())
    assert not resp.available and "knowledge_file" in resp.message  # no per-phase Q' here


def test_a_server_without_a_coupled_model_says_which_parameter_gives_one(ros_context, executor, spin):
    from rlks_msgs.srv import GetKnowledge

    server = KnowledgeServer(knowledge=synthetic_knowledge(1), context=ros_context)
    asker = Node("asker", context=ros_context)
    executor.add_node(server)
    executor.add_node(asker)
    fetch = asker.create_client(GetKnowledge, "get_knowledge")
    resp = call(spin, fetch, GetKnowledge.Request(which="coupled"))
    assert not resp.available and "coupled_file" in resp.message
    with pytest.raises(ValueError, match="no coupled source model"):
        KnowledgeServer(coupled=synthetic_knowledge(1), context=ros_context, node_name="wrong")


def test_the_server_serves_a_library_and_the_tuner_names_the_source_it_plans_with(ros_context, executor,
                                                                                  spin, coupled_knowledge):
    """A library of coupled F_s in the server's coupled slot: the tuner fetches it, plans with its
    first source, and every status names that source; a switch sets EVENT_SOURCE_SWITCH."""
    from dataclasses import replace

    from rlks_msgs.msg import TunerStatus
    from test_ros_helpers import StubPlant

    from rlks_ros.core.knowledge import KnowledgeLibrary, SquaredNextStateKnowledge
    from rlks_ros.nodes.tuner import Tuner, TunerNodeConfig
    from rlks_ros.nodes.tuner_params import status_msg
    from rlks_ros.rosutil import start_lifecycle
    from rlks_ros.tuning.loop import FeatureSample

    first = SquaredNextStateKnowledge(coupled_knowledge.model, meta={"name": "usual"})
    other = SquaredNextStateKnowledge(coupled_knowledge.model, meta={"name": "other"})
    library = KnowledgeLibrary([first, other])
    server = KnowledgeServer(coupled=library, context=ros_context)
    tuner = start_lifecycle(Tuner(TunerNodeConfig(), context=ros_context))
    plant = StubPlant(ros_context)
    for n in (server, tuner, plant.node):
        executor.add_node(n)
    plant.publish_applied()
    assert plant.exchange(spin, 0) is not None
    assert tuner.loop.library is not None and tuner.loop.library.names == ["usual", "other"]
    assert tuner.knowledge_version == library.fingerprint()
    status = plant.last_status(0)
    assert status.source == "usual" and not status.events & TunerStatus.EVENT_SOURCE_SWITCH
    skipped = tuner.loop.skip(FeatureSample(1, np.zeros((4, 2)), False, "", invalid="gap"))
    assert skipped.source == "usual"
    decision = replace(skipped, source="other", source_switched=True)
    st = status_msg(decision, knowledge=False, paused=False, awaiting=False, message="")
    assert st.source == "other" and st.events & TunerStatus.EVENT_SOURCE_SWITCH
    bad = KnowledgeLibrary([first, SquaredNextStateKnowledge(synthetic_knowledge(1).sources[0].model,
                                                             meta={"name": "per-phase"})])
    with pytest.raises(ValueError, match="library source 'per-phase'"):
        KnowledgeServer(coupled=bad, context=ros_context, node_name="bad_library")
    with pytest.raises(ValueError, match="serve it as the coupled knowledge"):
        KnowledgeServer(knowledge=library, context=ros_context, node_name="library_as_q")


def test_built_knowledge_is_kept_and_read_back_whole(tmp_path, monkeypatch):
    """`load_or_build` builds a source once per set of arguments and code: the second call reads
    back the same knowledge (fingerprint, and the model's held-out residuals, which a knowledge file
    does not carry); other arguments build again; a damaged entry is built again; an empty
    RLKS_CACHE_DIR keeps nothing."""
    from rlks_ros.app import knowledge as ak

    builds = []
    real = ak.build_source_knowledge

    def counting(*args, **kwargs):
        builds.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(ak, "build_source_knowledge", counting)
    monkeypatch.setenv(ak.CACHE_ENV, str(tmp_path / "cache"))
    first = ak.load_or_build("", 0.10, 20, 0, coupled=True, variability=1.0)
    again = ak.load_or_build("", 0.10, 20, 0, coupled=True, variability=1.0)
    assert len(builds) == 1 and again is not first and again.fingerprint() == first.fingerprint()
    assert again.model.heldout.allowance == first.model.heldout.allowance  # exactly
    assert np.array_equal(again.model.heldout.moment, first.model.heldout.moment)
    other = ak.load_or_build("", 0.10, 20, 1, coupled=True, variability=1.0)
    assert len(builds) == 2 and other.fingerprint() != first.fingerprint()
    entries = sorted((tmp_path / "cache").iterdir())
    assert len(entries) == 2 and all(p.suffix == ".pickle" for p in entries)
    for p in entries:
        p.write_bytes(p.read_bytes()[:20])  # cut short
    rebuilt = ak.load_or_build("", 0.10, 20, 0, coupled=True, variability=1.0)
    assert len(builds) == 3 and rebuilt.fingerprint() == first.fingerprint()
    monkeypatch.setenv(ak.CACHE_ENV, "")
    assert ak.cache_dir() is None
    ak.load_or_build("", 0.10, 20, 0, coupled=True, variability=1.0)
    assert len(builds) == 4 and len(list((tmp_path / "cache").iterdir())) == 2
