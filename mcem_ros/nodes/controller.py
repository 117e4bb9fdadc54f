"""controller: applies u = (theta + eps)^T phi(x) for the episode the learner assigned.

Subscribes `policy` (assignments, latched), `state`, `estop` (latched Bool); calls `reset` at
each episode start; publishes `command`, `steps` and `episode` events. θ changes only at
episode boundaries. Safety: saturation, non-finite θ/state rejected, watchdog on stale state,
estop, all of which command ``safe_command``. The rules are
:class:`mcem_ros.control.supervisor.EpisodeSupervisor`'s; this node translates messages and carries out
its actions. In realtime mode the thread spinning it asks for SCHED_FIFO (``rt_priority``), the
garbage collector runs only at episode boundaries (``gc``), and a summary of the timer's period
errors is logged at shutdown.
"""
from __future__ import annotations

import dataclasses
import gc
import os
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from mcem_msgs.msg import CommandVector, EpisodeEvent, PolicyParams, StateVector, Step
from mcem_msgs.srv import ResetEpisode
from rclpy.client import Client
from rclpy.timer import Timer
from std_msgs.msg import Bool

from mcem_ros.control.runner import EpisodeRunner
from mcem_ros.control.source import LearnerSource, Publisher
from mcem_ros.control.supervisor import (
    IDLE,
    MODES,
    Command,
    EpisodeSupervisor,
    Event,
    Later,
    Log,
    PublishStep,
    SafeCommand,
    SendReset,
)
from mcem_ros.core.params import Field, Table
from mcem_ros.core.runscope import check_run_id
from mcem_ros.interfaces.msgs import (
    command_to_bytes,
    event_to_msg,
    policy_from_msg,
    reset_answer_from_msg,
    stamp_ns,
    state_from_bytes,
    step_to_bytes,
)
from mcem_ros.learning.settings import BOUND_KEYS, FIELDS, box_settings
from mcem_ros.learning.tasks import POLICY_PARAMETERS, as_vector, make_policy, parse_blocks
from mcem_ros.nodes.common import (
    QOS_ASSIGNMENTS,
    QOS_LATCHED,
    QOS_RELIABLE,
    QOS_STEPS_OUT,
    STATE_QOS,
    BaseNode,
    ParameterError,
    Params,
    TakenSubscription,
    declare_fields,
    declare_task,
    publisher,
    run_node,
    state_qos,
    subscription,
    topic_publishers,
)

#: assignments are taken this often [s]
POLICY_POLL = 0.02
#: timer ticks kept for timing measurements
TICKS_KEPT = 1 << 16
#: with gc 'episodes': a full collection at every this many episode boundaries
GC_FULL_EVERY = 10
#: garbage collection modes (parameter `gc`)
GC_MODES = ("default", "freeze", "episodes")
#: how `mcem run` hosts a realtime controller when it composes the nodes (parameter `isolation`)
ISOLATIONS = ("process", "thread")


def _realtime(c: Mapping[str, Any]) -> bool:
    return c["mode"] == "realtime"


def _zero_theta(c: Mapping[str, Any]) -> list[float]:
    """theta = 0 of the declared features (none when they are not valid: the policy says why)."""
    try:
        return [0.0] * make_policy(parse_blocks(c["features"]), c["obs_dim"]).n_theta
    except ValueError:
        return []


_F = Field
#: the controller's parameters (the callable defaults get the task and its model, if it has one)
PARAMETERS: Table = (
    *POLICY_PARAMETERS,
    _F("u_low", "float_list", lambda c: _finite_list(c["model"].u_low) if c["model"] else [],
       "lower saturation per output", doc_default="the task's"),
    _F("u_high", "float_list", lambda c: _finite_list(c["model"].u_high) if c["model"] else [],
       "upper saturation per output", doc_default="the task's"),
    _F("safe_command", "float_list", lambda c: [0.0] * len(c["features"]),
       "command held while stale/estopped/idle", doc_default="0 per output"),
    _F("mode", "str", "lockstep", "lockstep: one command per state; realtime: wall timer at rate_hz",
       choices=MODES),
    _F("rate_hz", "float", lambda c: float(1.0 / c["model"].dt) if c["model"] else 0.0,
       "realtime control rate [Hz]", 0.1, 2000.0, doc_default="1 / the task's dt"),
    _F("state_timeout", "float", 1.0, "no new state for this long [s] -> safe command and episode "
       "aborted", 0.001, 3600.0),
    _F("reset_timeout", "float", 10.0, "reset service deadline [s]", 0.01, 3600.0),
    _F("reset_backoff", "float", 0.1, "wait before the reset after a failed or unanswered one, "
       "doubled per further failure [s]", 0.001, 3600.0),
    _F("reset_backoff_max", "float", 2.0, "longest wait between failed resets [s]", 0.001, 3600.0),
    _F("state_qos", "str", "reliable", "QoS of the state subscription", choices=STATE_QOS),
    _F("run_id", "str", "", "act only on this run's policy and states ('' = follow the first "
       "learner heard)"),
    _F("learner", "str", "/learner", "fully qualified name of the node whose `policy` assignments this "
       "controller runs (mcem run: its learner); '' = any publisher's (no check)"),
    _F("deploy", "bool", False, "run the fixed `theta` (sigma 0) without a learner; false = wait "
       "for `policy` assignments"),
    _F("theta", "float_list", _zero_theta, "theta for deploy mode", doc_default="0"),
    _F("deploy_horizon", "int", 2**31 - 1, "horizon of each deployment episode (steps)", 0, 2**31 - 1),
    _F("gc", "str", lambda c: "episodes" if _realtime(c) else "default", "garbage collection: "
       "default (Python's automatic), freeze (start-up objects frozen at the first episode, "
       "automatic otherwise), episodes (frozen, and no automatic collection during an episode: "
       "young generations collected at its end)", choices=GC_MODES,
       doc_default="episodes in realtime, else default"),
    _F("rt_priority", "int", lambda c: 20 if _realtime(c) else 0, "SCHED_FIFO priority of the "
       "thread spinning this controller (realtime timer; 0 = normal scheduling)", 0, 99,
       doc_default="20 in realtime, else 0"),
    _F("isolation", "str", "process", "how `mcem run` hosts a realtime controller when it composes "
       "the nodes: process (its own; no interpreter lock shared with the learner, recorder and "
       "sim) or thread (an executor and thread of its own)", choices=ISOLATIONS),
    # the box of theta: the learner's settings rows, the default box from the task's theta0 and
    # sigma0 (`mcem run` gives both nodes the same explicit value; other features than the
    # task's need an explicit box)
    *(dataclasses.replace(f, read_only=True) for f in FIELDS if f.name in BOUND_KEYS),
)


class Controller(BaseNode):
    """ROS wiring of :class:`mcem_ros.control.supervisor.EpisodeSupervisor`: parameters, topics, timer."""

    def __init__(self, **kwargs) -> None:
        super().__init__("controller", **kwargs)
        task = declare_task(self, "task whose defaults apply")
        # a task without a model (custom: a robot of your own) takes all of these from parameters
        model = task.make_model() if task.has_model else None
        self.p = p = declare_fields(self, PARAMETERS, context={"task": task, "model": model})
        self.policy = make_policy(parse_blocks(p.features), p.obs_dim)
        self.mode, self.rate_hz, self.state_timeout, self.gc_mode = p.mode, p.rate_hz, p.state_timeout, p.gc
        self.rt_priority, self.worker = p.rt_priority, self.get_namespace()
        try:
            self.source: LearnerSource[PolicyParams] = LearnerSource(
                p.learner, "policy", ours=(lambda m: m.run_id in ("", p.run_id)) if p.run_id else None)
        except ValueError as exc:
            raise ParameterError(f"controller: parameter {exc}") from exc
        #: the executor of its own process: in realtime the single-threaded one, which runs the
        #: timer in the spinning thread (measured at 100 Hz beside a learning run: p99 period
        #: error 0.58-0.68 ms vs 0.60-2.09 ms with the events executor, whose timers pass through
        #: a queue)
        self.executor_kind = "single" if self.mode == "realtime" else "events"
        self._gc_frozen, self._gc_boundaries = False, 0
        self.gc_seconds = 0.0  #: longest collection at an episode boundary [s]
        try:
            self.sup = self._supervisor(task, p)
        except ValueError as exc:
            raise ParameterError(f"controller: {exc}") from exc
        self.get_logger().info(self.bounds.describe())
        self.scope = self.sup.scope
        self.cmd_pub = publisher(self, CommandVector, "command", QOS_RELIABLE)
        self.step_pub = publisher(self, Step, "steps", QOS_STEPS_OUT)
        self.event_pub = publisher(self, EpisodeEvent, "episode", QOS_STEPS_OUT)
        #: assignments are taken with their publisher's GID (LearnerSource) by a timer of their own
        self.policy_sub = TakenSubscription.create(self, PolicyParams, "policy", QOS_ASSIGNMENTS)
        self.create_timer(POLICY_POLL, self.poll_policy)
        # states arrive as bytes, read by the fast CDR path of mcem_ros.interfaces.msgs
        subscription(self, StateVector, "state", self.on_state, state_qos(p.state_qos), raw=True)
        subscription(self, Bool, "estop", self.on_estop, QOS_LATCHED)
        self.reset_client: Client[Any, Any] = self.create_client(ResetEpisode, "reset")
        self._do: dict[type, Callable[[Any], None]] = {
            Command: self._command, SafeCommand: self.publish_safe, SendReset: self._send_reset,
            PublishStep: self._step, Event: self._event, Later: self._later, Log: self._log}
        period = 1.0 / self.rate_hz if self.mode == "realtime" else min(0.05, self.state_timeout / 4)
        #: wall times [s, perf_counter] of the last timer ticks (a ring of TICKS_KEPT)
        self.ticks = np.zeros(TICKS_KEPT)
        self.n_ticks = 0
        self.first_episode_tick: int | None = None
        self.create_timer(period, self.on_timer)
        self.apply(self.sup.on_start(time.monotonic()))

    def _supervisor(self, task: Any, p: Params) -> EpisodeSupervisor:
        """The runner (saturation, safe command), the box of theta and the supervisor of ``p``."""
        a, n = self.policy.action_dim, self.policy.n_theta
        u_low, u_high = as_vector("u_low", p.u_low, a), as_vector("u_high", p.u_high, a)
        self.runner = EpisodeRunner(self.policy, u_low, u_high)
        self.safe_u = np.clip(as_vector("safe_command", p.safe_command, a), u_low, u_high)
        check_run_id(p.run_id, "parameter run_id")
        self.bounds = box_settings(p, task).bounds(n, task.theta0 if len(task.theta0) == n else None)
        return EpisodeSupervisor(
            self.runner, mode=p.mode, state_timeout=p.state_timeout, reset_timeout=p.reset_timeout,
            run_id=p.run_id, deploy_theta=np.asarray(p.theta, dtype=float) if p.deploy else None,
            deploy_horizon=p.deploy_horizon, bounds=self.bounds,
            reset_ready=lambda: self.reset_client.service_is_ready(),
            reset_backoff=p.reset_backoff, reset_backoff_max=p.reset_backoff_max,
            rate_hz=p.rate_hz if p.mode == "realtime" else 0.0)

    # -- inputs -----------------------------------------------------------------------------
    def poll_policy(self) -> None:
        """Assignments, run only when the run's learner published them (LearnerSource)."""
        for msg, info in self.policy_sub.take(100):
            self._assign(*self.source.offer(info.get("publisher_gid"), msg, time.monotonic(),
                                            self._policy_publishers))
        if self.source.held:
            self._assign(*self.source.poll(time.monotonic(), self._policy_publishers))

    def _policy_publishers(self) -> list[Publisher]:
        return topic_publishers(self, self.policy_sub.topic)

    def _assign(self, taken: list[PolicyParams], lines: list[str]) -> None:
        for line in lines:
            self.get_logger().warning(line)
        for msg in taken:
            self.apply(self.sup.on_assignment(policy_from_msg(msg), stamp_ns(msg.header.stamp),
                                              time.monotonic(), run_id=msg.run_id,
                                              block_sizes=msg.block_sizes))

    def on_state(self, data: bytes) -> None:
        self.apply(self.sup.on_state(state_from_bytes(data), time.monotonic()))

    def on_estop(self, msg: Bool) -> None:
        self.apply(self.sup.on_estop(bool(msg.data), time.monotonic()))

    def on_timer(self) -> None:
        self.ticks[self.n_ticks % TICKS_KEPT] = time.perf_counter()
        self.n_ticks += 1
        self.apply(self.sup.on_tick(time.monotonic()))

    # -- actions ----------------------------------------------------------------------------
    def apply(self, actions: list[Any]) -> None:
        """Carry out the supervisor's actions in order."""
        do = self._do
        for a in actions:
            do[type(a)](a)

    # commands and steps are published as CDR bytes (no message objects on the hot path)
    def _command(self, a: Command) -> None:
        self.cmd_pub.publish(command_to_bytes(run_id=self.scope.own, u=a.u, safe=False, stamp=a.stamp))

    def publish_safe(self, _a: Any = None) -> None:
        self.cmd_pub.publish(command_to_bytes(run_id=self.scope.own, u=self.safe_u, safe=True,
                                              stamp=self.get_clock().now().nanoseconds))

    def _step(self, a: PublishStep) -> None:
        o, s = a.out, a.state
        self.step_pub.publish(step_to_bytes(
            run_id=a.run_id, episode_id=a.episode.episode_id, iteration=a.episode.iteration, t=o.t,
            x=s.x, phi=o.phi, eps=o.eps, u_raw=o.u_raw, u_applied=o.u_applied, stamp=s.stamp,
            frame_id=s.frame_id))

    def _event(self, a: Event) -> None:
        self.event_pub.publish(event_to_msg(
            a.kind, a.episode, run_id=a.run_id, steps=a.steps, terminal=a.terminal,
            worker=self.worker, reason=a.reason, stamp=self.get_clock().now().nanoseconds))
        if self.first_episode_tick is None:
            self.first_episode_tick = self.n_ticks
        if self.gc_mode != "default":
            self._gc_at_boundary(a.kind)

    def _send_reset(self, a: SendReset) -> None:
        req = ResetEpisode.Request(episode_id=a.episode_id, run_seed=a.run_seed, run_id=a.run_id)
        eid = a.episode_id

        def done(fut) -> None:
            self.apply(self.sup.on_reset_answer(eid, reset_answer_from_msg(fut.result()),
                                                time.monotonic()))
        self.reset_client.call_async(req).add_done_callback(done)

    def _later(self, a: Later) -> None:
        holder: dict[str, Timer] = {}

        def fire() -> None:
            holder["t"].cancel()
            self.destroy_timer(holder["t"])
            self.apply(self.sup.on_retry(a.what, time.monotonic()))
        holder["t"] = self.create_timer(a.delay, fire)

    def _log(self, a: Log) -> None:
        log = self.get_logger()
        if a.level == "error":
            if a.throttle:
                log.error(a.text, throttle_duration_sec=a.throttle)
            else:
                log.error(a.text)
        elif a.level == "warning":
            log.warning(a.text)
        elif a.throttle:
            log.info(a.text, throttle_duration_sec=a.throttle)
        else:
            log.info(a.text)

    def _gc_at_boundary(self, kind: int) -> None:
        """Start-up objects frozen at the first episode; with gc 'episodes' no automatic
        collection during an episode and the young generations at its end (a full collection
        every GC_FULL_EVERY boundaries)."""
        if kind == EpisodeEvent.START:
            if not self._gc_frozen:
                gc.freeze()
                self._gc_frozen = True
            if self.gc_mode == "episodes":
                gc.disable()
            return
        if self.gc_mode != "episodes":
            return
        self._gc_boundaries += 1
        t0 = time.perf_counter()
        gc.collect(2 if self._gc_boundaries % GC_FULL_EVERY == 0 else 1)
        self.gc_seconds = max(self.gc_seconds, time.perf_counter() - t0)
        if self.sup.phase == IDLE:
            gc.enable()

    def use_rt_priority(self, whole_process: bool = False) -> None:
        """Give the calling thread (the one that spins this node; threads it starts inherit it)
        SCHED_FIFO at ``rt_priority``; with ``whole_process`` every thread of this process (the
        middleware's, which the timer's publications wait on, too). A warning when the system
        does not allow it."""
        if not self.rt_priority:
            return
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")] if whole_process else [0]
            for tid in tids:
                try:
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(self.rt_priority))
                except ProcessLookupError:
                    pass  # a thread that ended meanwhile
        except (OSError, AttributeError) as exc:
            self.get_logger().warning(f"rt_priority {self.rt_priority}: SCHED_FIFO not allowed "
                                      f"({exc}); the timer runs with normal scheduling")

    def tick_times(self) -> np.ndarray:
        """Wall times [s] of the timer ticks since the first episode started (start-up and
        discovery excluded; the last TICKS_KEPT at most), oldest first."""
        n, first = getattr(self, "n_ticks", 0), getattr(self, "first_episode_tick", None)
        if first is None:
            return np.zeros(0)
        first = max(first, n - TICKS_KEPT)
        idx = np.arange(first, n) % TICKS_KEPT
        return self.ticks[idx]

    def destroy_node(self) -> None:
        if hasattr(self, "policy_sub"):
            self.policy_sub.restore()
        if not hasattr(self, "sup"):  # construction failed (e.g. a bad parameter)
            super().destroy_node()
            return
        if self.gc_mode == "episodes":
            gc.enable()
        if self.source.refused:
            self.get_logger().warning(f"policies refused: {self.source.refused} not published by "
                                      f"the run's learner {self.source.learner}")
        if self.sup.rejections:
            self.get_logger().warning("policies rejected: " + ", ".join(
                f"{n} {kind}" for kind, n in sorted(self.sup.rejections.items())))
        ticks = self.tick_times()
        if self.mode == "realtime" and len(ticks) > 2:
            periods = np.diff(ticks)
            err = np.abs(periods - 1.0 / self.rate_hz) * 1e3
            self.get_logger().info(
                f"timer: {len(ticks)} ticks since the first episode at {self.rate_hz:g} Hz; period "
                f"error p50 {np.percentile(err, 50):.3f} ms p99 {np.percentile(err, 99):.3f} ms max "
                f"{err.max():.3f} ms; periods over 1.5/rate_hz: "
                f"{int(np.sum(periods > 1.5 / self.rate_hz))}; longest collection at an episode "
                f"boundary {self.gc_seconds * 1e3:.3f} ms")
        super().destroy_node()


def _finite_list(v) -> list:
    """Saturation defaults as parameters (infinite limits become +-1e300)."""
    return [float(np.clip(x, -1e300, 1e300)) for x in np.asarray(v, dtype=float)]


def main(args=None) -> int:
    def make() -> Controller:
        node = Controller()
        node.use_rt_priority(whole_process=True)  # this process serves the controller only
        return node
    return run_node(make, "controller", __doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
