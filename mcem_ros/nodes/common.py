"""Plumbing shared by the nodes: QoS profiles, parameter declaration with ranges, main()."""
from __future__ import annotations

import argparse
import dataclasses
import difflib
import math
import os
import signal
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any, Protocol

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    QoSDurabilityPolicy,
    QoSHistoryPolicy,
    QoSLivelinessPolicy,
    QoSProfile,
    QoSReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from mcem_ros.control.contract import Qos, incompatible_qos_line
from mcem_ros.control.preflight import DriverGraph, Endpoint
from mcem_ros.control.source import UNKNOWN, gid_bytes
from mcem_ros.core.params import LIST_TYPES, Field, quote_mapping_overrides
from mcem_ros.core.runscope import RunScope
from mcem_ros.nodes.security import check_security, security_error

#: commands, rewards, events: reliable, modest depth
QOS_RELIABLE = QoSProfile(depth=50, reliability=QoSReliabilityPolicy.RELIABLE,
                          history=QoSHistoryPolicy.KEEP_LAST)
#: steps must never be lost while the learner is busy with an update
QOS_STEPS = QoSProfile(depth=5000, reliability=QoSReliabilityPolicy.RELIABLE,
                       history=QoSHistoryPolicy.KEEP_LAST)
#: how steps, rewards, episode events and the learner's assignment log are *published*: also
#: transient local (the publisher keeps its last 5000), so that a transient-local subscriber
#: such as the recorder's `assignments` gets what was published before it matched; volatile
#: subscribers (the learner, any user's node) are compatible and get no backlog
QOS_STEPS_OUT = QoSProfile(depth=5000, reliability=QoSReliabilityPolicy.RELIABLE,
                           durability=QoSDurabilityPolicy.TRANSIENT_LOCAL,
                           history=QoSHistoryPolicy.KEEP_LAST)
#: policy and estop: the latest value reaches late joiners
QOS_LATCHED = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL,
                         history=QoSHistoryPolicy.KEEP_LAST)
#: the controller's `policy` subscription: transient_local like the publisher, but deep enough
#: that an assignment is not overwritten by another publisher's on the same topic before it is
#: taken (history is per topic, not per publisher)
QOS_ASSIGNMENTS = QoSProfile(depth=20, reliability=QoSReliabilityPolicy.RELIABLE,
                             durability=QoSDurabilityPolicy.TRANSIENT_LOCAL,
                             history=QoSHistoryPolicy.KEEP_LAST)
#: stats: every iteration reaches late joiners too
QOS_HISTORY = QoSProfile(depth=1000, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL,
                         history=QoSHistoryPolicy.KEEP_LAST)
#: state: reliable by default (lockstep needs every state; the reward node and the recorder
#: are off the control loop's critical path and must not lose states when they lag)
QOS_STATE = QoSProfile(depth=1000, reliability=QoSReliabilityPolicy.RELIABLE,
                       history=QoSHistoryPolicy.KEEP_LAST)


#: the QoS kinds of a `state` subscription (:func:`state_qos`)
STATE_QOS = ("reliable", "sensor_data")


def state_qos(kind: str) -> QoSProfile:
    """QoS of a `state` subscription: 'reliable' or 'sensor_data' (best effort, any publisher)."""
    if kind == "reliable":
        return QOS_STATE
    if kind == "sensor_data":
        return qos_profile_sensor_data
    raise ValueError(f"parameter 'state_qos' = {kind!r}, allowed: 'reliable', 'sensor_data'")


class ParameterError(ValueError):
    """A parameter outside its allowed range; the message names both."""


def declare(node: Node, name: str, default: Any, description: str, *, lo: float | None = None,
            hi: float | None = None, choices: Sequence[str] | None = None,
            read_only: bool = False) -> Any:
    """Declare a parameter with a descriptor (and range), validate it, return its value."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if choices:
        desc.additional_constraints = "one of: " + ", ".join(choices)
    if isinstance(default, bool) or lo is None and hi is None:
        pass
    elif isinstance(default, int):
        desc.integer_range = [IntegerRange(from_value=int(lo if lo is not None else -2**62),
                                           to_value=int(hi if hi is not None else 2**62), step=0)]
    elif isinstance(default, float):
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(lo if lo is not None else -math.inf),
            to_value=float(hi if hi is not None else math.inf), step=0.0)]
    _widen_override(node, name, default)
    try:
        value = node.declare_parameter(name, default, desc).value
    except Exception as exc:  # rclpy raises several types for bad overrides
        given = node._parameter_overrides.get(name)
        if given is not None and (lo is not None or hi is not None) and \
                type(given.value) is type(default):
            check(node.get_name(), name, given.value, lo=lo, hi=hi)  # the range, in one line
        what = (f" = {given.value!r}: expected {kind_of(default)}"
                if given is not None else f": {' '.join(str(exc).split())}")
        raise ParameterError(f"{node.get_name()}: parameter '{name}'{what}"
                             f"{_range_text(lo, hi, choices)}") from exc
    check(node.get_name(), name, value, lo=lo, hi=hi, choices=choices)
    return value


def kind_of(default: Any) -> str:
    """What a parameter of this default (or declared type) takes, for a person: 'a number',
    'a list of numbers', ..."""
    T = Parameter.Type
    if isinstance(default, T):
        return {T.DOUBLE_ARRAY: "a list of numbers", T.INTEGER_ARRAY: "a list of integers",
                T.STRING_ARRAY: "a list of strings", T.BOOL_ARRAY: "a list of true/false",
                T.DOUBLE: "a number", T.INTEGER: "an integer", T.STRING: "a string",
                T.BOOL: "true or false"}.get(default, "a value of its type")
    if isinstance(default, list):
        inner = default[0] if default else ""
        return "a list of " + {bool: "true/false", int: "integers", float: "numbers"}.get(type(inner), "strings")
    return {bool: "true or false", int: "an integer", float: "a number"}.get(type(default), "a string")


def _widen_override(node: Node, name: str, default: Any) -> None:
    """An integer (array) given where a double (array) is declared is taken as that double."""
    over = node._parameter_overrides.get(name)
    if over is None or isinstance(default, bool):
        return
    if isinstance(default, float) and over.type_ == Parameter.Type.INTEGER:
        node._parameter_overrides[name] = Parameter(name, value=float(over.value))
    elif ((default is Parameter.Type.DOUBLE_ARRAY or
           (isinstance(default, list) and default and isinstance(default[0], float)))
          and over.type_ == Parameter.Type.INTEGER_ARRAY):
        node._parameter_overrides[name] = Parameter(name, value=[float(v) for v in over.value])


#: the typed ROS array of an empty default of each list type
_EMPTY_ARRAY = {"float_list": Parameter.Type.DOUBLE_ARRAY, "int_list": Parameter.Type.INTEGER_ARRAY,
                "str_list": Parameter.Type.STRING_ARRAY}


class Params(Mapping[str, Any]):
    """The checked values of a :data:`mcem_ros.core.params.Table`, frozen: ``p.rate_hz``,
    ``p["reward.expression"]`` (a dotted name, as ROS YAML nesting makes it), ``p.as_dict()``."""

    __slots__ = ("_values",)

    def __init__(self, values: Mapping[str, Any]) -> None:
        object.__setattr__(self, "_values", dict(values))

    def __getattr__(self, name: str) -> Any:
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"Params are frozen: {name}")

    def __getitem__(self, name: str) -> Any:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        return f"Params({self._values!r})"

    def as_dict(self) -> dict[str, Any]:
        return dict(self._values)


def declare_fields(node: Node, table: Iterable[Field], defaults: Mapping[str, Any] | None = None,
                   read_only: bool = False, context: Mapping[str, Any] | None = None) -> Params:
    """Declare every row of ``table`` as a parameter of ``node`` (descriptor with its range or
    choices; ``defaults`` replace the rows' defaults; ``read_only`` makes them all read-only),
    check each value with its row (one line naming the parameter and its allowed range) and
    return them as :class:`Params`. A callable default gets ``context`` and the values of the
    rows before it."""
    over = dict(defaults or {})
    seen: dict[str, Any] = dict(context or {})
    out: dict[str, Any] = {}
    for f in table:
        default = over[f.name] if f.name in over else f.default_for(seen)
        value = declare(node, f.name, _ros_default(f, default), f.description, lo=f.lo, hi=f.hi,
                        choices=f.choices or None, read_only=read_only or f.read_only)
        value = [] if value is None else value
        try:
            value = f.check(list(value) if f.type in LIST_TYPES else value,
                            f"{node.get_name()}: parameter ")
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        out[f.name] = seen[f.name] = value
    return Params(out)


def _ros_default(f: Field, default: Any) -> Any:
    """The default as rclpy declares it: typed (an empty list is its array type, a float row's
    integer a float)."""
    if f.type in LIST_TYPES:
        if not default:
            return _EMPTY_ARRAY[f.type]
        return [float(v) for v in default] if f.type == "float_list" else list(default)
    if f.type == "float":
        return float(default)
    return default


#: declared by rclpy itself, or meaningful to every node
_BUILTIN_PARAMETERS = {"use_sim_time", "start_type_description_service"}


def declare_settings(node: Node, task: Any, only: Sequence[str] | None = None,
                     read_only: bool = False) -> Params:
    """The learner's settings (mcem_ros.learning.settings.FIELDS: one table for the node,
    `mcem run`, `mcem offline` and the experiments) as parameters, with the task's defaults
    (``only``: just these rows, e.g. the controller's theta_bounds; ``read_only``: refused by
    set_parameters at run time)."""
    from mcem_ros.learning.settings import (  # numba (via learning): only for the learner's parameters
        FIELDS,
        task_defaults,
    )
    rows = [f for f in FIELDS if only is None or f.name in only]
    return declare_fields(node, rows, task_defaults(task), read_only=read_only)


def declare_task(node: Node, description: str, default: str = "mdp2d") -> Any:
    """The `task` parameter and the task's model parameters (a gym env), declared; the task
    (mcem_ros.learning.tasks.Task) they make."""

    from mcem_ros.learning.tasks import (  # numba (via learning): only for the learner's parameters
        TASK_FIELD,
        TASK_PARAMETERS,
        get_task,
    )
    row = dataclasses.replace(TASK_FIELD, default=default, description=description)
    name = declare_fields(node, (row,)).task
    params = declare_fields(node, TASK_PARAMETERS.get(name, ()))
    try:
        return get_task(name, **params)
    except ValueError as exc:
        raise ParameterError(f"{node.get_name()}: parameter {exc}") from None


def _task_parameters() -> set:
    """Names of every task's model parameters: a `/**` section gives them to every node."""
    from mcem_ros.learning.tasks import TASK_PARAMETERS  # numba (via learning): only for the learner's parameters
    return {f.name for table in TASK_PARAMETERS.values() for f in table}


def check_overrides(node: Node) -> None:
    """Reject parameters given to ``node`` (file or command line) that it does not declare
    (the task's model parameters, shared by all nodes, excepted)."""
    declared = set(node._parameters)
    unknown = sorted(set(node._parameter_overrides) - declared - _BUILTIN_PARAMETERS - _task_parameters())
    if unknown:
        name = unknown[0]
        close = difflib.get_close_matches(name, sorted(declared), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        more = f" (and {len(unknown) - 1} more: {', '.join(unknown[1:])})" if len(unknown) > 1 else ""
        raise ParameterError(f"{node.get_name()}: unknown parameter '{name}'{hint}{more}")


def _range_text(lo, hi, choices) -> str:
    if choices:
        return f" (allowed: {', '.join(choices)})"
    if lo is not None or hi is not None:
        return f" (allowed range [{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}])"
    return ""


def check(node_name: str, name: str, value: Any, *, lo=None, hi=None, choices=None) -> None:
    """Raise :class:`ParameterError` naming the parameter when ``value`` is out of range."""
    values = value if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else [value]
    if choices and value not in choices:
        raise ParameterError(f"{node_name}: parameter '{name}' = {value!r}{_range_text(lo, hi, choices)}")
    for v in values:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if (lo is not None and v < lo) or (hi is not None and v > hi) or v != v:
                raise ParameterError(
                    f"{node_name}: parameter '{name}' = {value!r} is outside the allowed range"
                    f"{_range_text(lo, hi, None)}")


def qos_values(profile: QoSProfile) -> Any:
    """The policies of an rclpy QoS profile that decide a match, as plain values
    (:class:`mcem_ros.control.contract.Qos`)."""

    def seconds(d: Any) -> float:
        ns = int(d.nanoseconds)
        return math.inf if ns <= 0 or ns >= 2**62 else ns / 1e9
    liveliness = QoSLivelinessPolicy(int(profile.liveliness)).name.lower()
    return Qos(QoSReliabilityPolicy(int(profile.reliability)).name.lower(),
               QoSDurabilityPolicy(int(profile.durability)).name.lower(), seconds(profile.deadline),
               "manual_by_topic" if liveliness == "manual_by_topic" else "automatic",
               seconds(profile.liveliness_lease_duration))


#: the node name the graph gives an endpoint whose node is not discovered yet
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


def driver_graph(node: Node, names: dict[str, str], ours: set[tuple[str, str]], remap: Mapping[str, str]) -> Any:
    """What the ROS graph shows of the driver on ``names`` (contract key -> absolute name), the
    nodes ``ours`` ((namespace, name) of the run's own) left out
    (:class:`mcem_ros.control.preflight.DriverGraph`)."""

    def theirs(infos: Any) -> list[Endpoint]:
        return [Endpoint(f"{i.node_namespace.rstrip('/')}/{i.node_name}", qos_values(i.qos_profile))
                for i in infos if (i.node_namespace.rstrip("/"), i.node_name) not in ours
                and i.node_name != UNKNOWN_NODE]  # not discovered yet: seen again on the next look
    g = DriverGraph(dict(names), remap=dict(remap))
    for key, pub in (("state", True), ("reward", True), ("command", False)):
        if key in names:
            n = names[key]
            infos = node.get_publishers_info_by_topic(n) if pub else node.get_subscriptions_info_by_topic(n)
            g.endpoints[key] = theirs(infos)
            g.undiscovered += sum(1 for i in infos if i.node_name == UNKNOWN_NODE)
    topics = dict(node.get_topic_names_and_types())
    for key in ("state", "reward", "command"):
        if key in names:
            g.types[key] = list(topics.get(names[key], []))
    if "reset" in names:
        services = dict(node.get_service_names_and_types())
        g.types["reset"] = list(services.get(names["reset"], []))
        if node.count_services(names["reset"]) > 1:
            for name, ns in node.get_node_names_and_namespaces():
                if (ns.rstrip("/"), name) in ours:
                    continue
                served = node.get_service_names_and_types_by_node(name, ns)
                if any(s == names["reset"] for s, _ in served):
                    g.servers.append(f"{ns.rstrip('/')}/{name}")
    return g


def needs_present(node: Node, needs: Iterable[Any], ours: set[tuple[str, str]]) -> dict[Any, bool]:
    """Which of ``needs`` (:class:`mcem_ros.control.preflight.Need`) the ROS graph shows, the
    endpoints of the nodes ``ours`` left out: a server of any type for a service (a robot's
    std_srvs reset too; no client made), a publisher or subscription of another node for a topic."""
    present = {}
    for n in needs:
        if n.kind == "service":
            present[n] = node.count_services(n.name) > 0
            continue
        infos = (node.get_publishers_info_by_topic(n.name) if n.kind == "publisher" else
                 node.get_subscriptions_info_by_topic(n.name))
        present[n] = any((i.node_namespace.rstrip("/"), i.node_name) not in ours for i in infos)
    return present


def qos_events(node: Node, topic: str, qos: QoSProfile, publisher: bool,
               also: Callable[[Any], bool] | None = None) -> Any:
    """Event callbacks for a publisher (or subscription) of ``node`` on ``topic`` with ``qos``
    that log an incompatible QoS once per topic and policy: the other node, the policy with both
    values and the fix (:func:`mcem_ros.control.contract.incompatible_qos_line`). ``also(info)``,
    if given, sees the event first and returns True when it handled it itself."""

    seen = node.__dict__.setdefault("_qos_reported", set())
    ours = qos_values(qos)

    def report(info: Any) -> None:
        if also is not None and also(info):
            return
        kind = getattr(info.last_policy_kind, "name", str(info.last_policy_kind))
        policy = kind.replace("RMW_QOS_POLICY_", "")
        name = node.resolve_topic_name(topic)
        if (name, policy) in seen:
            return
        seen.add((name, policy))
        me = (node.get_namespace().rstrip("/"), node.get_name())
        graph = (node.get_subscriptions_info_by_topic(name) if publisher else
                 node.get_publishers_info_by_topic(name))
        others = [(f"{i.node_namespace.rstrip('/')}/{i.node_name}", qos_values(i.qos_profile))
                  for i in graph if (i.node_namespace.rstrip("/"), i.node_name) != me]
        node.get_logger().warning(incompatible_qos_line(name, publisher, ours, others, policy))
    if publisher:
        return PublisherEventCallbacks(incompatible_qos=report)
    return SubscriptionEventCallbacks(incompatible_qos=report)


class TakenSubscription:
    """A subscription whose messages :meth:`take` returns with their message info (the
    publisher's GID), called from a timer of the node: rclpy's events executor cannot give a
    callback the message info, so no executor serves this subscription.

    ``restore()`` before the node is destroyed, so that ``destroy_node`` destroys it too."""

    def __init__(self, node: Node, sub: Any) -> None:
        self.node, self.sub = node, sub
        node._subscriptions.remove(sub)  # served by take(), not by the executor
        self.topic: str = sub.topic_name

    @classmethod
    def create(cls, node: Node, msg_type: Any, topic: str, qos: QoSProfile, raw: bool = False) -> TakenSubscription:
        """A new subscription (:func:`subscription`) served by :meth:`take`."""
        return cls(node, subscription(node, msg_type, topic, lambda _m: None, qos, raw=raw))

    def take(self, limit: int = 1000) -> list[tuple[Any, Any]]:
        """Up to ``limit`` (message, message info) waiting in the subscription, oldest first."""
        out: list[tuple[Any, Any]] = []
        sub = self.sub
        for _ in range(limit):
            try:
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
            except Exception:  # destroyed, or the context shut down
                break
            if taken is None:
                break
            out.append((taken[0], taken[1] if isinstance(taken[1], dict) else {}))
        return out

    def restore(self) -> None:
        if self.sub not in self.node._subscriptions:
            self.node._subscriptions.append(self.sub)


def topic_publishers(node: Node, topic: str) -> list[tuple[str, bytes]]:
    """(fully qualified node name, endpoint GID) of each publisher of ``topic`` on the graph
    (:data:`mcem_ros.control.source.UNKNOWN` for a node whose name is not known yet)."""
    out = []
    for i in node.get_publishers_info_by_topic(topic):
        name = i.node_name
        fq = UNKNOWN if not name or name == UNKNOWN else f"{i.node_namespace.rstrip('/')}/{name}"
        out.append((fq, gid_bytes(i.endpoint_gid)))
    return out


def publisher(node: Node, msg_type: Any, topic: str, qos: QoSProfile) -> Any:
    """``node.create_publisher`` that reports an incompatible subscription (:func:`qos_events`)."""
    return node.create_publisher(msg_type, topic, qos, event_callbacks=qos_events(node, topic, qos, True))


def subscription(node: Node, msg_type: Any, topic: str, callback: Callable[..., Any],
                 qos: QoSProfile, raw: bool = False) -> Any:
    """``node.create_subscription`` that reports an incompatible publisher (:func:`qos_events`)."""
    return node.create_subscription(msg_type, topic, callback, qos, raw=raw,
                                    event_callbacks=qos_events(node, topic, qos, False))


def make_executor(kind: str = "events", context=None):
    """The fastest executor that works here: the events executor, else single-threaded."""
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor  # optional: the experimental executor
            return EventsExecutor(context=context)
        except ImportError:  # pragma: no cover - older rclpy
            pass
    if kind not in ("events", "single"):
        raise ValueError(f"executor {kind!r}: allowed 'events', 'single'")
    return SingleThreadedExecutor(context=context)


def spin_nodes(nodes: Iterable[Node], until: Callable[[], bool] = lambda: False,
               executor_kind: str = "events", context=None) -> None:
    """Spin ``nodes`` on one executor until ``until()`` is true or the context shuts down."""
    executor = make_executor(executor_kind, context)
    nodes = list(nodes)
    for n in nodes:
        executor.add_node(n)
    ctx = context or nodes[0].context
    try:
        while ctx.ok() and not until():
            executor.spin_once(timeout_sec=0.1)
    finally:
        for n in nodes:
            executor.remove_node(n)
        executor.shutdown()


class StackNode(Protocol):
    """What :func:`run_node` and `mcem run`'s launchers use of a node besides rclpy's Node: every
    node of the stack implements it (:class:`BaseNode` has the defaults)."""

    @property
    def done(self) -> bool:
        """True once the node has finished its work: spinning stops."""

    @property
    def failure(self) -> str:
        """Why the node stopped without finishing ('' = it did not): one line, exit code 1."""

    @property
    def executor_kind(self) -> str:
        """The executor of a process of its own: 'events' or 'single' (:func:`make_executor`)."""

    def close(self) -> None:
        """Finish what is in flight (e.g. the recorder's bag) before the node is destroyed."""

    def use_rt_priority(self, whole_process: bool = False) -> None:
        """Give the thread that spins the node (``whole_process``: every thread) its realtime
        priority, if it has one."""


class BaseNode(Node):
    """The stack's rclpy Node with :class:`StackNode`'s defaults: never done by itself, no
    failure, the events executor, nothing to close, no realtime priority."""

    failure = ""
    executor_kind = "events"

    @property
    def done(self) -> bool:
        return False

    def close(self) -> None:
        pass

    def use_rt_priority(self, whole_process: bool = False) -> None:
        pass


def _implements(node: BaseNode) -> StackNode:
    return node  # mypy checks here that BaseNode implements StackNode


def run_node(factory: Callable[[], BaseNode], prog: str, description: str | None,
             argv: list[str] | None = None) -> int:
    """main() of a node: parse --help, init, spin until done or Ctrl-C, shut down cleanly.
    Exit code 2 for a bad parameter, 1 when the node stopped on its ``failure`` (printed as one
    line), else 0."""
    argv = quote_mapping_overrides(sys.argv if argv is None else argv)  # -p env_kwargs:={...}
    parser = argparse.ArgumentParser(
        prog=prog, description=description,
        epilog="ROS arguments follow --ros-args, e.g. --ros-args --params-file config/mdp2d.yaml "
               "-r __ns:=/robot1")
    try:
        rest = remove_ros_args(argv)[1:]
    except RuntimeError as exc:  # rcl cannot parse an argument after --ros-args: its line
        print(f"error: {' '.join(str(exc).split(', at ')[0].split())}", file=sys.stderr)
        return 2
    parser.parse_args(rest)

    # SIGINT and SIGTERM both end the node cleanly (close() runs, e.g. the recorder drains);
    # installed explicitly, so that a node started with SIGINT ignored (a background job of a
    # script) still stops on it
    try:
        check_security()  # ROS_SECURITY_ENABLE=true on a middleware without DDS Security
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except (ValueError, RuntimeError) as exc:  # rclpy's RCLError is a RuntimeError
        err = exc if isinstance(exc, ValueError) else security_error(exc)
        if err is None:
            raise
        print(f"error: {err}", file=sys.stderr)
        return 2
    parent = os.getppid()
    stop: list[int] = []
    previous = {s: signal.signal(s, lambda signum, _f: stop.append(signum))
                for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    code = 0
    try:
        node = factory()
        check_overrides(node)
        running = node
        spin_nodes([running], until=lambda: bool(stop) or running.done, executor_kind=running.executor_kind)
        if running.failure:  # e.g. the learner's no-progress stop: one line, code 1
            print(f"error: {running.failure}", file=sys.stderr)
            code = 1
    except (ParameterError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    except RuntimeError as exc:  # node creation refused by rcl: with security on, one line
        if (err := security_error(exc)) is None:
            raise
        print(f"error: {err}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if node is not None and rclpy.ok() and os.getppid() == parent:
            # what the recorder has not yet received still arrives (not when the parent died:
            # then everything ends at once)
            all_acked([node], timeout=1.0)
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def all_acked(nodes: Iterable[Node], timeout: float = 0.0) -> bool:
    """True once every reliable publisher of ``nodes`` has its data acknowledged by every
    matched subscription (e.g. a recorder that is behind), waiting up to ``timeout`` s each."""
    ok = True
    for n in nodes:
        for pub in list(n.publishers):
            try:
                ok = pub.wait_for_all_acked(Duration(nanoseconds=int(timeout * 1e9))) and ok
            except Exception:  # a publisher already destroyed
                pass
    return ok


def warn_once(node: Node) -> Callable[[str], None]:
    """A warning sink for :class:`mcem_ros.core.runscope.RunScope` (it calls it once per foreign run)."""
    def warn(text: str) -> None:
        node.get_logger().warning(text)
    return warn


def run_scope(node: Node, run_id: str, adopt: bool = False) -> Any:
    """The node's :class:`mcem_ros.core.runscope.RunScope` of its `run_id` parameter."""
    try:
        return RunScope(run_id, adopt=adopt, warn=warn_once(node), since_ns=node.get_clock().now().nanoseconds)
    except ValueError as exc:
        raise ParameterError(f"{node.get_name()}: parameter {exc}") from exc


def finite(values) -> bool:
    """True when every value is a finite float."""
    return all(math.isfinite(v) for v in values)
