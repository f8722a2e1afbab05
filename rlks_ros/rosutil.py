"""The ROS plumbing every node shares (the tuner's, the plant's, the recorder): the contract's
topic names and QoS as rclpy profiles, the discovery range, parameters from a dataclass, message
<-> array conversion, defensive decoding of raw CDR, and the ``main()`` pattern.

Names are relative, so ``--ros-args -r __ns:=/subject1`` moves a whole subject:

==================  ===========================  ==========================================
name                type                         QoS / direction
==================  ===========================  ==========================================
gait_features       rlks_msgs/GaitFeatures       reliable, transient_local, depth 1 (latched)
applied_impedance   rlks_msgs/ImpedanceCommand   reliable, transient_local, depth 1 (latched)
impedance_command   rlks_msgs/ImpedanceCommand   reliable, volatile, depth 10
tuner_status        rlks_msgs/TunerStatus        reliable, volatile, depth 10
query_knowledge     rlks_msgs/QueryKnowledge     service
get_knowledge_info  rlks_msgs/GetKnowledgeInfo   service
~/pause ~/resume    std_srvs/Trigger             private services of the tuner
~/reset ~/approve   std_srvs/Trigger             (``<ns>/tuner/pause``, ...; approve and
~/reject                                         reject in step mode)
==================  ===========================  ==========================================

The plant's two topics are latched (transient_local, last message kept): a tuner that starts
after the plant, or restarts, still receives the plant's latest cycle and its impedance and
carries on. A transient_local subscription matches only a transient_local publisher, so the tuner
subscribes to each of the two topics twice (`subscribe_device_topic`): transient_local, for the
latched message where the publisher offers it, and volatile, for a publisher with the rclpy
default QoS (reliable, volatile, depth 10). A message that arrives through both is handled once.
Either profile can be changed with the standard QoS-override parameters
(``qos_overrides./<ns>/gait_features.subscription_latched.durability`` and
``..._device.reliability``, ...).
"""

from __future__ import annotations

import dataclasses
import os
import threading
import types
import typing
from collections.abc import Callable
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.serialization import deserialize_message, serialize_message

from rlks_ros.contract import (
    APPLIED,
    COMMAND,
    DEVICE_SUBSCRIPTION,
    FEATURES,
    INFO,
    KNEE_LOAD,
    KNEE_PHASE,
    KNEE_STATE,
    KNEE_STREAM,
    LATCHED,
    LATCHED_SUBSCRIPTION,
    LATCHED_TOPICS,
    QUERY,
    STATUS,
    STREAM,
    TUNER_STREAM,
    QosSpec,
)
from rlks_ros.interrupts import deferred

__all__ = [
    "APPLIED", "COMMAND", "FEATURES", "STATUS", "QUERY", "INFO", "LATCHED_TOPICS",
    "LATCHED_QOS", "LATCHED_SUB_QOS", "DEVICE_SUB_QOS", "STREAM_QOS", "TUNER_STREAM_QOS",
    "subscribe_device_topic", "qos",
    "KNEE_STATE", "KNEE_LOAD", "KNEE_PHASE", "KNEE_STREAM_QOS", "stamp_ns",
    "DISCOVERY", "set_discovery",
    "param", "frange", "irange", "declare_config",
    "impedance_from_msg", "estimate_of", "fill_impedance", "decode", "spin_node", "ReleasingNode",
]

def qos(spec: QosSpec) -> QoSProfile:
    """The rclpy profile of a contract QoS (keep-last history)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
                      reliability=ReliabilityPolicy[spec.reliability.upper()],
                      durability=DurabilityPolicy[spec.durability.upper()])


LATCHED_QOS = qos(LATCHED)
LATCHED_SUB_QOS = qos(LATCHED_SUBSCRIPTION)
DEVICE_SUB_QOS = qos(DEVICE_SUBSCRIPTION)
STREAM_QOS = qos(STREAM)
TUNER_STREAM_QOS = qos(TUNER_STREAM)
KNEE_STREAM_QOS = qos(KNEE_STREAM)

DISCOVERY = {"localhost": "LOCALHOST", "subnet": "SUBNET"}
"""Discovery ranges of sessions and `rlks launch` -> ROS_AUTOMATIC_DISCOVERY_RANGE."""


def set_discovery(discovery: str) -> None:
    """Set the discovery range for the rclpy contexts initialised after this call (rcl reads
    ROS_AUTOMATIC_DISCOVERY_RANGE at init); ROS_STATIC_PEERS is cleared for 'localhost'."""
    if discovery not in DISCOVERY:
        raise ValueError(f"discovery = {discovery!r} is not allowed: one of {tuple(DISCOVERY)}")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = DISCOVERY[discovery]
    if discovery == "localhost":
        os.environ.pop("ROS_STATIC_PEERS", None)


def subscribe_device_topic(node: Node, msg_type: Any, topic: str,
                           callback: Callable[[bytes], None]) -> list[Any]:
    """Subscribe ``callback`` (raw CDR bytes) to a latched device topic with both profiles
    (module docstring); a message delivered through both subscriptions reaches it once. Returns
    the two subscriptions."""
    recent: list[bytes] = []

    def once(data: bytes) -> None:
        if data in recent:
            return
        recent.append(data)
        del recent[:-8]
        callback(data)

    return [node.create_subscription(msg_type, topic, once, qos, raw=True,
                                     qos_overriding_options=QoSOverridingOptions.with_default_policies(
                                         entity_id=entity))
            for qos, entity in ((LATCHED_SUB_QOS, "latched"), (DEVICE_SUB_QOS, "device"))]


# --------------------------------------------------------------------------------------------
# Parameters declared from a frozen dataclass


def param(doc: str, *, read_only: bool = True, **descriptor: Any) -> dict[str, Any]:
    """Field metadata: the parameter's description, read-only flag and descriptor fields
    (``floating_point_range=frange(...)``, ``integer_range=irange(...)``,
    ``additional_constraints=...``)."""
    return {"doc": doc, "read_only": read_only, "descriptor": descriptor}


def frange(lo: float, hi: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]


def irange(lo: int, hi: int) -> list[IntegerRange]:
    return [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]


def _field_kind(cfg: Any, f: dataclasses.Field) -> type:
    hints = typing.get_type_hints(type(cfg))
    hint = hints.get(f.name, type(getattr(cfg, f.name)))
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        return tuple[args[0]] if args else tuple[float]  # type: ignore[valid-type]
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0]
    return hint


_ARRAY_TYPES = {float: Parameter.Type.DOUBLE_ARRAY, int: Parameter.Type.INTEGER_ARRAY,
                str: Parameter.Type.STRING_ARRAY, bool: Parameter.Type.BOOL_ARRAY}


def declare_config(node: Node, cfg: Any) -> Any:
    """Declare one ROS parameter per field of the frozen dataclass ``cfg`` (its value the
    default, its metadata the descriptor) and return ``cfg`` with the values the node got
    (parameter overrides from ``--ros-args -p``/``--params-file`` win over the defaults).

    Tuples become arrays (an empty default declares the array type, so an override fills it).
    A float parameter given as an integer (``-p x:=1``) is rejected by rclpy: write ``1.0``.
    """
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        default = getattr(cfg, f.name)
        kind = _field_kind(cfg, f)
        meta = f.metadata or {"doc": f.name, "read_only": True, "descriptor": {}}
        descriptor = ParameterDescriptor(description=meta["doc"], read_only=meta["read_only"],
                                         **meta["descriptor"])
        if isinstance(default, tuple):
            elem = typing.get_args(kind)[0] if typing.get_args(kind) else float
            value: Any = [elem(v) for v in default] if default else _ARRAY_TYPES[elem]
        else:
            value = default
        try:
            node.declare_parameter(f.name, value, descriptor)
        except InvalidParameterTypeException as exc:
            raise ValueError(f"{node.get_name()}: parameter {f.name!r}: {exc} (a float needs a "
                             "decimal point, e.g. 1.0)") from exc
        got = node.get_parameter_or(f.name, None)
        v = got.value if got is not None else None
        if isinstance(default, tuple):
            v = tuple(v) if v is not None else ()
        values[f.name] = v
    return dataclasses.replace(cfg, **values)


# --------------------------------------------------------------------------------------------
# Messages


def impedance_from_msg(msg: Any) -> np.ndarray:
    """(4, 3) [K, B, theta_e] per phase from an ImpedanceCommand; ValueError on a wrong array
    length (possible when a sender had ROS_PYTHON_CHECK_FIELDS unset) or a non-finite value."""
    cols = []
    for name in ("stiffness", "damping", "equilibrium_angle"):
        arr = np.asarray(getattr(msg, name), dtype=np.float64).reshape(-1)
        if arr.size != 4:
            raise ValueError(f"{name} has {arr.size} values, not 4")
        cols.append(arr)
    imp = np.stack(cols, axis=1)
    if not np.all(np.isfinite(imp)):
        raise ValueError(f"non-finite impedance {imp.tolist()}")
    return imp


def estimate_of(st: Any) -> tuple[np.ndarray, np.ndarray, int] | None:
    """A status's mean-gait estimate (the person loop): mean errors and standard errors (4, 2) in
    deg and ms, and the cycles behind them; None when it carries none."""
    n = int(getattr(st, "estimate_cycles", 0))
    if n <= 0:
        return None
    scale = np.array([np.rad2deg(1.0), 1e3])
    mean = np.asarray(st.mean_error, dtype=float).reshape(4, 2) * scale
    return mean, np.asarray(st.mean_error_se, dtype=float).reshape(4, 2) * scale, n


def fill_impedance(msg: Any, impedance: np.ndarray) -> Any:
    """Write a (4, 3) impedance into an ImpedanceCommand's three arrays; returns ``msg``."""
    imp = np.asarray(impedance, dtype=np.float64).reshape(4, 3)
    msg.stiffness = [float(v) for v in imp[:, 0]]
    msg.damping = [float(v) for v in imp[:, 1]]
    msg.equilibrium_angle = [float(v) for v in imp[:, 2]]
    return msg


def stamp_ns(stamp: Any) -> int:
    """A builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def decode(data: bytes, cls: type, sized: bool = True) -> Any:
    """Deserialize CDR ``data`` into ``cls``; ValueError (with the reason) for data that does not
    decode, or (``sized``: a message of fixed-size arrays) whose size differs from the decoded
    message's by 4 bytes or more (extra or missing array elements shift the fields behind them;
    fixed-size arrays carry no length). Messages of sequences (sensor_msgs/JointState) carry their
    lengths, and their padding differs between writers: ``sized`` False."""

    try:
        msg = deserialize_message(data, cls)
    except Exception as exc:  # RMWError: truncated or malformed CDR
        raise ValueError(f"undecodable {cls.__name__} ({len(data)} bytes): {exc}") from None
    if not sized:
        return msg
    try:
        size = len(serialize_message(msg))
    except Exception as exc:  # fields that cannot serialize back (cannot happen for valid CDR)
        raise ValueError(f"malformed {cls.__name__}: {exc}") from None
    if abs(size - len(data)) >= 4:
        raise ValueError(f"{cls.__name__} of {len(data)} bytes where its fields take {size}: "
                         "wrong array length or trailing data")
    return msg


# --------------------------------------------------------------------------------------------
# lifecycle nodes and main()


class ReleasingNode(LifecycleNode):
    """A lifecycle node that gives back what ``on_configure`` made (entities, a plant, a port) in
    one place, `_release`, on both ways out of being configured: cleanup and shutdown."""

    def _release(self) -> None:
        """Destroy what ``on_configure`` created; a no-op when not configured."""
        raise NotImplementedError

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_shutdown(state)


def start_lifecycle(node: Any) -> Any:
    """Configure and activate a lifecycle node; returns it (RuntimeError when a transition failed:
    its log says why)."""
    for name, trigger in (("configure", node.trigger_configure), ("activate", node.trigger_activate)):
        if trigger() != TransitionCallbackReturn.SUCCESS:
            raise RuntimeError(f"{node.get_name()}: {name} failed (see its log)")
    return node


def spin_node(factory: Callable[[], Node], args: list[str] | None = None,
              main_loop: Callable[[Any], None] | None = None) -> None:
    """The ros2/demos (jazzy) ``main()``: init, build the node, spin, and on Ctrl-C or an external
    shutdown destroy the node and try_shutdown. The node takes ``--ros-args`` (``-p``,
    ``--params-file``, ``-r __ns:=/subject1``). A lifecycle node whose ``autostart`` parameter is
    true is configured and activated first. With ``main_loop`` the executor spins in a thread of its
    own and ``main_loop(node)`` runs in the main thread (a device's control loop, which may handle
    the signals itself); the node ends when it returns."""

    node = executor = spinner = None
    try:
        with deferred():  # an interrupt while these are built is raised once they are
            rclpy.init(args=args)
            executor = SingleThreadedExecutor()
            node = factory()
            if getattr(getattr(node, "cfg", None), "autostart", False):
                start_lifecycle(node)
            executor.add_node(node)
        if main_loop is None:
            executor.spin()
        else:
            spinner = threading.Thread(target=executor.spin, name=f"{node.get_name()}-executor")
            spinner.start()
            main_loop(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # a signal shut the context down while the node was being built: what failed then
        # (a timer or client on the invalid context) is the shutdown itself, not an error
    finally:
        if executor is not None:
            executor.shutdown()
        if spinner is not None:
            spinner.join()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
