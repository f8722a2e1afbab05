"""A whole in-process session (one executor), what it records, replay (--fast, --retune), step
mode from an operator function, and two subjects kept apart by namespaces."""

from __future__ import annotations

import io
from contextlib import redirect_stdout

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rlks_msgs.msg import GaitFeatures, TunerStatus
from test_ros_helpers import domain_id, synthetic_knowledge

from rlks_ros import bag
from rlks_ros.app.cli import main as rlks_main
from rlks_ros.app.replay import read_metadata, replay, retune
from rlks_ros.app.session import SESSION_TOPICS, SessionConfig, bag_path, run_session
from rlks_ros.contract import prescribed_impedance
from rlks_ros.modes import PRODUCT_MODE
from rlks_ros.nodes.knowledge_server import KnowledgeServer
from rlks_ros.nodes.tuner import Tuner, TunerNodeConfig
from rlks_ros.rosutil import STATUS, STREAM_QOS, impedance_from_msg, start_lifecycle
from rlks_ros.tuning.safety import SafetyEnvelope
from sim_nodes.gait_node import GaitSim, GaitSimConfig

CYCLES = 15


@pytest.fixture(scope="module")
def knowledge_file(tmp_path_factory):
    return synthetic_knowledge(2).save(tmp_path_factory.mktemp("kn") / "synthetic.npz")


@pytest.fixture(scope="module")
def session_bag(tmp_path_factory, knowledge_file):
    """One recorded session for the tests below (its own context, as `rlks session` runs)."""
    path = tmp_path_factory.mktemp("session") / "s.mcap"
    out = io.StringIO()
    result = run_session(SessionConfig(mode="rlks", cycles=CYCLES, knowledge=str(knowledge_file),
                                       bag=str(path), stop_on_success=False, seed=1),
                         domain_id=domain_id(), out=out.write)
    return path, result, out.getvalue()


def test_session_runs_end_to_end_and_records_every_topic(session_bag, knowledge_file):
    path, result, text = session_bag
    assert result.cycles == CYCLES and result.bag == path
    assert "session ended" in text and str(path) in text and "final errors" in text
    summary = bag.info(path)
    assert summary["complete"]
    counts = {t["topic"]: t["message_count"] for t in summary["topics"]}
    for name, _ in SESSION_TOPICS:
        assert counts[f"/{name}"] >= CYCLES, counts
    meta = read_metadata(path)
    assert "rlks_session" in meta and "knowledge.npz" in bag.read_attachments(path)
    version = synthetic_knowledge(2).fingerprint()
    assert meta["rlks_session"]["knowledge_version"] == version == result.knowledge_version

    # every command obeys the safety envelope (bounds, and 10 % of |prescribed| per cycle)
    envelope = SafetyEnvelope(prescribed_impedance())
    applied = [impedance_from_msg(m.message) for m in bag.read_messages(path, "/applied_impedance")]
    commands = [impedance_from_msg(m.message) for m in bag.read_messages(path, "/impedance_command")]
    previous = applied[0]
    for cmd in commands:
        assert envelope.contains(cmd)
        assert np.all(np.abs(cmd - previous) <= envelope.max_delta * (1 + 1e-12))
        previous = cmd
    # the plant applied what was commanded, one cycle later
    for k, cmd in enumerate(commands[: len(applied) - 1]):
        assert np.array_equal(applied[k + 1], cmd)

    statuses = [m.message for m in bag.read_messages(path, "/tuner_status")]
    used = [s for s in statuses if s.knowledge_available]
    assert used and result.knowledge_cycles == len([s for s in statuses[:CYCLES] if s.knowledge_available])
    assert all(0.0 < s.alpha <= 0.8 for s in used)
    assert all(s.alpha == 0.0 for s in statuses if not s.knowledge_available)
    assert [s.cycle for s in statuses[:CYCLES]] == list(range(CYCLES))


def test_retune_reproduces_the_commands_exactly(session_bag):
    path, _, _ = session_bag
    report = retune(path)
    assert report.identical, report.format()
    assert report.cycles >= CYCLES and report.max_abs_diff == 0.0 and report.knowledge_cycles > 0
    out = io.StringIO()
    with redirect_stdout(out):
        assert rlks_main(["replay", str(path), "--retune"]) == 0
    assert "IDENTICAL" in out.getvalue()


def test_bag_info_cli(session_bag):
    path, _, _ = session_bag
    out = io.StringIO()
    with redirect_stdout(out):
        assert rlks_main(["bag", "info", str(path)]) == 0
    text = out.getvalue()
    assert "/gait_features" in text and "rlks_msgs/msg/TunerStatus" in text and "Duration:" in text


def test_every_session_leaves_a_picture_and_bag_plot_draws_one(session_bag, tmp_path):
    """The session's PNG beside its bag, and `rlks bag plot` on the same bag: one panel row per
    error and impedance parameter, the series read from the bag."""
    from rlks_ros.app.session_plot import plot_session, read_trace

    path, result, text = session_bag
    assert result.picture == path.with_suffix(".png") and result.picture.stat().st_size > 10_000
    assert f"picture: {result.picture}" in text
    trace = read_trace(path)
    assert trace.cycles == list(range(CYCLES)) and len(trace.commands) == CYCLES
    assert trace.initial is not None and trace.initial.shape == (4, 3)
    assert all(c.shape == (4, 3) and np.all(np.isfinite(c)) for c in trace.commands)
    out = tmp_path / "again.png"
    with redirect_stdout(io.StringIO()):
        assert rlks_main(["bag", "plot", str(path), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    empty = tmp_path / "empty.mcap"
    with bag.McapBagWriter(empty, flush_period=None):
        pass
    with pytest.raises(ValueError, match="no gait_features"):
        plot_session(empty)


def test_replay_republishes_on_the_recorded_topics(session_bag, ros_context, executor, spin):
    path, _, _ = session_bag
    listener = Node("replay_listener", context=ros_context)
    got: dict[str, int] = {}
    qos = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
    for name, cls in (("/gait_features", GaitFeatures), ("/tuner_status", TunerStatus)):
        listener.create_subscription(cls, name, lambda m, n=name: got.__setitem__(n, got.get(n, 0) + 1), qos)
    executor.add_node(listener)
    n = replay(path, fast=True, context=ros_context, discovery_wait=0.1)
    assert n == bag.info(path)["message_count"]
    counts = {t["topic"]: t["message_count"] for t in bag.info(path)["topics"]}
    assert spin(lambda: got.get("/gait_features") == counts["/gait_features"]
                and got.get("/tuner_status") == counts["/tuner_status"], timeout=5.0), got


def test_step_mode_with_an_operator(tmp_path, knowledge_file):
    answers = []

    def operator(prompt: str) -> bool:
        answers.append(prompt)
        return len(answers) % 3 != 0  # reject every third command

    path = tmp_path / "step.mcap"
    out = io.StringIO()
    result = run_session(SessionConfig(mode="rlks", cycles=7, knowledge=str(knowledge_file), bag=str(path),
                                       step=True,
                                       stop_on_success=False), domain_id=domain_id(), approver=operator,
                         out=out.write)
    assert result.cycles == 7 and len(answers) >= 7
    # 7 cycles of a person are too few for success: the summary says where to leave the device
    assert not result.success and result.leave_impedance is not None
    assert "leave the device at the one it started at" in out.getvalue()
    assert "awaiting approval" in answers[0] and "K=[" in answers[0]
    statuses = [m.message for m in bag.read_messages(path, "/tuner_status")]
    assert any(s.awaiting_approval for s in statuses)
    assert any(s.events & s.EVENT_REJECTED for s in statuses)
    assert any(s.events & s.EVENT_APPROVED for s in statuses)
    report = retune(path)
    assert report.identical, report.format()


def test_two_subjects_in_namespaces_stay_apart(ros_context, executor, spin):
    kn = synthetic_knowledge(3)
    seen: dict[str, list[TunerStatus]] = {"/s1": [], "/s2": []}
    weights = {"/s1": 0.07, "/s2": 0.12}
    features: dict[str, set[float]] = {"/s1": set(), "/s2": set()}
    watcher = Node("watcher", context=ros_context)
    gaits = {}
    for ns, bw in weights.items():
        executor.add_node(KnowledgeServer(knowledge=kn, context=ros_context, namespace=ns))
        tuner_cfg = TunerNodeConfig(mode="rlks", person=False, alpha0=0.8)
        executor.add_node(start_lifecycle(Tuner(tuner_cfg, context=ros_context, namespace=ns)))
        gaits[ns] = start_lifecycle(GaitSim(GaitSimConfig(body_weight=bw, seed=int(bw * 100)),
                                            context=ros_context, namespace=ns))
        executor.add_node(gaits[ns])
        watcher.create_subscription(TunerStatus, f"{ns}/{STATUS}", seen[ns].append, STREAM_QOS)
        watcher.create_subscription(GaitFeatures, f"{ns}/gait_features",
                                    lambda m, ns=ns: features[ns].add(round(m.body_weight, 3)), STREAM_QOS)
    root: list[TunerStatus] = []
    watcher.create_subscription(TunerStatus, f"/{STATUS}", root.append, STREAM_QOS)
    executor.add_node(watcher)
    assert spin(lambda: len(seen["/s1"]) >= 5 and len(seen["/s2"]) >= 5, timeout=15.0)
    assert features == {"/s1": {0.07}, "/s2": {0.12}}
    assert not root
    for ns in seen:
        cycles = [s.cycle for s in seen[ns]]
        assert cycles == list(range(len(cycles)))  # each tuner answers only its own plant
        assert gaits[ns].cycle >= len(cycles) - 1
    assert any(s.knowledge_available for s in seen["/s1"]) and any(s.knowledge_available for s in seen["/s2"])


def test_bag_names():
    assert bag_path("run1").as_posix() == "bags/run1.mcap"
    assert bag_path("out/x").as_posix() == "out/x.mcap"
    assert bag_path("y.mcap").as_posix() == "y.mcap"
    assert bag_path("").name.startswith("session_")


def test_the_embedded_default_session_keeps_its_contract(tmp_path):
    """`make run`: the default session (a subject whose strides vary typically, the person loop, the
    coupled F_s from 200 varying cycles of the 0.10 source subject, target 0.08, the product's mode,
    seed 0) leaves a readable bag whose statuses carry the estimate, and a retune of it sends the
    same commands. Whether this one draw of strides succeeds is a sample of the product's success
    rate, which the `prosthesis_person` study measures over 50 runs; so either outcome keeps its
    own contract here: a success is declared by the mean gait (its estimate at the end inside every
    tolerance with its margin) within the 200 cycles; a session without one walks all 200 cycles
    and says to leave the device at the impedance it started at (the first command it applied)."""
    path = tmp_path / "default.mcap"
    out = io.StringIO()
    result = run_session(SessionConfig(bag=str(path)), domain_id=domain_id(), out=out.write)
    text = out.getvalue()
    assert result.mode == PRODUCT_MODE and f"mode {PRODUCT_MODE}" in text
    report = retune(path)
    assert report.identical, report.format()
    mean, se, n = result.final_estimate
    assert "mean gait over the last" in text and "mean gait over at least" in result.success_rule
    assert result.knowledge_version  # the coupled F_s is in the tuner (every model command), not queried
    summary = bag.info(path)
    counts = {t["topic"]: t["message_count"] for t in summary["topics"]}
    assert counts["/gait_features"] >= result.cycles
    statuses = [m.message for m in bag.read_messages(path, "/tuner_status")]
    assert all(s.estimate_cycles >= 1 for s in statuses if not s.events & s.EVENT_FAILURE)
    assert result.picture is not None and result.picture.stat().st_size > 0
    if result.success:
        assert "success after" in text
        assert result.cycles_to_success is not None and result.cycles_to_success <= 200
        tol = np.array([1.0, 20.0])  # deg, ms
        assert n >= 3 and np.all(np.abs(mean) + 1.6 * se < tol), (mean, se)
        assert result.leave_impedance is None
    else:
        assert result.cycles == 200 and "no success within the run" in text, text[-2000:]
        first = next(bag.read_messages(path, "/applied_impedance")).message
        assert result.leave_impedance is not None
        np.testing.assert_array_equal(result.leave_impedance, impedance_from_msg(first))  # exactly
        assert "leave the device at the one it started at" in text


def test_the_progress_shows_the_estimated_mean_gait_with_its_uncertainty():
    """A status with an estimate: the progress line and the rich table give each phase's estimated
    mean error +- SE in deg and ms (exactly the status's values, rounded); without one, the stride's."""
    from rich.console import Console

    from rlks_ros.app.session.monitor import _progress_line, _progress_table
    from rlks_ros.rosutil import estimate_of

    st = TunerStatus(cycle=12, trial=1, estimate_cycles=4)
    st.mean_error = [np.radians(0.5), 0.004, np.radians(-1.25), -0.010, 0.0, 0.0, 0.0, 0.0]
    st.mean_error_se = [np.radians(0.25), 0.002, np.radians(0.5), 0.005, 0.01, 0.001, 0.01, 0.001]
    feats = GaitFeatures(cycle=12)
    mean, se, n = estimate_of(st)
    assert n == 4 and np.allclose(mean[:2], [[0.5, 4.0], [-1.25, -10.0]]) and np.allclose(se[1], [0.5, 5.0])
    line = _progress_line(st, feats)
    assert "mean of  4" in line and "+0.5+-0.2" in line and "-10+-5" in line
    console = Console(width=200, record=True)
    console.print(_progress_table(st, feats, SessionConfig()))
    text = console.export_text()
    assert "mean peak error +- SE" in text and "-1.25 +- 0.50" in text
    assert estimate_of(TunerStatus()) is None and "mean of" not in _progress_line(TunerStatus(), feats)


@pytest.mark.serial  # a command later than the plant's wait changes the run: not beside other tests
def test_a_stream_session_sends_the_commands_of_a_features_session(tmp_path):
    """`rlks session --stream` at variability 0: the gait sim streams the knee's joint state and
    load, the gait-cycle node makes the features, and the tuner sends the commands of the session
    fed the simulator's own features. Not bit for bit: the stream's first cycles pass while the
    phase rules get in step, so the tuner's first cycle is the plant's third (a periodic walker's
    cycles at one impedance differ in their transient); measured 0.17 % at most, held to 1 %. On a
    machine too busy to keep up with the stream, a command can come after the plant walked on
    (`SessionResult.walked_on` beyond the first cycles): the commands are compared up to there."""
    from rlks_ros.app.knowledge import load_or_build

    knowledge = load_or_build("", 0.10, 50, 0, coupled=True)
    results, commands = {}, {}
    for stream in (False, True):
        path = tmp_path / f"{'stream' if stream else 'features'}.mcap"
        cfg = SessionConfig(mode="model", variability=0.0, cycles=30, bag=str(path), stream=stream,
                            picture=False)
        results[stream] = run_session(cfg, domain_id=domain_id(), knowledge=knowledge,
                                      out=io.StringIO().write)
        commands[stream] = [impedance_from_msg(m.message)
                            for m in bag.read_messages(path, "/impedance_command")]
    assert results[False].success and results[True].success
    walked_on = results[True].walked_on
    sync = next((k for k, c in enumerate(walked_on) if c != k + 1), len(walked_on))  # the first cycles
    assert 1 <= sync <= 3, walked_on
    n = results[True].cycles_to_success
    if len(walked_on) > sync:  # a late command: the plant walked on, and from there the runs differ
        n = walked_on[sync] - sync - 1
    else:
        assert n == results[False].cycles_to_success
    assert n >= 5 and min(map(len, commands.values())) >= n, (n, walked_on)
    for a, b in zip(commands[True][:n], commands[False][:n], strict=True):
        assert np.all(np.abs(a - b) <= 0.01 * np.abs(b)), (a, b)
    counts = {t["topic"]: t["message_count"] for t in bag.info(tmp_path / "stream.mcap")["topics"]}
    assert counts["/knee_state"] >= 400 * n and counts["/knee_load"] >= 400 * n
    assert counts["/gait_features"] >= n


def test_a_stream_session_ends_when_the_plant_has_walked_its_budget(tmp_path):
    """A stream session whose plant walks cycles without a command (here the first one or two,
    while the gait-cycle node's phase rules get in step; on a machine too busy for the stream, any)
    ends once the plant has walked its budget, after the grace for the last statuses, instead of
    waiting for handled cycles that cannot come."""
    import time

    from rlks_ros.app.knowledge import load_or_build
    from rlks_ros.app.session.run import SPENT_GRACE_S

    knowledge = load_or_build("", 0.10, 50, 0, coupled=True)
    out = io.StringIO()
    t0 = time.monotonic()
    result = run_session(SessionConfig(mode="model", variability=0.0, cycles=2, stream=True,
                                       bag=str(tmp_path / "s.mcap"), picture=False),
                         domain_id=domain_id(), knowledge=knowledge, out=out.write, max_wall_s=120.0)
    assert result.walked_on and result.walked_on[0] == 1, result.walked_on
    assert result.cycles < 2 and not result.success
    assert "the plant walked its budget of 2 cycles" in out.getvalue(), out.getvalue()[-1500:]
    assert time.monotonic() - t0 < 60.0 + SPENT_GRACE_S
    assert bag.info(tmp_path / "s.mcap")["complete"]


def test_a_session_on_a_knowledge_library_records_the_source_and_retunes(tmp_path):
    """`rlks session --knowledge LIB.npz` (a library of `rlks knowledge build`): the server serves it,
    the tuner plans with its first source, every status names the source planned with, and a retune
    of the bag (the library embedded) sends the same commands."""
    from rlks_ros.app.knowledge import add_to_library, library_source

    lib = tmp_path / "lib.npz"
    for w in (0.1, 0.12):
        add_to_library(lib, library_source("", w, samples=20, variability=0.0))
    path = tmp_path / "lib.mcap"
    out = io.StringIO()
    result = run_session(SessionConfig(cycles=8, knowledge=str(lib), bag=str(path), stop_on_success=False),
                         domain_id=domain_id(), out=out.write)
    assert result.cycles == 8, out.getvalue()[-2000:]
    statuses = [m.message for m in bag.read_messages(path, "/tuner_status")]
    assert len(statuses) == 8 and statuses[0].source == "0.1"
    switched = [s.cycle for s in statuses if s.events & TunerStatus.EVENT_SOURCE_SWITCH]
    assert {s.source for s in statuses} <= {"0.1", "0.12"} and len(switched) <= 1
    assert result.sources[0] == (0, "0.1") and len(result.sources) == 1 + len(switched)
    assert "source planned with: 0.1 from cycle 0" in out.getvalue()
    report = retune(path)
    assert report.identical, report.format()
