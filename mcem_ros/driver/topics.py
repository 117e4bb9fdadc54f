"""topics_driver: a ROS 2 robot as it is — standard messages in and out — behind the stack's
contract, from a config file alone (``mcem_run.driver: topics``; docs/robot.md, "A robot that
speaks the common interfaces").

Built on the driver kit (realtime mode), so the controller, recorder, learner, check-driver,
run folder, live view, resume and fleets see a driver like any other:

- **state**: x assembled from fields of the robot's own topics (``sources``, each a
  JointState, Imu, Odometry, Float64MultiArray, PoseStamped or TwistStamped topic; ``state``
  lists ``SOURCE.FIELD`` paths, :mod:`mcem_ros.interfaces.standard`). At each tick (``rate_hz``)
  the newest message of each source is used (:class:`mcem_ros.control.topics.StateAssembler`);
  a source older than its ``max_age`` is a stale state, named;
- **command**: each command u goes to the robot at once, and again at each tick, as a
  Float64MultiArray (forward command controllers), Twist / TwistStamped or a one-point
  JointTrajectory; the safe command while no episode runs;
- **reward and end of episode** from the config: ``reward.kind`` expression (r(x, u) as text),
  alive (a bonus per step) or goal (exp(-(x - g)^T Q (x - g) - u^T R u)); ``end.condition`` a
  condition on x with ``end.reason`` (:mod:`mcem_ros.core.expr`, never Python eval);
- **reset**: ``service`` (std_srvs Empty / Trigger or a ResetEpisode, then wait until the state
  settles), ``home`` (drive home with u = u0 + K (x_home - x) until inside the tolerance box),
  ``operator`` (a person puts the robot back and presses Enter in `mcem run`, or publishes true
  on ``ready``; the request is published on ``operator_request``), or ``none``.
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from mcem_msgs.srv import ResetEpisode
from rclpy.qos import QoSProfile, QoSReliabilityPolicy, qos_profile_sensor_data
from rclpy.task import Future
from std_msgs.msg import Bool, String

from mcem_ros.control.topics import (
    SETTLE_KINDS,
    STAMP_KINDS,
    Element,
    HomeLaw,
    Settle,
    SourceSpec,
    StateAssembler,
    home_command,
    home_law,
    parse_element,
)
from mcem_ros.core.expr import ExprError, Expression, compile_expression
from mcem_ros.core.params import Field, Table
from mcem_ros.driver.kit import Driver, Result
from mcem_ros.interfaces.standard import (
    COMMAND_TYPES,
    SOURCE_TYPES,
    command_out,
    field_path,
    header_stamp,
    message_class,
    reset_service_class,
)
from mcem_ros.nodes.common import QOS_LATCHED, QOS_RELIABLE, ParameterError, declare_fields

#: how an episode's start is brought about
RESET_KINDS = ("service", "home", "operator", "none")
#: how the reward is computed
REWARD_KINDS = ("expression", "alive", "goal")
#: QoS of a source subscription: sensor_data (best effort: matches every publisher) or reliable
SOURCE_QOS = ("sensor_data", "reliable")
#: the topic a person's "ready" arrives on, and where the driver asks for it (relative names)
READY_TOPIC, OPERATOR_TOPIC = "ready", "operator_request"

_F = Field
#: the driver's parameters (besides the kit's: mode, rate_hz, max_steps, safe_command, ...)
PARAMETERS: Table = (
    _F("sources", "str_list", [], "names of the state sources; each has NAME.topic, NAME.type, "
       "NAME.max_age, NAME.stamp and NAME.qos"),
    _F("state", "str_list", [], "the state x, element by element: 'SOURCE.FIELD' (e.g. "
       "'joints.position[hinge]', 'imu.orientation.pitch', 'odom.twist.twist.linear.x')"),
    _F("u_low", "float_list", [], "lowest command per output (empty = none)"),
    _F("u_high", "float_list", [], "highest command per output (empty = none)"),
    _F("command.topic", "str", "", "the robot's command topic (e.g. /effort_controller/commands)"),
    _F("command.type", "str", COMMAND_TYPES[0], "its message type", choices=COMMAND_TYPES),
    _F("command.size", "int", 0, "outputs u_j, one per features entry (0 = as many as "
       "command.fields or command.joints)", 0, 10000),
    _F("command.fields", "str_list", [], "Twist / TwistStamped: the field of each output (e.g. "
       "['linear.x', 'angular.z'])"),
    _F("command.joints", "str_list", [], "JointTrajectory: the joint of each output"),
    _F("command.trajectory_field", "str", "positions", "JointTrajectory: the point's field the "
       "outputs fill", choices=("positions", "velocities", "accelerations", "effort")),
    _F("command.time_from_start", "float", 0.1, "JointTrajectory: the point's time_from_start [s]",
       0.0, 3600.0),
    _F("reward.kind", "str", "expression", "expression: reward.expression; alive: reward.alive per "
       "step; goal: exp(-(x - goal)^T Q (x - goal) - u^T R u)", choices=REWARD_KINDS),
    _F("reward.expression", "str", "", "r(x, u), e.g. '1.0 - 0.1 * abs(x[0])' (rewards must be >= 0, "
       "or set learner.reward_transform)"),
    _F("reward.alive", "float", 1.0, "alive: the reward of every step", 0.0, 1e9),
    _F("reward.goal", "float_list", [], "goal: the goal state (one value per element of x)"),
    _F("reward.Q", "float_list", [], "goal: state weights, diagonal (one value = all; default 1)"),
    _F("reward.R", "float_list", [], "goal: command weights, diagonal (one value = all; default 0)"),
    _F("end.condition", "str", "", "the episode ends when this condition on x holds (e.g. "
       "'abs(x[1]) > 0.2'; empty = never)"),
    _F("end.reason", "str", "end condition", "the reason the terminal state carries"),
    _F("reset.kind", "str", "service", "service (call reset.service, then settle), home (drive "
       "home), operator (a person puts the robot back) or none", choices=RESET_KINDS),
    _F("reset.service", "str", "", "service: the robot's reset service (e.g. /reset_simulation)"),
    _F("reset.type", "str", "std_srvs/srv/Empty", "service: its type (std_srvs/srv/Empty, "
       "std_srvs/srv/Trigger, mcem_msgs/srv/ResetEpisode)"),
    _F("reset.settle", "str", "none", "when the reset is over: none (the first new state), box "
       "(x inside reset.box), still (x moves less than reset.tolerance for reset.still_time)",
       choices=SETTLE_KINDS),
    _F("reset.box", "float_list", [], "box / home: [lo_0, hi_0, lo_1, hi_1, ...], one pair per element of x"),
    _F("reset.still_time", "float", 0.5, "still: how long x keeps still [s]", 0.0, 3600.0),
    _F("reset.tolerance", "float_list", [], "still: largest move per element (one value = all; "
       "default 1e-3)"),
    _F("reset.timeout", "float", 10.0, "the reset (service call and settling, or driving home) must "
       "end within this long [s]", 0.01, 3600.0),
    _F("reset.home", "float_list", [], "home: the home state"),
    _F("reset.home_gain", "float_list", [], "home: K, action_dim x obs_dim, row by row (u = u0 + K "
       "(home - x))"),
    _F("reset.home_command", "float_list", [], "home: u0 (default 0)"),
    _F("reset.prompt", "str", "put the robot back in its start position, then press Enter",
       "operator: what the person is asked"),
)
#: the parameters of each source NAME (NAME.<row>)
SOURCE_PARAMETERS: Table = (
    _F("topic", "str", "", "the topic (relative names are in the worker's namespace)"),
    _F("type", "str", "sensor_msgs/msg/JointState", "its message type", choices=SOURCE_TYPES),
    _F("max_age", "float", 0.5, "a newest message older than this [s] is a stale state", 1e-4, 3600.0),
    _F("stamp", "str", "header", "age from the header stamp (arrival time without a header) or "
       "from the arrival time", choices=STAMP_KINDS),
    _F("qos", "str", "sensor_data", "sensor_data (best effort: matches any publisher) or reliable",
       choices=SOURCE_QOS),
)



def source_table(name: str) -> Table:
    """The rows of source ``name``: NAME.topic, NAME.type, ... (a table per configured source, as
    ros2_controllers map their per-joint parameters)."""
    return tuple(dataclasses.replace(f, name=f"{name}.{f.name}") for f in SOURCE_PARAMETERS)


class TopicsDriver(Driver):
    """The robot's own topics as a driver of the stack (module docstring)."""

    default_mode = "realtime"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("topics_driver", dt=0.02, **kwargs)
        if self.mode != "realtime":
            raise ParameterError("topics_driver: parameter 'mode' = 'lockstep': a robot's topics run on "
                                 "their own clock (allowed: realtime)")
        self.executor_kind = "events"  # the reset answers once the robot is back (a coroutine)
        self.out = self.create_publisher(self.command.cls, self.command_topic, QOS_RELIABLE)
        self.subs = [self.create_subscription(s.cls, s.topic, self._on_source(s.name), self._qos[s.name])
                     for s in self.assembler.sources.values()]
        self.reset_client: Any = (self.create_client(self.reset_srv[0], self.p["reset.service"])
                             if self.reset_kind == "service" else None)
        self.operator_pub = self.create_publisher(String, OPERATOR_TOPIC, QOS_LATCHED)
        self.create_subscription(Bool, READY_TOPIC, self._on_ready, QOS_RELIABLE)
        self.waiting: Future | None = None  #: completed when the reset is over
        self.settle: Settle | None = None
        self.reset_problem = ""
        self.operator_ready = False
        self.problem, self._problem_logged = "", 0.0
        self.x0: np.ndarray | None = None  #: the settled start state of the next episode
        self._began_service = self._service_done = False

    # -- configuration -------------------------------------------------------------------------
    def setup(self) -> None:
        """The table's parameters, checked: the sources, state, command, reward, end and reset."""
        p = declare_fields(self, PARAMETERS)
        self.p = p
        try:
            self._configure(p)
        except ParameterError:
            raise  # declare's own line, already naming the node
        except (ValueError, ExprError) as exc:
            raise ParameterError(f"topics_driver: {exc}") from None

    def _configure(self, p: Mapping[str, Any]) -> None:
        names = list(p["sources"])
        if not names:
            raise ValueError("sources is empty: name at least one source (e.g. sources: [joints])")
        if len(set(names)) != len(names) or not all(n.isidentifier() for n in names):
            raise ValueError(f"sources = {names}: names must be distinct identifiers")
        specs, self._qos = [], {}
        for n in names:
            s = declare_fields(self, source_table(n))
            if not s[f"{n}.topic"]:
                raise ValueError(f"{n}.topic is not set (the topic of source '{n}')")
            cls = message_class(f"{n}.type", s[f"{n}.type"], SOURCE_TYPES)
            specs.append(SourceSpec(n, s[f"{n}.topic"], cls, float(s[f"{n}.max_age"]), s[f"{n}.stamp"]))
            self._qos[n] = qos_profile_sensor_data if s[f"{n}.qos"] == "sensor_data" else QoSProfile(
                depth=10, reliability=QoSReliabilityPolicy.RELIABLE)
        classes = {s.name: s.cls for s in specs}
        if not p["state"]:
            raise ValueError("state is empty: list x's elements as 'SOURCE.FIELD'")
        elements = []
        for i, text in enumerate(p["state"]):
            source, path = parse_element(f"state[{i}]", text, classes)
            try:
                elements.append(Element(source, field_path(f"state[{i}]", path, classes[source])))
            except ValueError as exc:  # said of the whole element, source included
                raise ValueError(str(exc).replace(f"state[{i}] = {path!r}", f"state[{i}] = {text!r}", 1)) from None
        self.assembler = StateAssembler(specs, elements)
        self.obs_dim = len(elements)
        self.action_dim = int(p["command.size"]) or len(p["command.fields"]) or len(p["command.joints"])
        if self.action_dim < 1:
            raise ValueError("command.size is not set: the number of outputs (one per features entry)")
        self.u_low = p["u_low"] or None
        self.u_high = p["u_high"] or None
        if not p["command.topic"]:
            raise ValueError("command.topic is not set (the robot's command topic)")
        self.command_topic = p["command.topic"]
        self.command = command_out("command", p["command.type"], self.action_dim, p["command.fields"],
                                   p["command.joints"], p["command.trajectory_field"],
                                   float(p["command.time_from_start"]))
        self.reward_fn = self._reward(p)
        self.end_fn: Expression | None = (compile_expression("end.condition", p["end.condition"],
                                                                allow_u=False)
                                             if p["end.condition"].strip() else None)
        if self.end_fn is not None:
            self.end_fn.check(self.obs_dim, self.action_dim)
        self.end_reason = p["end.reason"] or "end condition"
        self.reset_kind = p["reset.kind"]
        self._configure_reset(p)

    def _reward(self, p: Mapping[str, Any]) -> Any:
        kind, n, a = p["reward.kind"], self.obs_dim, self.action_dim
        if kind == "alive":
            bonus = float(p["reward.alive"])
            return lambda x, u: bonus
        if kind == "goal":
            g = np.asarray(p["reward.goal"], dtype=float)
            if g.shape != (n,):
                raise ValueError(f"reward.goal = {list(p['reward.goal'])}: expected {n} values (one per "
                                 f"element of x)")
            q = _diagonal("reward.Q", p["reward.Q"], n, 1.0)
            r = _diagonal("reward.R", p["reward.R"], a, 0.0)
            return lambda x, u: math.exp(-float(np.sum(q * (x - g) ** 2)) - float(np.sum(r * np.square(u))))
        if not p["reward.expression"].strip():
            raise ValueError("reward.expression is empty (reward.kind expression): give r(x, u), or "
                             "reward.kind alive / goal")
        expr = compile_expression("reward.expression", p["reward.expression"])
        expr.check(n, a)
        return expr

    def _configure_reset(self, p: Mapping[str, Any]) -> None:
        n = self.obs_dim
        box = list(p["reset.box"])
        if box and len(box) != 2 * n:
            raise ValueError(f"reset.box: expected {2 * n} values ([lo, hi] per element of x), got {len(box)}")
        if box and any(lo > hi for lo, hi in zip(box[::2], box[1::2])):
            raise ValueError(f"reset.box = {box}: each lo must be <= its hi")
        tol = list(p["reset.tolerance"])
        if tol and (len(tol) not in (1, n) or min(tol) < 0):
            raise ValueError(f"reset.tolerance = {tol}: one value or {n}, each >= 0")
        settle = p["reset.settle"]
        if settle == "box" and not box:
            raise ValueError("reset.settle is box, but reset.box is empty")
        self.reset_timeout = float(p["reset.timeout"])
        self.settle_rule = Settle(settle, box, float(p["reset.still_time"]), tol, self.reset_timeout)
        self.reset_srv: Any = None
        self.home: HomeLaw | None = None
        if self.reset_kind == "service":
            if not p["reset.service"]:
                raise ValueError("reset.service is not set (reset.kind service): the robot's reset "
                                 "service, e.g. /reset_simulation")
            self.reset_srv = reset_service_class("reset.type", p["reset.type"])
        elif self.reset_kind == "home":
            if not box:
                raise ValueError("reset.kind home needs reset.box: the tolerance box around home that "
                                 "ends the drive")
            lo = np.full(self.action_dim, -np.inf) if self.u_low is None else np.asarray(self.u_low, float)
            hi = np.full(self.action_dim, np.inf) if self.u_high is None else np.asarray(self.u_high, float)
            self.home = home_law("reset", p["reset.home"], p["reset.home_gain"], p["reset.home_command"],
                                 n, lo, hi)
            self.settle_rule = Settle("box", box, 0.0, (), self.reset_timeout)

    # -- the robot's topics --------------------------------------------------------------------
    def _on_source(self, name: str) -> Any:
        def on_message(msg: Any) -> None:
            self.assembler.on_message(name, msg, self.get_clock().now().nanoseconds, header_stamp(msg))
        return on_message

    def _on_ready(self, msg: Bool) -> None:
        if msg.data and self.reset_kind == "operator" and self.waiting is not None:
            self.operator_ready = True

    def send(self, u: np.ndarray) -> None:
        """u to the robot, as its command message."""
        self.out.publish(self.command.make(np.asarray(u, dtype=float), self.get_clock().now().nanoseconds))

    # -- the kit's hooks -----------------------------------------------------------------------
    def on_command(self, msg: Any) -> None:
        """A command of the running episode goes to the robot at once (and again at each tick)."""
        super().on_command(msg)
        if self.x is not None and not self.terminal and self.waiting is None:
            self.send(self.u)

    def on_timer(self) -> None:
        """Each tick: the episode's step, the reset's progress, or the safe command."""
        if self.waiting is not None:
            self._reset_tick()
            return
        if self.x is None or self.terminal:
            self.send(self.safe_u)
        super().on_timer()

    def step(self, u: np.ndarray) -> Result | None:
        """The held command again; the newest state with its reward and end (None: no new state)."""
        self.send(u)
        take = self.assembler.take(self.get_clock().now().nanoseconds)
        if take.x is None:
            self._report(take.problem)
            return None
        x = take.x
        r = self.reward_fn(x, u)
        end = self.end_fn is not None and self.end_fn(x) != 0.0
        return x, r, end, self.end_reason if end else ""

    def start(self, run_seed: int, episode_id: int) -> Result:
        """The reset is already over (:meth:`on_reset`): its settled state, r0 = 0."""
        assert self.x0 is not None, "on_reset settles the state before the kit starts the episode"
        return self.x0, 0.0, False, ""

    async def on_reset(self, req: ResetEpisode.Request, resp: ResetEpisode.Response) -> ResetEpisode.Response:
        """Bring the robot back (service / home / operator), wait until it settles, then start."""
        if not self.scope.accepts(req.run_id, "reset"):
            return super().on_reset(req, resp)
        self.send(self.safe_u)
        self.x, self.reset_problem, self.operator_ready = None, "", False
        self.settle = self.settle_rule
        self.settle.begin(time.monotonic())
        self.waiting = Future(executor=self.executor)
        self._began_service = False
        if self.reset_kind == "operator":
            self.operator_pub.publish(String(data=self.p["reset.prompt"]))
        self.x0 = None
        await self.waiting
        self.waiting = None
        if self.reset_kind == "operator":
            self.operator_pub.publish(String(data=""))
        if self.x0 is None:
            resp.run_id, resp.success = self.scope.own, False
            resp.message = self.reset_problem  # the controller says "reset failed: ..." itself
            self.get_logger().error(f"episode {req.episode_id}: {resp.message}")
            return resp
        return super().on_reset(req, resp)

    def _reset_tick(self) -> None:
        """One tick of the reset under way: call the service, drive home, or wait; then settle."""
        assert self.waiting is not None and self.settle is not None
        now = time.monotonic()
        if self.reset_kind == "service" and not self._began_service:
            self._call_service()
            return
        if self.reset_kind == "operator" and not self.operator_ready:
            self.send(self.safe_u)
            self.settle.begin(now)  # a person's time counts toward no timeout
            return
        take = self.assembler.take(self.get_clock().now().nanoseconds)
        if self.home is not None:
            self.send(home_command(self.home, take, self.assembler.newest(), self.safe_u))
        elif self.reset_kind != "service" or self._service_done:
            self.send(self.safe_u)
        if take.x is not None and (self.reset_kind != "service" or self._service_done) \
                and self.settle.on_state(take.x, now):
            self.x0 = take.x
            self.waiting.set_result(True)
        elif self.settle.timed_out(now):
            self.reset_problem = take.problem or self.settle.describe()
            self.waiting.set_result(False)

    def _call_service(self) -> None:
        assert self.reset_client is not None and self.waiting is not None
        self._began_service, self._service_done = True, False
        if not self.reset_client.service_is_ready():
            self.reset_problem = f"the robot's reset service {self.p['reset.service']} is not offered"
            self.waiting.set_result(False)
            return
        future = self.reset_client.call_async(self.reset_srv[0].Request())

        def answered(f: Future) -> None:
            read = self.reset_srv[1]
            ok, text = (True, "") if read is None or f.result() is None else read(f.result())
            if not ok:
                self.reset_problem = f"{self.p['reset.service']} answered: {text or 'no success'}"
                if self.waiting is not None and not self.waiting.done():
                    self.waiting.set_result(False)
            self._service_done = True
            self.assembler.mark_used()  # the states before the answer are the old episode's
        future.add_done_callback(answered)

    def _report(self, problem: str) -> None:
        """A state problem (a stale or missing source), logged when it changes and every 5 s."""
        now = time.monotonic()
        if problem and (problem != self.problem or now - self._problem_logged > 5.0):
            self.get_logger().error(problem)
            self._problem_logged = now
        self.problem = problem


def _diagonal(where: str, values: Sequence[float], n: int, default: float) -> np.ndarray:
    v = np.full(n, default) if len(values) == 0 else np.asarray(values, dtype=float)
    if v.size == 1:
        v = np.full(n, float(v[0]))
    if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ValueError(f"{where} = {list(values)}: one value or {n}, each finite and >= 0")
    return v


def main(args: list[str] | None = None) -> int:
    """Run the config-only driver until shutdown; returns the exit status."""
    return TopicsDriver.main(args)


if __name__ == "__main__":
    raise SystemExit(main())
